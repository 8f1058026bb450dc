//! The box-pushing task (partial observation): episodes (a pile and a goal made by pushing
//! the same pile at an episode-specific constant speed), the Chamfer metric, the graph of the
//! visible boxes the encoder sees, and the latent MPC (shooting on the pusher's velocity in
//! the latent model's space, [`LatentPlanner`]) in memory the caller owns (statics in
//! firmware).

use propnet_core::control::{Integral, LatentPlanConfig, LatentPlanner, PlanReport};
use propnet_core::graph::MAX_ACTION;
use propnet_core::{Engine, Error, Graph, GraphDims, Model, ModelKind, Workspace};
use propnet_scenes::{BoxParams, BoxScene, Rng};

/// Boxes (object capacity).
pub const N: usize = 20;
/// Relations: every ordered pair of visible boxes, self-pairs included.
pub const R: usize = N * N;
/// Workspace arena floats (the published latent model's encoder needs 70,750 at 20 boxes;
/// the roller's gradient far less).
pub const F: usize = 73_728;
/// Latent width (the published latent model's).
pub const Z: usize = 100;
/// Roller history.
pub const H: usize = 5;
/// Steps of an episode; the goal is the pile after as many steps.
pub const EPISODE: usize = 40;
/// Graph dimensions of a box graph: state `[x, y, angle, vx, vy, w]`, relation attribute 0.
pub const DIMS: GraphDims = GraphDims {
    attr: 0,
    state: 6,
    action: 0,
    rel_attr: 1,
};

/// The graph the encoder sees: the visible boxes' states, every ordered pair as a relation
/// (receiver-major, self-pairs included), relation attribute 0.
pub fn graph(visible: &[[f32; 6]]) -> Result<Graph<N, R>, Error> {
    let mut g = Graph::new(DIMS)?;
    for s in visible {
        g.add_object(s, &[], &[])?;
    }
    for i in 0..visible.len() {
        for j in 0..visible.len() {
            g.add_relation(i, j, &[0.0])?;
        }
    }
    Ok(g)
}

/// One episode: the pile of rollout `index` of `seed`, and the goal.
#[derive(Clone, Debug)]
pub struct Episode {
    /// Seed of the pile.
    pub seed: u64,
    /// Index of the pile.
    pub index: u64,
    /// Every box's state after the goal pushes.
    pub goal_states: Vec<[f32; 6]>,
    /// Which boxes the camera sees in the goal.
    pub goal_vis: Vec<bool>,
    /// The goal's pusher velocity.
    pub goal_xdot: f32,
}

impl Episode {
    /// The goal's visible boxes' states.
    pub fn goal_visible(&self) -> Vec<[f32; 6]> {
        visible_states(&self.goal_states, &self.goal_vis)
    }
}

/// The pile of episode `index` of `seed` (settled, pusher at its start), and the episode's
/// generator after building it.
pub fn pile(seed: u64, index: u64) -> (BoxScene, Rng) {
    let mut rng = Rng::for_rollout(seed, index);
    let s = BoxScene::random(BoxParams::default(), &mut rng);
    (s, rng)
}

/// Episode `index` of `seed`: the goal is the pile after [`EPISODE`] steps, the first still,
/// then at a speed drawn from U(-400, -100).
pub fn episode(seed: u64, index: u64) -> Episode {
    let (mut s, mut rng) = pile(seed, index);
    let goal_xdot = rng.uniform_f32(-400.0, -100.0);
    let mut st = s.step(0.0);
    for _ in 1..EPISODE {
        st = s.step(goal_xdot);
    }
    let vis = s.visible(&st);
    Episode {
        seed,
        index,
        goal_states: st,
        goal_vis: vis,
        goal_xdot,
    }
}

/// The states of the boxes `vis` marks.
pub fn visible_states(states: &[[f32; 6]], vis: &[bool]) -> Vec<[f32; 6]> {
    states
        .iter()
        .zip(vis)
        .filter(|(_, v)| **v)
        .map(|(s, _)| *s)
        .collect()
}

/// Chamfer distance between the positions of two sets of boxes: the mean distance from each
/// box of `a` to the nearest of `b`, plus the same from `b` to `a` (infinite if either set
/// is empty).
pub fn chamfer(a: &[[f32; 6]], b: &[[f32; 6]]) -> f64 {
    if a.is_empty() || b.is_empty() {
        return f64::INFINITY;
    }
    let one = |p: &[[f32; 6]], q: &[[f32; 6]]| {
        p.iter()
            .map(|x| {
                q.iter()
                    .map(|y| ((x[0] - y[0]) as f64).hypot((x[1] - y[1]) as f64))
                    .fold(f64::INFINITY, f64::min)
            })
            .sum::<f64>()
            / p.len() as f64
    };
    one(a, b) + one(b, a)
}

