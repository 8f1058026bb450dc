//! The latent MPC (shooting on the pusher's velocity in the latent model's space,
//! [`LatentPlanner`]) in memory the caller owns, the per-tick policy around it, and the
//! constant-push baseline.

use super::{graph, BoxParams, EPISODE, F, H, N, R, Z};
use crate::tick::{Policy, Reading};
use propnet_core::control::{Integral, LatentPlanConfig, LatentPlanner, PlanReport};
use propnet_core::graph::MAX_ACTION;
use propnet_core::{Engine, Error, Model, ModelKind, Work, Workspace};

/// Latent MPC settings.
#[derive(Clone, Debug)]
pub struct MpcSettings {
    /// Adam iterations per tick.
    pub iters: usize,
    /// Adam learning rate on the pusher velocity.
    pub lr: f32,
    /// The plan's first guess: pusher velocity.
    pub guess: f32,
    /// Constant pusher velocities over the pusher's range tried each tick before Adam
    /// ([`LatentPlanConfig::scan`]; 0: none).
    pub scan: usize,
    /// How much the scan favours harder pushes: each candidate's score, the logarithm of
    /// its cost (summed over an ensemble's members), is raised by `push_bias` times its
    /// first velocity's fraction of the pusher's range (0 at the hardest push, 1 at the
    /// slowest). Among candidates of about the same predicted cost the harder push then wins:
    /// a pile left short of the goal costs more than one pushed past it (docs/CONTROL.md).
    /// 0: the cheapest candidate; for the scan alone (`iters` 0).
    pub push_bias: f32,
}

impl Default for MpcSettings {
    /// The scan alone: each tick, the cheapest of the warm-started plan and 12 constant
    /// velocities, no Adam step (chosen on validation episodes of the authors' protocol,
    /// where Adam's steps on our models' rollers ended farther from the goal; docs/CONTROL.md).
    fn default() -> Self {
        Self {
            iters: 0,
            lr: 30.0,
            guess: -250.0,
            scan: 12,
            push_bias: 0.0,
        }
    }
}

/// Memory of the latent MPC over episodes of `T` steps: the core's workspace and the planner.
pub type MpcMemory<'w, const T: usize = EPISODE> =
    (&'w mut Workspace<N, R, F>, &'w mut LatentPlanner<Z, H, T>);

/// The latent MPC of one episode of `T` steps: each tick it encodes the visible boxes, slides
/// the planner's window and plans the pusher's velocity to bring the latent at the episode's
/// end to the goal's.
pub struct BoxMpc<'b, 'w, const T: usize = EPISODE> {
    engine: Engine<'b, 'w, N, R, F>,
    planner: &'w mut LatentPlanner<Z, H, T>,
    goal: [f32; Z],
    cfg: LatentPlanConfig,
    push_bias: f32,
    /// Report of the last tick's planning (none where [`MpcSettings::push_bias`] planned).
    pub last: Option<PlanReport>,
}

impl<'b, 'w, const T: usize> BoxMpc<'b, 'w, T> {
    /// An MPC with `model` in `mem` towards the pile whose visible boxes are `goal_visible`
    /// (the goal latent is their encoding); the plan starts at `settings.guess`. A model of
    /// another kind, latent width or history, or one whose encoder or roller gradient does
    /// not fit, is refused, and so is a push bias that is not finite or comes with Adam
    /// iterations or without a scan.
    pub fn new(
        model: Model<'b>,
        mem: MpcMemory<'w, T>,
        goal_visible: &[[f32; 6]],
        settings: &MpcSettings,
    ) -> Result<Self, Error> {
        if model.kind() != ModelKind::PartialObs {
            return Err(Error::CallWrongKind);
        }
        let b = settings.push_bias;
        if !b.is_finite() || (b != 0.0 && (settings.iters != 0 || settings.scan == 0)) {
            return Err(Error::CallParameter {
                what: "a push bias is finite, for the scan alone (no Adam iterations)",
            });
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
        let goal = encode(&mut engine, goal_visible)?;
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
            terminal: T,
            running: 0.0,
            scan: settings.scan,
        };
        Ok(Self {
            engine,
            planner,
            goal,
            cfg,
            push_bias: b,
            last: None,
        })
    }

