//! The rope task (paper §5.3): move the rope to a goal configuration by impulses on the two
//! masses at its free end. The graph the core sees, goals made by random forces, and the
//! controllers: PD on the controlled masses, and MPC with a learned model (shooting with
//! Adam over a receding horizon, warm-started, with optional online adaptation of the
//! attributes).

use propnet_core::blob::Relations;
use propnet_core::control::{adapt_attributes, GoalL2, PlanConfig, PlanReport, Planner};
use propnet_core::graph::{MAX_ACTION, MAX_ATTR, MAX_STATE};
use propnet_core::{Engine, Error, Graph, GraphDims, GraphGrad, Model, Workspace};
use propnet_scenes::{Rng, Rope, RopeGraph, RopeParams};

/// Object capacity: up to 20 masses and 2 cylinders.
pub const N: usize = 22;
/// Relation capacity: 20² + 2·20 + 2·19 + 2·18 at 20 masses.
pub const R: usize = 514;
/// Planning horizon (steps of 0.02 s).
pub const HORIZON: usize = 10;
/// Planning horizon of the microcontroller configuration: the longest whose tick (one Adam
/// iteration with the chain-graph rope model) fits 50 Hz on a 168 MHz Cortex-M4F.
pub const MCU_HORIZON: usize = 3;
/// Adam's step of the microcontroller configuration (impulse units; chosen on the episodes
/// of seed 2020 among 10, 20, 30, 40, 60; evaluation uses seed 2019).
pub const MCU_LR: f32 = 40.0;
/// Steps of an episode (0.8 s).
pub const EPISODE: usize = 40;
/// Steps of random forces that make the goal.
pub const GOAL_STEPS: usize = 40;
/// Warm-up steps of the random initial rope, as in the datasets.
pub const WARMUP: usize = 5;
/// Largest impulse component on a controlled mass (actuator saturation).
pub const IMPULSE_MAX: f32 = 60.0;
/// Workspace floats of the rope MPC (gradient calls at 22 objects / 514 relations).
pub const MPC_F: usize = 196_608;

/// The rope graph's feature lengths: attributes `[moving, fixed, radius]`, state
/// `[x, y, vx, vy]`, action `[ix, iy]`, relation one-hot `[collision, one-hop, two-hop]`.
pub const DIMS: GraphDims = GraphDims {
    attr: 3,
    state: 4,
    action: 2,
    rel_attr: 3,
};

/// The relation layout of `graph` as a blob records it.
pub const fn relations(graph: RopeGraph) -> Relations {
    match graph {
        RopeGraph::Full => Relations::Full,
        RopeGraph::Chain => Relations::Chain,
    }
}

/// The rope graph to build for `model`: `flag` when given (refused with
/// [`Error::GraphRelations`] if the blob records another layout), else the layout the blob
/// records ([`RopeGraph::Full`] for a blob that records none).
pub fn graph_for(model: &Model<'_>, flag: Option<RopeGraph>) -> Result<RopeGraph, Error> {
    match (flag, model.spec().relations) {
        (Some(g), _) => model.check_relations(relations(g)).map(|()| g),
        (None, Relations::Chain) => Ok(RopeGraph::Chain),
        (None, Relations::Full | Relations::Unrecorded) => Ok(RopeGraph::Full),
    }
}

/// The core graph of a rope of `m` masses (mass 0 pinned) and two cylinders of radii
/// `cyl_radius`, every radius attribute multiplied by `radius_scale`, with the relations of
/// `graph`; zero states.
pub fn rope_graph(
    m: usize,
    cyl_radius: [f32; 2],
    radius_scale: f32,
    graph: RopeGraph,
) -> Result<Graph<N, R>, Error> {
    const ONE_HOT: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let mut g = Graph::new(DIMS)?;
    let r = RopeParams::default().radius as f32;
    for k in 0..m {
        let a = if k == 0 { [0.0, 1.0, r] } else { [1.0, 0.0, r] };
        g.add_object(&[0.0; 4], &[a[0], a[1], a[2] * radius_scale], &[0.0; 2])?;
    }
    for c in cyl_radius {
        g.add_object(&[0.0; 4], &[0.0, 1.0, c * radius_scale], &[0.0; 2])?;
    }
    for (rv, sd, t) in propnet_scenes::rope::relations_of(m, graph) {
        g.add_relation(rv, sd, &ONE_HOT[t])?;
    }
    Ok(g)
}

/// What the controller senses: each mass's position and last recorded velocity, then the
/// cylinders (at rest), as state rows.
pub fn sense(rope: &Rope, vel: &[[f64; 2]]) -> Vec<[f32; MAX_STATE]> {
    let mut rows = Vec::with_capacity(rope.pos.len() + 2);
    for (q, v) in rope.pos.iter().zip(vel) {
        let mut r = [0f32; MAX_STATE];
        r[..4].copy_from_slice(&[q[0] as f32, q[1] as f32, v[0] as f32, v[1] as f32]);
        rows.push(r);
    }
    for c in rope.cylinders {
        let mut r = [0f32; MAX_STATE];
        r[..2].copy_from_slice(&[c[0] as f32, c[1] as f32]);
        rows.push(r);
    }
    rows
}