/// Latent MPC settings.
#[derive(Clone, Debug)]
pub struct MpcSettings {
    /// Adam iterations per tick.
    pub iters: usize,
    /// Adam learning rate on the pusher velocity.
    pub lr: f32,
    /// The plan's first guess: pusher velocity.
    pub guess: f32,
}

impl Default for MpcSettings {
    fn default() -> Self {
        Self {
            iters: 20,
            lr: 30.0,
            guess: -250.0,
        }
    }
}

/// Memory of the latent MPC: the core's workspace and the planner.
pub type MpcMemory<'w> = (
    &'w mut Workspace<N, R, F>,
    &'w mut LatentPlanner<Z, H, EPISODE>,
);

/// The latent MPC of one episode: each tick it encodes the visible boxes, slides the
/// planner's window and plans the pusher's velocity to bring the latent at the episode's
/// end to the goal's.
pub struct BoxMpc<'b, 'w> {
    engine: Engine<'b, 'w, N, R, F>,
    planner: &'w mut LatentPlanner<Z, H, EPISODE>,
    goal: [f32; Z],
    cfg: LatentPlanConfig,
    /// Report of the last tick's planning.
    pub last: Option<PlanReport>,
}

impl<'b, 'w> BoxMpc<'b, 'w> {
    /// An MPC for `ep` with `model` in `mem`; the goal latent is the encoding of the goal's
    /// visible boxes, the plan starts at `settings.guess`. A model of another kind, latent
    /// width or history, or one whose encoder or roller gradient does not fit, is refused.
    pub fn new(
        model: Model<'b>,
        mem: MpcMemory<'w>,
        ep: &Episode,
        settings: &MpcSettings,
    ) -> Result<Self, Error> {
        if model.kind() != ModelKind::PartialObs {
            return Err(Error::CallWrongKind);
        }
        let need = model.roll_grad_floats().max(model.arena_floats(N, R));
        if need > F {
            return Err(Error::WorkspaceTooSmall {
                need_bytes: 4 * need,
                have_bytes: 4 * F,
            });
        }
        let (ws, planner) = mem;
        let mut engine = Engine::new(model, ws)?;
        let goal = encode(&mut engine, &ep.goal_visible())?;
        planner.reset();
        for a in planner.plan_mut().iter_mut() {
            a[1] = settings.guess;
        }
        let p = BoxParams::default();
        let mut controlled = [false; MAX_ACTION];
        controlled[1] = true;
        let mut lo = [f32::NEG_INFINITY; MAX_ACTION];
        let mut hi = [f32::INFINITY; MAX_ACTION];
        lo[1] = p.xdot[0];
        hi[1] = p.xdot[1];
        let cfg = LatentPlanConfig {
            iters: settings.iters,
            lr: settings.lr,
            controlled,
            lo,
            hi,
            integral: Some(Integral {
                pos: 0,
                vel: 1,
                dt: p.dt,
            }),
            terminal: EPISODE,
            running: 0.0,
        };
        Ok(Self {
            engine,
            planner,
            goal,
            cfg,
            last: None,
        })
    }

    /// Memory the MPC owns: workspace and planner, in bytes.
    pub fn memory_bytes() -> usize {
        Workspace::<N, R, F>::BYTES + LatentPlanner::<Z, H, EPISODE>::BYTES
    }

    /// Observes step `t`: the visible boxes' states and the action `[pusher x, xdot]` that
    /// led to them; slides the window.
    pub fn observe(&mut self, visible: &[[f32; 6]], action: [f32; 2]) -> Result<(), Error> {
        let z = encode(&mut self.engine, visible)?;
        self.planner.push(&z, &action)
    }

    /// Observes nothing at step `t` (a missed reading): the last latent is held, with the
    /// action applied, so the window stays one entry per tick.
    pub fn hold(&mut self, action: [f32; 2]) -> Result<(), Error> {
        let z = *self.planner.last_latent();
        self.planner.push(&z, &action)
    }

    /// Tick `t` passes without planning (no usable reading): the plan still moves one step
    /// (its first action is the one being replaced), as [`BoxMpc::plan`] would.
    pub fn skip(&mut self, t: usize) {
        if t > 0 {
            self.planner.shift();
        }
    }

    /// Plans at step `t` (after observing it) and returns the pusher velocity for step
    /// `t + 1`. The plan is shifted first (warm start; called once per tick); before the
    /// window is full, or at the last step, the current plan's first action is returned.
    pub fn plan(&mut self, t: usize) -> Result<f32, Error> {
        if t > 0 {
            self.planner.shift();
        }
        let remaining = EPISODE.saturating_sub(t + 1);
        if !self.planner.ready() || remaining == 0 {
            return Ok(self.planner.first_action()[1]);
        }
        let cfg = LatentPlanConfig {
            terminal: remaining,
            ..self.cfg.clone()
        };
        self.last = Some(self.planner.optimize(&mut self.engine, &self.goal, &cfg)?);
        Ok(self.planner.first_action()[1])
    }
}