    /// Memory the MPC owns: workspace and planner, in bytes.
    pub fn memory_bytes() -> usize {
        Workspace::<N, R, F>::BYTES + LatentPlanner::<Z, H, T>::BYTES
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
        let Some(cfg) = self.tick_config(t) else {
            return Ok(self.planner.first_action()[1]);
        };
        if self.push_bias != 0.0 {
            self.last = None;
            let mut cand = [[0.0; MAX_ACTION]; T];
            let mut best = [[0.0; MAX_ACTION]; T];
            return scan_members(core::slice::from_mut(self), &cfg, &mut cand, &mut best);
        }
        self.last = Some(self.planner.optimize(&mut self.engine, &self.goal, &cfg)?);
        Ok(self.planner.first_action()[1])
    }

    /// The start of planning at step `t`: shifts the plan (warm start; after the first
    /// step) and gives this tick's planning settings, the predictions to the episode's end,
    /// or `None` where no plan is made (the window not full yet, or the last step).
    fn tick_config(&mut self, t: usize) -> Option<LatentPlanConfig> {
        if t > 0 {
            self.planner.shift();
        }
        let remaining = T.saturating_sub(t + 1);
        (self.planner.ready() && remaining > 0).then(|| LatentPlanConfig {
            terminal: remaining,
            ..self.cfg.clone()
        })
    }
}

/// The latent MPC over an ensemble of latent models, each a [`BoxMpc`] in memory the caller
/// owns. Every member encodes the observations into its own latent space and window; each
/// tick the scan's candidates (the shared warm-started plan and the constant velocities of
/// [`MpcSettings::scan`]) are scored by the sum over the members of the logarithm of each
/// member's cost, that is by the product of their costs, in which each member's latent scale
/// cancels out (plus the members' [`MpcSettings::push_bias`]); the best becomes every
/// member's plan (ties keep the earlier candidate, as [`LatentPlanner::optimize`]'s scan
/// does). The members' errors are partly independent, and a candidate must be near the goal
/// in every member's latent to win. There are no Adam steps: members made with `iters > 0`
/// are refused.
pub struct BoxEnsemble<'m, 'b, 'w, const T: usize = EPISODE> {
    members: &'m mut [BoxMpc<'b, 'w, T>],
    cand: [[f32; MAX_ACTION]; T],
    best: [[f32; MAX_ACTION]; T],
}

impl<'m, 'b, 'w, const T: usize> BoxEnsemble<'m, 'b, 'w, T> {
    /// The ensemble of `members` (at least one; each made towards the same goal pile, with
    /// the same settings, no Adam iterations and a scan).
    pub fn new(members: &'m mut [BoxMpc<'b, 'w, T>]) -> Result<Self, Error> {
        let Some(first) = members.first() else {
            return Err(Error::CallParameter {
                what: "an ensemble needs at least one member",
            });
        };
        let (scan, guess, bias) = (first.cfg.scan, first.planner.plan()[0][1], first.push_bias);
        if members.iter().any(|m| {
            m.cfg.iters != 0
                || m.cfg.scan != scan
                || m.planner.plan()[0][1] != guess
                || m.push_bias.to_bits() != bias.to_bits()
        }) || scan == 0
        {
            return Err(Error::CallParameter {
                what: "ensemble members: one scan, first guess and push bias, no Adam iterations",
            });
        }
        Ok(Self {
            members,
            cand: [[0.0; MAX_ACTION]; T],
            best: [[0.0; MAX_ACTION]; T],
        })
    }

    /// Observes step `t` in every member ([`BoxMpc::observe`]).
    pub fn observe(&mut self, visible: &[[f32; 6]], action: [f32; 2]) -> Result<(), Error> {
        self.members
            .iter_mut()
            .try_for_each(|m| m.observe(visible, action))
    }

    /// Plans at step `t` (after observing it) and returns the pusher velocity for step
    /// `t + 1`, as [`BoxMpc::plan`] does with the ensemble's score.
    pub fn plan(&mut self, t: usize) -> Result<f32, Error> {
        let [first, rest @ ..] = &mut *self.members else {
            return Err(Error::CallParameter {
                what: "an ensemble needs at least one member",
            });
        };
        // Every member observed the same steps: its window is as full as the first's.
        let cfg = first.tick_config(t);
        for m in rest.iter_mut() {
            m.tick_config(t);
        }
        let Some(cfg) = cfg else {
            return Ok(first.planner.first_action()[1]);
        };
        scan_members(self.members, &cfg, &mut self.cand, &mut self.best)
    }
}