/// One episode: the initial rope, its recorded velocities, and the goal positions of the
/// masses (where `GOAL_STEPS` steps of random forces, like the datasets', take it).
#[derive(Clone, Debug)]
pub struct Episode {
    /// The rope at the start.
    pub init: Rope,
    /// Its recorded velocities at the start.
    pub init_vel: Vec<[f64; 2]>,
    /// Goal position of every mass.
    pub goal: Vec<[f64; 2]>,
}

/// Episode `index` of `seed` for a rope of `masses` masses.
pub fn episode(masses: usize, seed: u64, index: u64) -> Episode {
    let params = RopeParams {
        masses,
        ..RopeParams::default()
    };
    let mut rng = Rng::for_rollout(seed, index);
    let mut rope = Rope::random(params, &mut rng, WARMUP);
    let a = rope.random_impulses(&mut rng);
    let init_vel = rope.step(&a);
    let init = rope.clone();
    for _ in 0..GOAL_STEPS {
        let a = rope.random_impulses(&mut rng);
        rope.step(&a);
    }
    Episode {
        init,
        init_vel,
        goal: rope.pos.clone(),
    }
}

/// The task metric: mean over masses and coordinates of the squared distance to the goal.
pub fn goal_mse(pos: &[[f64; 2]], goal: &[[f64; 2]]) -> f64 {
    let n = pos.len().min(goal.len()).max(1);
    pos.iter()
        .zip(goal)
        .map(|(p, g)| (p[0] - g[0]).powi(2) + (p[1] - g[1]).powi(2))
        .sum::<f64>()
        / (2 * n) as f64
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
            for k in 0..2 {
                let u = self.kp * (self.goal[j][k] - s[k]) - self.kd * s[2 + k];
                o[k] = u.clamp(-IMPULSE_MAX, IMPULSE_MAX);
            }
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
    /// The relations of the model's graph: the one it was trained on ([`RopeMpc::new`]
    /// refuses another layout than the blob records; [`graph_for`] picks the blob's).
    pub graph: RopeGraph,
    /// Planning horizon: [`HORIZON`] or [`MCU_HORIZON`] (the planner's memory is sized
    /// by it at compile time).
    pub horizon: usize,
}

impl Default for MpcSettings {
    fn default() -> Self {
        Self {
            iters: 10,
            lr: 5.0,
            radius_scale: 1.0,
            adapt_steps: 0,
            adapt_lr: 0.5,
            graph: RopeGraph::Full,
            horizon: HORIZON,
        }
    }
}

impl MpcSettings {
    /// The microcontroller configuration: the chain graph, [`MCU_HORIZON`] steps, one Adam
    /// iteration per tick of step [`MCU_LR`] (the tick of `models/rope-mcu.pnb` fits 3.3 M
    /// Cortex-M4F instructions: 50 Hz at 168 MHz).
    pub fn mcu() -> Self {
        Self {
            iters: 1,
            lr: MCU_LR,
            graph: RopeGraph::Chain,
            horizon: MCU_HORIZON,
            ..Self::default()
        }
    }
}

/// Bytes of a rope MPC's memory at `horizon` ([`RopeMpc::memory_bytes`]); `None` for a
/// horizon no static planner has.
pub fn mpc_memory_bytes(horizon: usize) -> Option<usize> {
    match horizon {
        HORIZON => Some(RopeMpc::<HORIZON>::memory_bytes()),
        MCU_HORIZON => Some(RopeMpc::<MCU_HORIZON>::memory_bytes()),
        _ => None,
    }
}

/// The memory of a rope MPC over `H` steps: workspace, planner and gradient scratch.
pub type MpcMemory<'w, const H: usize> = (
    &'w mut Workspace<N, R, MPC_F>,
    &'w mut Planner<N, R, H>,
    &'w mut GraphGrad<N, R>,
);

/// MPC with a learned model: at every tick, shooting over `H` steps towards the goal
/// (every step of the horizon weighted equally), warm-started from the previous plan.
pub struct RopeMpc<'b, 'w, const H: usize = HORIZON> {
    engine: Engine<'b, 'w, N, R, MPC_F>,
    planner: &'w mut Planner<N, R, H>,
    grad: &'w mut GraphGrad<N, R>,
    g: Graph<N, R>,
    m: usize,
    goal: GoalL2<N>,
    cfg: PlanConfig<N>,
    settings: MpcSettings,
    /// Report of the last tick's planning.
    pub last: Option<PlanReport>,
    /// Largest attribute change by adaptation so far.
    pub adapted: f32,
}