/// Encodes visible boxes into a latent of width [`Z`].
fn encode(engine: &mut Engine<'_, '_, N, R, F>, visible: &[[f32; 6]]) -> Result<[f32; Z], Error> {
    let g = graph(visible)?;
    let e = engine.encode(&g)?;
    let mut z = [0f32; Z];
    if e.latent.len() != Z {
        return Err(Error::CallShape {
            what: "latent width",
            expected: Z,
            found: e.latent.len(),
        });
    }
    z.copy_from_slice(e.latent);
    Ok(z)
}

/// A box controller: the pusher velocity for the next step from the step just observed.
pub trait BoxController {
    /// Observes step `t` (every box's state, which the camera sees, the action that led
    /// there) and returns the pusher velocity of step `t + 1`.
    fn act(
        &mut self,
        t: usize,
        states: &[[f32; 6]],
        vis: &[bool],
        action: [f32; 2],
    ) -> Result<f32, Error>;
}

/// A constant pusher velocity (the baselines).
pub struct Constant(pub f32);

impl BoxController for Constant {
    fn act(&mut self, _: usize, _: &[[f32; 6]], _: &[bool], _: [f32; 2]) -> Result<f32, Error> {
        Ok(self.0)
    }
}

impl BoxController for BoxMpc<'_, '_> {
    fn act(
        &mut self,
        t: usize,
        states: &[[f32; 6]],
        vis: &[bool],
        action: [f32; 2],
    ) -> Result<f32, Error> {
        self.observe(&visible_states(states, vis), action)?;
        self.plan(t)
    }
}

/// An episode's outcome: the final Chamfer distance to the goal's visible boxes, every
/// box's position per step and the pusher's x per step.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// Final Chamfer distance.
    pub chamfer: f64,
    /// Box positions per step.
    pub frames: Vec<Vec<[f32; 2]>>,
    /// Pusher x per step.
    pub pusher: Vec<f32>,
}

/// Runs episode `ep` with `ctl` against the simulated pile: the first step still, then
/// [`EPISODE`] - 1 steps at the controller's velocities (kept within the scene's range).
pub fn run_episode(ep: &Episode, ctl: &mut dyn BoxController) -> Result<Outcome, Error> {
    let (mut s, _) = pile(ep.seed, ep.index);
    let p = BoxParams::default();
    let mut st = s.step(0.0);
    let mut action = [s.pusher_x, 0.0];
    let (mut frames, mut pusher) = (Vec::new(), Vec::new());
    for t in 0..EPISODE {
        frames.push(st.iter().map(|b| [b[0], b[1]]).collect());
        pusher.push(s.pusher_x);
        if t + 1 == EPISODE {
            break;
        }
        let vis = s.visible(&st);
        let xdot = ctl.act(t, &st, &vis, action)?;
        let xdot = xdot.max(p.xdot[0]).min(p.xdot[1]);
        st = s.step(xdot);
        action = [s.pusher_x, xdot];
    }
    let vis = s.visible(&st);
    Ok(Outcome {
        chamfer: chamfer(&visible_states(&st, &vis), &ep.goal_visible()),
        frames,
        pusher,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Chamfer distance: zero for equal sets, symmetric, the mean nearest distances.
    #[test]
    fn chamfer_is_the_sum_of_mean_nearest_distances() {
        let b = |x: f32, y: f32| [x, y, 0.0, 0.0, 0.0, 0.0];
        let a = [b(0.0, 0.0), b(10.0, 0.0)];
        let c = [b(0.0, 3.0)];
        assert_eq!(chamfer(&a, &a), 0.0);
        // a -> c: 3 and sqrt(109); c -> a: 3.
        let want = (3.0 + 109f64.sqrt()) / 2.0 + 3.0;
        assert!((chamfer(&a, &c) - want).abs() < 1e-9);
        assert_eq!(chamfer(&a, &c), chamfer(&c, &a));
        assert!(chamfer(&a, &[]).is_infinite());
    }

    /// The goal is reproducible and the constant push of the goal's own speed reaches it.
    #[test]
    fn the_goal_speed_reaches_the_goal() {
        let ep = episode(5, 0);
        assert_eq!(ep.goal_states, episode(5, 0).goal_states);
        let out = run_episode(&ep, &mut Constant(ep.goal_xdot)).unwrap();
        assert!(out.chamfer < 1e-3, "chamfer {}", out.chamfer);
        let hold = run_episode(&ep, &mut Constant(0.0)).unwrap();
        assert!(
            hold.chamfer > 10.0,
            "holding still reaches the goal: {}",
            hold.chamfer
        );
    }
}