/// The scan of [`BoxEnsemble::plan`] over `members` (one member: a [`BoxMpc`] with a push
/// bias), with this tick's `cfg`, in the buffers `cand` (the warm-started plan every member
/// holds) and `best`: scores each candidate by the sum of the members' log costs, plus the
/// push bias, makes the best every member's plan and returns its first velocity.
fn scan_members<const T: usize>(
    members: &mut [BoxMpc<'_, '_, T>],
    cfg: &LatentPlanConfig,
    cand: &mut [[f32; MAX_ACTION]; T],
    best: &mut [[f32; MAX_ACTION]; T],
) -> Result<f32, Error> {
    let Some(first) = members.first() else {
        return Err(Error::CallParameter {
            what: "an ensemble needs at least one member",
        });
    };
    let bias = first.push_bias;
    // Candidate 0 is the warm-started plan (every member holds the same one).
    *cand = *first.planner.plan();
    let mut best_score = f32::INFINITY;
    for j in 0..=cfg.scan {
        let mut score = 0.0;
        for m in members.iter_mut() {
            *m.planner.plan_mut() = *cand;
            if j > 0 {
                m.planner.set_scan_candidate(cfg, j - 1);
            }
            let c = m.planner.cost(&mut m.engine, &m.goal, cfg)?;
            score += libm::logf(c.max(f32::MIN_POSITIVE));
        }
        // The plan as the last member's cost integrated it.
        let Some(last) = members.last() else {
            break;
        };
        let plan = *last.planner.plan();
        if bias != 0.0 {
            score += bias * (plan[0][1] - cfg.lo[1]) / (cfg.hi[1] - cfg.lo[1]);
        }
        if score < best_score {
            best_score = score;
            *best = plan;
        }
    }
    for m in members.iter_mut() {
        *m.planner.plan_mut() = *best;
    }
    Ok(best[0][1])
}

impl<const T: usize> BoxController for BoxEnsemble<'_, '_, '_, T> {
    fn act(
        &mut self,
        t: usize,
        states: &[[f32; 6]],
        vis: &[bool],
        action: [f32; 2],
    ) -> Result<f32, Error> {
        let (rows, n) = super::visible_rows(states, vis);
        self.observe(&rows[..n], action)?;
        self.plan(t)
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

impl<const T: usize> BoxController for BoxMpc<'_, '_, T> {
    fn act(
        &mut self,
        t: usize,
        states: &[[f32; 6]],
        vis: &[bool],
        action: [f32; 2],
    ) -> Result<f32, Error> {
        let (rows, n) = super::visible_rows(states, vis);
        self.observe(&rows[..n], action)?;
        self.plan(t)
    }
}

/// The box controller: the latent MPC, with the pusher's x dead-reckoned from the emitted
/// velocities (the action that led to each observation).
pub struct BoxPolicy<'b, 'w> {
    mpc: BoxMpc<'b, 'w>,
    /// The action `[pusher x, xdot]` that led to the coming observation.
    action: [f32; 2],
    dt: f32,
}

impl<'b, 'w> BoxPolicy<'b, 'w> {
    /// A box policy over `mpc`, the pusher starting at `x0`, still.
    pub fn new(mpc: BoxMpc<'b, 'w>, x0: f32) -> Self {
        Self {
            mpc,
            action: [x0, 0.0],
            dt: BoxParams::default().dt,
        }
    }
}

impl Policy for BoxPolicy<'_, '_> {
    type Action = f32;
    /// The pusher stops.
    fn safe(&self) -> f32 {
        0.0
    }
    fn act(&mut self, t: usize, r: &Reading) -> Result<f32, Error> {
        let mut vis = [[0f32; 6]; N];
        let n = r.rows().len().min(N);
        for (v, row) in vis.iter_mut().zip(r.rows()) {
            v.copy_from_slice(&row[..6]);
        }
        self.mpc.observe(&vis[..n], self.action)?;
        self.mpc.plan(t)
    }
    fn missed(&mut self, t: usize) {
        // One window entry per tick; an error here (nothing observed yet) leaves the
        // window as it is, and planning waits for a full window.
        let _ = self.mpc.hold(self.action);
        self.mpc.skip(t);
    }
    fn emitted(&mut self, a: &f32) {
        self.action = [self.action[0] + a * self.dt, *a];
    }
    fn work(&self) -> Work {
        self.mpc.engine.work()
    }
    fn finite(a: &f32) -> bool {
        a.is_finite()
    }
}
