//! The rope's controllers: PD on the controlled masses, and MPC with a learned model
//! (shooting with Adam over a receding horizon, warm-started, with optional online
//! adaptation of the radius attributes), in memory the caller owns.

use super::{rope_graph, RopeGraph, HORIZON, IMPULSE_MAX, MCU_HORIZON, MCU_LR, MPC_F, N, R, SAFE};
use super::{MCU_F, MCU_N, MCU_R};
use crate::tick::{Policy, Reading};
use nalgebra::Vector2;
use propnet_core::control::{
    adapt_attribute_scale, adapt_attributes, GoalL2, PlanConfig, PlanReport, Planner,
};
use propnet_core::graph::{MAX_ACTION, MAX_ATTR, MAX_STATE};
use propnet_core::{Engine, Error, Graph, GraphGrad, Model, Work, Workspace};

/// What the MPC is asked to do: the rope's size, the cylinders' radii, and the goal position
/// of every mass.
#[derive(Clone, Debug, PartialEq)]
pub struct RopeGoal {
    /// Masses of the rope (at most [`super::MAX_MASSES`]).
    pub masses: usize,
    /// Radii of the two cylinders.
    pub cyl_radius: [f32; 2],
    /// Goal position of each mass (the first `masses` rows).
    pub goal: [[f32; 2]; N],
}

/// A rope controller: impulses for the two controlled masses from the sensed states.
pub trait RopeController {
    /// The impulses for masses `m - 2` and `m - 1` at step `t`.
    fn act(&mut self, t: usize, states: &[[f32; MAX_STATE]]) -> Result<[[f32; 2]; 2], Error>;
    /// What happened after an action: the states before, the action, the states after.
    fn observe(
        &mut self,
        _t: usize,
        _before: &[[f32; MAX_STATE]],
        _act: [[f32; 2]; 2],
        _after: &[[f32; MAX_STATE]],
    ) -> Result<(), Error> {
        Ok(())
    }
}

/// PD on the controlled masses: `impulse = kp (goal - p) - kd v`, saturated.
#[derive(Clone, Debug)]
pub struct Pd {
    /// Proportional gain (impulse per unit distance).
    pub kp: f32,
    /// Derivative gain (impulse per unit velocity).
    pub kd: f32,
    /// Goals of the two controlled masses.
    pub goal: [[f32; 2]; 2],
}

impl RopeController for Pd {
    fn act(&mut self, _t: usize, states: &[[f32; MAX_STATE]]) -> Result<[[f32; 2]; 2], Error> {
        // states: the masses, then the two cylinders; the controlled masses are the last two.
        let m = states.len().saturating_sub(2);
        if m < 2 {
            return Err(Error::GraphNoSuchObject { index: 1, count: m });
        }
        let mut out = [[0f32; 2]; 2];
        for (j, o) in out.iter_mut().enumerate() {
            let s = &states[m - 2 + j];
            let (p, v) = (Vector2::new(s[0], s[1]), Vector2::new(s[2], s[3]));
            let u = (Vector2::from(self.goal[j]) - p) * self.kp - v * self.kd;
            *o = u.map(|c| c.clamp(-IMPULSE_MAX, IMPULSE_MAX)).into();
        }
        Ok(out)
    }
}