impl<'b, 'w, const H: usize> RopeMpc<'b, 'w, H> {
    /// An MPC for episode `ep` with `model`, in the memory `mem` (workspace, planner,
    /// gradient scratch; statics in firmware). The plan starts at zero. `settings.horizon`
    /// must be `H`.
    pub fn new(
        model: Model<'b>,
        mem: MpcMemory<'w, H>,
        ep: &Episode,
        settings: MpcSettings,
    ) -> Result<Self, Error> {
        if settings.horizon != H {
            return Err(Error::CallParameter {
                what: "rope MPC: settings.horizon must be the planner's horizon",
            });
        }
        model.check_relations(relations(settings.graph))?;
        let (ws, planner, grad) = mem;
        let m = ep.init.pos.len();
        let need = model.grad_arena_floats(N, R);
        if need > MPC_F {
            return Err(Error::WorkspaceTooSmall {
                need_bytes: 4 * need,
                have_bytes: 4 * MPC_F,
            });
        }
        let engine = Engine::new(model, ws)?;
        let radii = ep.init.cyl_radius.map(|r| r as f32);
        let g = rope_graph(m, radii, settings.radius_scale, settings.graph)?;
        let mut goal = GoalL2::<N> {
            goal: [[0.0; 2]; N],
            mask: [false; N],
            horizon: H,
            running: 1.0,
        };
        for (k, q) in ep.goal.iter().enumerate() {
            goal.goal[k] = [q[0] as f32, q[1] as f32];
            goal.mask[k] = true;
        }
        let mut controlled = [false; N];
        controlled[m - 2] = true;
        controlled[m - 1] = true;
        let cfg = PlanConfig {
            iters: settings.iters,
            lr: settings.lr,
            controlled,
            lo: [-IMPULSE_MAX; MAX_ACTION],
            hi: [IMPULSE_MAX; MAX_ACTION],
        };
        *planner.plan_mut() = [[[0.0; MAX_ACTION]; N]; H];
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
        Workspace::<N, R, MPC_F>::BYTES
            + Planner::<N, R, H>::BYTES
            + core::mem::size_of::<GraphGrad<N, R>>()
    }

    /// The radius attributes the model currently uses.
    pub fn radii(&self) -> Vec<f32> {
        (0..self.g.n_objects())
            .filter_map(|i| self.g.attr(i).map(|a| a[2]))
            .collect()
    }

    fn load(&mut self, states: &[[f32; MAX_STATE]]) -> Result<(), Error> {
        for (i, s) in states.iter().enumerate().take(self.g.n_objects()) {
            self.g.set_state(i, &s[..4])?;
        }
        Ok(())
    }
}

impl<const H: usize> RopeController for RopeMpc<'_, '_, H> {
    fn act(&mut self, t: usize, states: &[[f32; MAX_STATE]]) -> Result<[[f32; 2]; 2], Error> {
        self.load(states)?;
        if t > 0 {
            self.planner.shift();
        }
        let rep = self.planner.optimize(
            &mut self.engine,
            &mut (),
            &self.g,
            &mut self.goal,
            &self.cfg,
        )?;
        self.last = Some(rep);
        let a = self.planner.first_action();
        let (i, j) = (self.m - 2, self.m - 1);
        Ok([[a[i][0], a[i][1]], [a[j][0], a[j][1]]])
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
        let mut mask = [[false; MAX_ATTR]; N];
        for m in mask.iter_mut().take(n) {
            m[2] = true;
        }
        let rep = adapt_attributes(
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

/// Runs an episode with `ctl` against the ground-truth rope; returns the final goal MSE.
/// With `frames`, the masses' positions after every step are appended to it.
pub fn run_episode(
    ep: &Episode,
    ctl: &mut dyn RopeController,
    mut frames: Option<&mut Vec<Vec<[f64; 2]>>>,
) -> Result<f64, Error> {
    let mut rope = ep.init.clone();
    let mut vel = ep.init_vel.clone();
    let m = rope.pos.len();
    for t in 0..EPISODE {
        let before = sense(&rope, &vel);
        let a = ctl.act(t, &before)?;
        let mut imp = vec![[0.0f64; 2]; m];
        for (j, ak) in a.iter().enumerate() {
            let u = ak.map(|v| v.clamp(-IMPULSE_MAX, IMPULSE_MAX) as f64);
            imp[m - 2 + j] = u;
        }
        vel = rope.step(&imp);
        if let Some(f) = frames.as_deref_mut() {
            f.push(rope.pos.clone());
        }
        let after = sense(&rope, &vel);
        ctl.observe(t, &before, a, &after)?;
    }
    Ok(goal_mse(&rope.pos, &ep.goal))
}
