//! The cradle task (paper §5.2): choose the left ball's release angle so that the right ball
//! peaks at a target height. The graph the core sees at rest with the left ball raised, the
//! ground truth's peak height, and the planner: one Adam step per call on the angle, through
//! the model's rollout of [`HORIZON`] steps (back-propagated to the initial state by the core,
//! then chained to the angle), keeping the best angle seen.

use propnet_core::control::{Adam, Planner, TargetHeight};
use propnet_core::{Engine, Error, Graph, GraphDims, Model, Workspace};
use propnet_scenes::{Cradle, CradleParams};

/// Objects: 5 balls, then their anchors.
pub const N: usize = 10;
/// Relations: neighbouring balls both ways, and each ball with its anchor both ways.
pub const R: usize = 18;
/// Workspace arena floats (the published cradle PropNet's gradient calls need 48,232).
pub const F: usize = 65_536;
/// Steps of a planning rollout: the right ball peaks before step 1000 for every angle up to
/// 90°.
pub const HORIZON: usize = 1000;
/// Graph dimensions: attributes `[ball, anchor]`, state `[x, y, vx, vy]`.
pub const DIMS: GraphDims = GraphDims {
    attr: 2,
    state: 4,
    action: 0,
    rel_attr: 1,
};

/// The cradle's relations `(receiver, sender)`.
pub fn graph() -> Result<Graph<N, R>, Error> {
    let mut g = Graph::new(DIMS)?;
    for _ in 0..N {
        g.add_object(&[0.0; 4], &[0.0; 2], &[])?;
    }
    for (r, s) in propnet_scenes::cradle::relations() {
        g.add_relation(r, s, &[0.0])?;
    }
    Ok(g)
}

/// The cradle graph at rest with the left ball raised by `theta` radians, and the derivative
/// of the left ball's position with respect to `theta`.
pub fn start_graph(theta: f64) -> Result<(Graph<N, R>, [f64; 2]), Error> {
    let p = CradleParams::default();
    let c = Cradle::new(p, theta.to_degrees());
    let mut g = graph()?;
    let pos = c.positions();
    let nb = p.balls;
    for (k, q) in pos.iter().enumerate().take(nb) {
        g.set_state(k, &[q[0] as f32, q[1] as f32, 0.0, 0.0])?;
        g.set_attr(k, &[1.0, 0.0])?;
        let a = c.anchor(k);
        g.set_state(nb + k, &[a[0] as f32, a[1] as f32, 0.0, 0.0])?;
        g.set_attr(nb + k, &[0.0, 1.0])?;
    }
    // Ball 0 at (ax - l sin theta, ay - l cos theta).
    let dpos = [-p.length * theta.cos(), p.length * theta.sin()];
    Ok((g, dpos))
}

/// The right ball's highest `y` over `steps` steps of the ground-truth simulator released
/// from `theta_deg`.
pub fn true_peak(theta_deg: f64, steps: usize) -> f64 {
    let mut c = Cradle::new(CradleParams::default(), theta_deg);
    let nb = c.params.balls;
    let mut peak = f64::NEG_INFINITY;
    for _ in 0..steps {
        c.step();
        peak = peak.max(c.positions()[nb - 1][1]);
    }
    peak
}

/// Memory of the cradle planner: the core's workspace and the planner (the predicted states
/// of the horizon).
pub type Memory<'w> = (&'w mut Workspace<N, R, F>, &'w mut Planner<N, R, HORIZON>);

/// Gradient descent on the release angle towards a target height of the right ball.
pub struct AnglePlanner<'b, 'w> {
    engine: Engine<'b, 'w, N, R, F>,
    planner: &'w mut Planner<N, R, HORIZON>,
    adam: Adam<1>,
    obj: TargetHeight,
    theta: f32,
    best: (f32, f32),
}

impl<'b, 'w> AnglePlanner<'b, 'w> {
    /// A planner for `target` starting from `start_rad`, Adam with learning rate `lr`
    /// (radians). A model whose gradient calls do not fit the workspace is refused.
    pub fn new(
        model: Model<'b>,
        mem: Memory<'w>,
        target: f32,
        start_rad: f32,
        lr: f32,
    ) -> Result<Self, Error> {
        let need = model.grad_arena_floats(N, R);
        if need > F {
            return Err(Error::WorkspaceTooSmall {
                need_bytes: 4 * need,
                have_bytes: 4 * F,
            });
        }
        let (ws, planner) = mem;
        Ok(Self {
            engine: Engine::new(model, ws)?,
            planner,
            adam: Adam::new(lr),
            obj: TargetHeight::new(CradleParams::default().balls - 1, 1, target),
            theta: start_rad,
            best: (f32::INFINITY, start_rad),
        })
    }

    /// Memory the planner owns: workspace and planner, in bytes.
    pub fn memory_bytes() -> usize {
        Workspace::<N, R, F>::BYTES + Planner::<N, R, HORIZON>::BYTES
    }

    /// One Adam step on the angle (kept within [0, π/2]); returns the model cost at the
    /// angle it started from.
    pub fn iterate(&mut self) -> Result<f32, Error> {
        let (g, dpos) = start_graph(self.theta as f64)?;
        let c = self
            .planner
            .cost_and_grad(&mut self.engine, &mut (), &g, &mut self.obj)?;
        if c < self.best.0 {
            self.best = (c, self.theta);
        }
        let d0 = self.planner.initial_state_grad()[0];
        let dtheta = (d0[0] as f64 * dpos[0] + d0[1] as f64 * dpos[1]) as f32;
        let mut th = [self.theta];
        self.adam.step(&mut th, &[dtheta])?;
        self.theta = th[0].clamp(0.0, core::f32::consts::FRAC_PI_2);
        Ok(c)
    }

    /// Rolls the model out from each of `angles` (radians; forward only) and moves the
    /// current angle to the one of lowest model cost, counted in the best kept: a coarse
    /// scan before the Adam steps, so that they start in the basin of the target's swing
    /// (the cost, a maximum over the horizon, is piecewise and its gradient can point away).
    pub fn scan(&mut self, angles: &[f32]) -> Result<(), Error> {
        let mut best = (f32::INFINITY, self.theta);
        for &a in angles {
            let a = a.clamp(0.0, core::f32::consts::FRAC_PI_2);
            let (g, _) = start_graph(a as f64)?;
            let c = self
                .planner
                .cost(&mut self.engine, &mut (), &g, &mut self.obj)?;
            if c < best.0 {
                best = (c, a);
            }
        }
        if best.0 < self.best.0 {
            self.best = best;
        }
        if best.0.is_finite() {
            self.theta = best.1;
        }
        Ok(())
    }

    /// The model cost at the current angle (a rollout), counted in the best kept.
    pub fn evaluate(&mut self) -> Result<f32, Error> {
        let (g, _) = start_graph(self.theta as f64)?;
        let c = self
            .planner
            .cost(&mut self.engine, &mut (), &g, &mut self.obj)?;
        if c < self.best.0 {
            self.best = (c, self.theta);
        }
        Ok(c)
    }

    /// The current angle (radians).
    pub fn angle(&self) -> f32 {
        self.theta
    }

    /// The angle of the lowest model cost seen, and that cost.
    pub fn best(&self) -> (f32, f32) {
        (self.best.1, self.best.0)
    }
}