/// Settings of the rope MPC.
#[derive(Clone, Debug)]
pub struct MpcSettings {
    /// Adam iterations per tick.
    pub iters: usize,
    /// Adam learning rate (impulse units).
    pub lr: f32,
    /// Multiplier of every radius attribute the model is given (1.15: the Bias condition).
    pub radius_scale: f32,
    /// Steps at the start of an episode with online adaptation of the radii (0: none).
    pub adapt_steps: usize,
    /// Adaptation learning rate.
    pub adapt_lr: f32,
    /// Adapt one factor shared by every radius ([`adapt_attribute_scale`]) instead of each
    /// object's radius on its own.
    pub adapt_shared: bool,
    /// The relations of the model's graph: the one it was trained on ([`RopeMpc::new`]
    /// refuses another layout than the blob records; [`graph_for`](super::graph_for) picks
    /// the blob's).
    pub graph: RopeGraph,
    /// Planning horizon: [`HORIZON`] or [`MCU_HORIZON`] (the planner's memory is sized
    /// by it at compile time), or [`AUTHORS_EPISODE`](super::AUTHORS_EPISODE) with
    /// `to_end`.
    pub horizon: usize,
    /// Adam iterations at the first tick (`None`: `iters`).
    pub first_iters: Option<usize>,
    /// Plan to the end of an episode of this many steps: at tick `t` the horizon is the
    /// `steps - t` steps left (at most `horizon`), and the goal is costed at its last one.
    pub to_end: Option<usize>,
    /// Weight of the goal cost at the steps before the horizon's last (1: every step alike).
    pub running: f32,
    /// Evaluate each tick's last Adam step and keep the best plan evaluated
    /// ([`PlanConfig::evaluate_last`]); off, a tick is one rollout shorter.
    pub evaluate_last: bool,
}

impl Default for MpcSettings {
    fn default() -> Self {
        Self {
            iters: 10,
            lr: 5.0,
            radius_scale: 1.0,
            adapt_steps: 0,
            adapt_lr: 0.5,
            adapt_shared: false,
            graph: RopeGraph::Full,
            horizon: HORIZON,
            first_iters: None,
            to_end: None,
            running: 1.0,
            evaluate_last: true,
        }
    }
}

impl MpcSettings {
    /// The microcontroller configuration: the chain graph, [`MCU_HORIZON`] steps, one Adam
    /// iteration per tick of step [`MCU_LR`], its plan kept unevaluated (`evaluate_last`
    /// off: a tick is one rollout and one backward pass; `docs/FIRMWARE.md` gives its
    /// Cortex-M4F cycles against the 3.36 M of a 50 Hz tick at 168 MHz).
    pub fn mcu() -> Self {
        Self {
            iters: 1,
            lr: MCU_LR,
            graph: RopeGraph::Chain,
            horizon: MCU_HORIZON,
            evaluate_last: false,
            ..Self::default()
        }
    }

    /// The authors' released MPC ([`Protocol::Authors`](super::Protocol::Authors)): the
    /// plan covers every step left to the episode's end and the goal is costed at the last
    /// (our choice where their protocol is silent: the metric is the final state), Adam with
    /// lr 3, 100 iterations at the first tick and 10 at each later one.
    pub fn authors() -> Self {
        Self {
            iters: 10,
            first_iters: Some(100),
            lr: 3.0,
            horizon: super::AUTHORS_EPISODE,
            to_end: Some(super::AUTHORS_EPISODE),
            running: 0.0,
            ..Self::default()
        }
    }
}

/// Bytes of a rope MPC's memory at `horizon` ([`RopeMpc::memory_bytes`]); `None` for a
/// horizon no static planner has.
pub fn mpc_memory_bytes(horizon: usize) -> Option<usize> {
    match horizon {
        HORIZON => Some(RopeMpc::<HORIZON>::memory_bytes()),
        MCU_HORIZON => Some(McuRopeMpc::memory_bytes()),
        super::AUTHORS_EPISODE => Some(RopeMpc::<{ super::AUTHORS_EPISODE }>::memory_bytes()),
        _ => None,
    }
}

/// The memory of a rope MPC over `H` steps: workspace, planner and gradient scratch.
pub type MpcMemory<
    'w,
    const H: usize,
    const NN: usize = N,
    const RR: usize = R,
    const F: usize = MPC_F,
> = (
    &'w mut Workspace<NN, RR, F>,
    &'w mut Planner<NN, RR, H>,
    &'w mut GraphGrad<NN, RR>,
);

/// The rope MPC of the microcontroller configuration ([`MpcSettings::mcu`]): the chain graph
/// of [`MCU_MASSES`](super::MCU_MASSES) masses, [`MCU_HORIZON`] steps, in [`MCU_F`] workspace floats.
pub type McuRopeMpc<'b, 'w> = RopeMpc<'b, 'w, MCU_HORIZON, MCU_N, MCU_R, MCU_F>;

/// MPC with a learned model: at every tick, shooting over `H` steps towards the goal
/// (by default every step of the horizon weighted equally; with `to_end`, over the steps
/// left to the episode's end), warm-started from the previous plan.
pub struct RopeMpc<
    'b,
    'w,
    const H: usize = HORIZON,
    const NN: usize = N,
    const RR: usize = R,
    const F: usize = MPC_F,
> {
    engine: Engine<'b, 'w, NN, RR, F>,
    planner: &'w mut Planner<NN, RR, H>,
    grad: &'w mut GraphGrad<NN, RR>,
    g: Graph<NN, RR>,
    m: usize,
    goal: GoalL2<NN>,
    cfg: PlanConfig<NN>,
    settings: MpcSettings,
    /// Report of the last tick's planning.
    pub last: Option<PlanReport>,
    /// Largest attribute change by adaptation so far.
    pub adapted: f32,
}

impl<'b, 'w, const H: usize, const NN: usize, const RR: usize, const F: usize>
    RopeMpc<'b, 'w, H, NN, RR, F>
{
    /// The graph the model is given: the task's, with the attributes adaptation has made.
    pub fn graph(&self) -> &Graph<NN, RR> {
        &self.g
    }

    /// An MPC for `task` with `model`, in the memory `mem` (workspace, planner,
    /// gradient scratch; statics in firmware). The plan starts at zero. `settings.horizon`
    /// must be `H`.
    pub fn new(
        model: Model<'b>,
        mem: MpcMemory<'w, H, NN, RR, F>,
        task: &RopeGoal,
        settings: MpcSettings,
    ) -> Result<Self, Error> {
        if settings.horizon != H {
            return Err(Error::CallParameter {
                what: "rope MPC: settings.horizon must be the planner's horizon",
            });
        }
        model.check_relations(settings.graph.layout())?;
        let (ws, planner, grad) = mem;
        let m = task.masses;
        if m < 2 || m + 2 > NN || m > super::MAX_MASSES {
            return Err(Error::CallParameter {
                what: "rope MPC: 2 masses or more, and 2 cylinders, within the graph's capacity",
            });
        }
        let need = model.grad_arena_floats(NN, RR);
        if need > F {
            return Err(Error::WorkspaceTooSmall {
                need_bytes: 4 * need,
                have_bytes: 4 * F,
            });
        }
        let engine = Engine::new(model, ws)?;
        let g = rope_graph(m, task.cyl_radius, settings.radius_scale, settings.graph)?;
        let mut goal = GoalL2::<NN> {
            goal: [[0.0; 2]; NN],
            mask: [false; NN],
            horizon: H,
            running: settings.running,
        };
        for ((g, on), t) in goal
            .goal
            .iter_mut()
            .zip(&mut goal.mask)
            .zip(&task.goal)
            .take(m)
        {
            *g = *t;
            *on = true;
        }
        let mut controlled = [false; NN];
        // The two free-end masses (m >= 2 above).
        for c in controlled.iter_mut().take(m).skip(m - 2) {
            *c = true;
        }
        let cfg = PlanConfig {
            iters: settings.iters,
            lr: settings.lr,
            controlled,
            lo: [-IMPULSE_MAX; MAX_ACTION],
            hi: [IMPULSE_MAX; MAX_ACTION],
            evaluate_last: settings.evaluate_last,
        };
        *planner.plan_mut() = [[[0.0; MAX_ACTION]; NN]; H];
        Ok(Self {
            engine,
            planner,
            grad,
            g,
            m,
            goal,
            cfg,
            settings,
            last: None,
            adapted: 0.0,
        })
    }

    /// Bytes of the MPC's memory: the workspace and the planner (the per-step states, the
    /// plan and Adam's moments), plus the gradient scratch.
    pub fn memory_bytes() -> usize {
        Workspace::<NN, RR, F>::BYTES
            + Planner::<NN, RR, H>::BYTES
            + core::mem::size_of::<GraphGrad<NN, RR>>()
    }

    /// The radius attributes the model currently uses, object by object.
    pub fn radii(&self) -> impl Iterator<Item = f32> + '_ {
        (0..self.g.n_objects()).filter_map(|i| self.g.attr(i).map(|a| a[2]))
    }

    fn load(&mut self, states: &[[f32; MAX_STATE]]) -> Result<(), Error> {
        for (i, s) in states.iter().enumerate().take(self.g.n_objects()) {
            self.g.set_state(i, &s[..4])?;
        }
        Ok(())
    }
}

impl<const H: usize, const NN: usize, const RR: usize, const F: usize> RopeController
    for RopeMpc<'_, '_, H, NN, RR, F>
{
    fn act(&mut self, t: usize, states: &[[f32; MAX_STATE]]) -> Result<[[f32; 2]; 2], Error> {
        self.load(states)?;
        if t > 0 {
            self.planner.shift();
        }
        if let Some(steps) = self.settings.to_end {
            self.goal.horizon = self.planner.set_horizon(steps.saturating_sub(t));
        }
        self.cfg.iters = match (t, self.settings.first_iters) {
            (0, Some(first)) => first,
            _ => self.settings.iters,
        };
        let rep = self.planner.optimize(
            &mut self.engine,
            &mut (),
            &self.g,
            &mut self.goal,
            &self.cfg,
        )?;
        self.last = Some(rep);
        let a = self.planner.first_action();
        // The two free-end masses: the last two of the rope (`new` refuses fewer than 2).
        let end = |k: usize| {
            a.get(self.m.wrapping_sub(k))
                .map_or([0.0; 2], |ak| [ak[0], ak[1]])
        };
        Ok([end(2), end(1)])
    }

    fn observe(
        &mut self,
        t: usize,
        before: &[[f32; MAX_STATE]],
        act: [[f32; 2]; 2],
        after: &[[f32; MAX_STATE]],
    ) -> Result<(), Error> {
        if t >= self.settings.adapt_steps {
            return Ok(());
        }
        self.load(before)?;
        let n = self.g.n_objects();
        for i in 0..n {
            let a = if i + 2 == self.m {
                act[0]
            } else if i + 1 == self.m {
                act[1]
            } else {
                [0.0; 2]
            };
            self.g.set_action(i, &a)?;
        }
        let mut mask = [[false; MAX_ATTR]; NN];
        for m in mask.iter_mut().take(n) {
            m[2] = true;
        }
        let adapt = if self.settings.adapt_shared {
            adapt_attribute_scale
        } else {
            adapt_attributes
        };
        let rep = adapt(
            &mut self.engine,
            &mut self.g,
            &after[..n],
            &mask,
            self.settings.adapt_lr,
            0.5,
            self.grad,
        )?;
        self.adapted = self.adapted.max(rep.max_change);
        for i in 0..n {
            self.g.set_action(i, &[0.0; 2])?;
        }
        Ok(())
    }
}

impl<const H: usize, const NN: usize, const RR: usize, const F: usize> Policy
    for RopeMpc<'_, '_, H, NN, RR, F>
{
    type Action = [[f32; 2]; 2];
    fn safe(&self) -> Self::Action {
        SAFE
    }
    fn act(&mut self, t: usize, r: &Reading) -> Result<Self::Action, Error> {
        RopeController::act(self, t, r.rows())
    }
    fn finite(a: &Self::Action) -> bool {
        a.iter().flatten().all(|v| v.is_finite())
    }
    fn work(&self) -> Work {
        self.engine.work()
    }
}
