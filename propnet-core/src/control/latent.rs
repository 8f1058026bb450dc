//! Shooting in the latent space of the partial-observation model (box pushing): the roller
//! predicts the next latent from a window of `H` latents and actions; the plan is the future
//! actions; the cost is L2 between predicted latents and a goal latent; gradients come from
//! back-propagation through the roller (`Engine::roll_vjp`, activations recomputed).
//!
//! Time convention (as the datasets record it): the action `a_t` is the one that produced the
//! state `s_t`, and the roller predicts `z_{t+1}` from `z_{t-H+1..=t}` and `a_{t-H+1..=t}`.
//! At time `t` the window holds the `H` last observed latents and actions; the plan is
//! `a_{t+1}, ..., a_{t+T}`, and prediction `k` (0-based) is `z_{t+1+k}`.

use super::adam::adam_update;
use super::shooting::{shoot, PlanReport};
use crate::error::{Error, Result};
use crate::graph::MAX_ACTION;
use crate::model::Engine;
use crate::ModelKind;

/// An action component that integrates another one: `a[pos] = previous a[pos] + dt * a[vel]`
/// (the pusher's x from its velocity). Only `vel` is a control; `pos` follows it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Integral {
    /// The integrated component (a position).
    pub pos: usize,
    /// The component it integrates (a velocity).
    pub vel: usize,
    /// Time step.
    pub dt: f32,
}

/// How to plan in latent space.
#[derive(Clone, Debug)]
pub struct LatentPlanConfig {
    /// Adam iterations per call (the fixed budget).
    pub iters: usize,
    /// Adam's learning rate, in action units.
    pub lr: f32,
    /// Action components that are controls; the others keep the plan's values (or follow
    /// `integral`).
    pub controlled: [bool; MAX_ACTION],
    /// Lower bound of each controlled component.
    pub lo: [f32; MAX_ACTION],
    /// Upper bound of each controlled component.
    pub hi: [f32; MAX_ACTION],
    /// An integrated component, if any.
    pub integral: Option<Integral>,
    /// Predictions to make, `1..=T`: the cost's last term is on prediction `terminal - 1`
    /// (`z_{t+terminal}`); nothing after it is computed (a goal at an episode's end).
    pub terminal: usize,
    /// Weight of the predictions before the terminal one (the terminal's is 1).
    pub running: f32,
    /// Constant plans tried before Adam (0: none). Candidate `j` of `scan` sets every
    /// controlled component, at every step, to the fraction `(j + 1/2) / scan` of its range
    /// `lo..hi` (the midpoints of `scan` equal bins; the bounds must then be finite). Adam
    /// starts from the cheapest of the candidates and the current plan: a coarse global
    /// search that gradient steps from one start cannot make.
    pub scan: usize,
}

/// Memory of latent planning with latents of width `Z`, a roller history `H` and a horizon
/// `T`: the observed window, the predicted latents and their gradients, the plan, its
/// gradient, Adam's moments and the best plan. Fixed at compile time
/// ([`LatentPlanner::BYTES`]); the roller's activations live in the engine's workspace.
#[derive(Clone)]
pub struct LatentPlanner<const Z: usize, const H: usize, const T: usize> {
    obs_z: [[f32; Z]; H],
    obs_a: [[f32; MAX_ACTION]; H],
    pred: [[f32; Z]; T],
    dpred: [[f32; Z]; T],
    plan: [[f32; MAX_ACTION]; T],
    best: [[f32; MAX_ACTION]; T],
    dplan: [[f32; MAX_ACTION]; T],
    m: [[f32; MAX_ACTION]; T],
    v: [[f32; MAX_ACTION]; T],
    win_z: [[f32; Z]; H],
    win_a: [[f32; MAX_ACTION]; H],
    dwin_z: [[f32; Z]; H],
    dwin_a: [[f32; MAX_ACTION]; H],
    /// Observations pushed so far (the window is full once it reaches `H`).
    seen: usize,
    zero: [f32; Z],
}

impl<const Z: usize, const H: usize, const T: usize> Default for LatentPlanner<Z, H, T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const Z: usize, const H: usize, const T: usize> LatentPlanner<Z, H, T> {
    /// Size in bytes.
    pub const BYTES: usize = core::mem::size_of::<Self>();

    /// An empty window and a zero plan (usable in a `static`).
    pub const fn new() -> Self {
        Self {
            obs_z: [[0.0; Z]; H],
            obs_a: [[0.0; MAX_ACTION]; H],
            pred: [[0.0; Z]; T],
            dpred: [[0.0; Z]; T],
            plan: [[0.0; MAX_ACTION]; T],
            best: [[0.0; MAX_ACTION]; T],
            dplan: [[0.0; MAX_ACTION]; T],
            m: [[0.0; MAX_ACTION]; T],
            v: [[0.0; MAX_ACTION]; T],
            win_z: [[0.0; Z]; H],
            win_a: [[0.0; MAX_ACTION]; H],
            dwin_z: [[0.0; Z]; H],
            dwin_a: [[0.0; MAX_ACTION]; H],
            seen: 0,
            zero: [0.0; Z],
        }
    }

    /// Forgets the window and the plan (a new episode).
    pub fn reset(&mut self) {
        *self = Self::new();
    }

    /// Slides the window: the latent `z_t` observed now and the action `a_t` that led to it
    /// (raw units, `action.len()` components). A non-finite value is refused and nothing
    /// changes.
    pub fn push(&mut self, latent: &[f32], action: &[f32]) -> Result<()> {
        if latent.len() != Z {
            return Err(Error::CallShape {
                what: "latent",
                expected: Z,
                found: latent.len(),
            });
        }
        if action.len() > MAX_ACTION {
            return Err(Error::CallShape {
                what: "action",
                expected: MAX_ACTION,
                found: action.len(),
            });
        }
        if let Some(i) = latent.iter().chain(action).position(|v| !v.is_finite()) {
            return Err(Error::InputNotFinite { index: i });
        }
        if H > 0 {
            self.obs_z.copy_within(1.., 0);
            self.obs_a.copy_within(1.., 0);
            self.obs_z[H - 1].copy_from_slice(latent);
            self.obs_a[H - 1] = [0.0; MAX_ACTION];
            self.obs_a[H - 1][..action.len()].copy_from_slice(action);
        }
        self.seen = self.seen.saturating_add(1);
        Ok(())
    }

    /// The latest observed latent (zeros before the first [`LatentPlanner::push`]).
    pub fn last_latent(&self) -> &[f32; Z] {
        // H = 0 has no window: zeros.
        self.obs_z.last().unwrap_or(&self.zero)
    }

    /// Whether `H` observations have been pushed (planning needs a full window).
    pub fn ready(&self) -> bool {
        self.seen >= H
    }

    /// The plan: `plan()[j]` is the action `a_{t+1+j}`.
    pub fn plan(&self) -> &[[f32; MAX_ACTION]; T] {
        &self.plan
    }

    /// The plan, to set a first guess.
    pub fn plan_mut(&mut self) -> &mut [[f32; MAX_ACTION]; T] {
        &mut self.plan
    }

    /// The action to apply next (the plan's first step).
    pub fn first_action(&self) -> &[f32; MAX_ACTION] {
        &self.plan[0]
    }

    /// The latents predicted by the last rollout: `predicted()[k]` is `z_{t+1+k}`.
    pub fn predicted(&self) -> &[[f32; Z]; T] {
        &self.pred
    }

    /// Gradient of the last [`LatentPlanner::cost_and_grad`] with respect to the plan (for
    /// an integrated component: with respect to the control it integrates, chained).
    pub fn plan_grad(&self) -> &[[f32; MAX_ACTION]; T] {
        &self.dplan
    }

    /// Warm start for the next tick: the plan moves one step earlier and the last step
    /// repeats its action.
    pub fn shift(&mut self) {
        if T > 1 {
            self.plan.copy_within(1.., 0);
        }
    }

    fn check<const N: usize, const R: usize, const F: usize>(
        &self,
        engine: &Engine<'_, '_, N, R, F>,
        cfg: &LatentPlanConfig,
    ) -> Result<usize> {
        let spec = engine.model().spec();
        if spec.kind != ModelKind::PartialObs {
            return Err(Error::CallWrongKind);
        }
        for (what, want, have) in [
            ("latent width", spec.latent_width(), Z),
            ("roller history", spec.history as usize, H),
        ] {
            if want != have {
                return Err(Error::CallShape {
                    what,
                    expected: want,
                    found: have,
                });
            }
        }
        let a = spec.dims.action as usize;
        if a > MAX_ACTION {
            return Err(Error::CallShape {
                what: "action width",
                expected: MAX_ACTION,
                found: a,
            });
        }
        if let Some(i) = cfg.integral {
            if i.pos >= a || i.vel >= a || i.pos == i.vel || !i.dt.is_finite() {
                return Err(Error::CallParameter {
                    what: "integral: two different action components and a finite dt",
                });
            }
        }
        if cfg.terminal == 0 || cfg.terminal > T {
            return Err(Error::CallParameter {
                what: "terminal prediction must be in 1..=T",
            });
        }
        if !(cfg.lr.is_finite() && cfg.running.is_finite()) {
            return Err(Error::CallParameter {
                what: "lr and running weight must be finite",
            });
        }
        if cfg.scan > 0
            && cfg
                .controlled
                .iter()
                .zip(cfg.lo.iter().zip(&cfg.hi))
                .any(|(on, (lo, hi))| *on && !(lo.is_finite() && hi.is_finite() && lo <= hi))
        {
            return Err(Error::CallParameter {
                what: "a scan needs finite bounds, lo <= hi, on every controlled component",
            });
        }
        if !self.ready() {
            return Err(Error::CallShape {
                what: "observed window",
                expected: H,
                found: self.seen,
            });
        }
        Ok(a)
    }

    /// Loads the roller's input window for prediction `k`: sequence entries `k..k + H` of
    /// [observed window, predictions] and [observed actions, plan].
    fn load_window(&mut self, k: usize) {
        for i in 0..H {
            let s = k + i;
            if s < H {
                self.win_z[i] = self.obs_z[s];
                self.win_a[i] = self.obs_a[s];
            } else {
                self.win_z[i] = self.pred[s - H];
                self.win_a[i] = self.plan[s - H];
            }
        }
    }

    /// Packs the window's actions (`a` components each) contiguously at the front of `out`'s
    /// storage, the layout of [`Engine::roll`]'s action argument.
    fn packed_actions(win: &[[f32; MAX_ACTION]; H], a: usize, out: &mut [[f32; MAX_ACTION]; H]) {
        let flat = out.as_flattened_mut();
        for (i, row) in win.iter().enumerate() {
            flat[i * a..(i + 1) * a].copy_from_slice(&row[..a]);
        }
    }

    /// Rolls the roller out `terminal` predictions with the current plan.
    fn rollout<const N: usize, const R: usize, const F: usize>(
        &mut self,
        engine: &mut Engine<'_, '_, N, R, F>,
        a: usize,
        terminal: usize,
    ) -> Result<()> {
        let mut acts = [[0f32; MAX_ACTION]; H];
        for k in 0..terminal {
            self.load_window(k);
            Self::packed_actions(&self.win_a, a, &mut acts);
            let out = engine.roll(self.win_z.as_flattened(), &acts.as_flattened()[..H * a])?;
            self.pred[k].copy_from_slice(out);
        }
        Ok(())
    }

    /// Cost of the predictions against `goal`; with `grad`, its gradient is written into
    /// `dpred`.
    fn stage_costs(&mut self, goal: &[f32; Z], cfg: &LatentPlanConfig, grad: bool) -> f32 {
        let mut c = 0.0;
        for k in 0..cfg.terminal {
            let w = if k + 1 == cfg.terminal {
                1.0
            } else {
                cfg.running
            };
            let mut s = 0.0;
            for ((p, g), dp) in self.pred[k].iter().zip(goal).zip(self.dpred[k].iter_mut()) {
                let d = *p - *g;
                s += d * d;
                if grad {
                    *dp = 2.0 * w * d;
                }
            }
            c += w * s;
        }
        c
    }

    /// Recomputes the integrated component of the plan from its control.
    fn integrate(&mut self, cfg: &LatentPlanConfig) {
        if let (Some(i), true) = (cfg.integral, H > 0) {
            let mut x = self.obs_a[H - 1][i.pos];
            for row in self.plan.iter_mut() {
                x += i.dt * row[i.vel];
                row[i.pos] = x;
            }
        }
    }

    /// The cost of the current plan (a rollout, no gradient; an integrated component is
    /// first recomputed from its control).
    pub fn cost<const N: usize, const R: usize, const F: usize>(
        &mut self,
        engine: &mut Engine<'_, '_, N, R, F>,
        goal: &[f32; Z],
        cfg: &LatentPlanConfig,
    ) -> Result<f32> {
        let a = self.check(engine, cfg)?;
        self.integrate(cfg);
        self.rollout(engine, a, cfg.terminal)?;
        let c = self.stage_costs(goal, cfg, false);
        if !c.is_finite() {
            return Err(Error::OutputNotFinite { index: 0 });
        }
        Ok(c)
    }

    /// The cost of the current plan and its gradient with respect to the plan
    /// (back-propagation through the roller over the predictions, each step's activations
    /// recomputed from the stored latents).
    pub fn cost_and_grad<const N: usize, const R: usize, const F: usize>(
        &mut self,
        engine: &mut Engine<'_, '_, N, R, F>,
        goal: &[f32; Z],
        cfg: &LatentPlanConfig,
    ) -> Result<f32> {
        let a = self.check(engine, cfg)?;
        self.integrate(cfg);
        self.rollout(engine, a, cfg.terminal)?;
        self.dpred = [[0.0; Z]; T];
        self.dplan = [[0.0; MAX_ACTION]; T];
        let c = self.stage_costs(goal, cfg, true);
        if !c.is_finite() {
            return Err(Error::OutputNotFinite { index: 0 });
        }
        let mut acts = [[0f32; MAX_ACTION]; H];
        for k in (0..cfg.terminal).rev() {
            self.load_window(k);
            Self::packed_actions(&self.win_a, a, &mut acts);
            self.dwin_z = [[0.0; Z]; H];
            self.dwin_a = [[0.0; MAX_ACTION]; H];
            let dout = self.dpred[k];
            engine.roll_vjp(
                self.win_z.as_flattened(),
                &acts.as_flattened()[..H * a],
                &dout,
                self.dwin_z.as_flattened_mut(),
                &mut self.dwin_a.as_flattened_mut()[..H * a],
            )?;
            // Unpack the contiguous action gradient and send every part to its source:
            // predictions and planned actions (observed entries are constants).
            let flat = self.dwin_a.as_flattened();
            let mut da = [[0f32; MAX_ACTION]; H];
            for (i, row) in da.iter_mut().enumerate() {
                row[..a].copy_from_slice(&flat[i * a..(i + 1) * a]);
            }
            for (i, (dz, dact)) in self.dwin_z.iter().zip(&da).enumerate() {
                let s = k + i;
                if s >= H {
                    for (d, g) in self.dpred[s - H].iter_mut().zip(dz) {
                        *d += *g;
                    }
                    for (d, g) in self.dplan[s - H].iter_mut().zip(dact) {
                        *d += *g;
                    }
                }
            }
        }
        // Chain an integrated component into its control: d a_j[pos] / d u_i = dt for j >= i.
        if let Some(i) = cfg.integral {
            let mut acc = 0.0;
            for row in self.dplan.iter_mut().rev() {
                acc += row[i.pos];
                row[i.vel] += i.dt * acc;
                row[i.pos] = 0.0;
            }
        }
        Ok(c)
    }

    /// Shooting: `cfg.iters` Adam steps on the controlled components from the current plan
    /// (fresh moments), each kept within the bounds; keeps the best plan evaluated. With
    /// `cfg.scan`, Adam starts from the cheapest of the current plan and the scan's constant
    /// plans. The number of roller evaluations is fixed: `scan + 1` rollouts when scanning,
    /// then `iters` rollouts with their backward passes and one final rollout, each of
    /// `cfg.terminal` predictions.
    pub fn optimize<const N: usize, const R: usize, const F: usize>(
        &mut self,
        engine: &mut Engine<'_, '_, N, R, F>,
        goal: &[f32; Z],
        cfg: &LatentPlanConfig,
    ) -> Result<PlanReport> {
        self.check(engine, cfg)?;
        if let Some(i) = goal.iter().position(|v| !v.is_finite()) {
            return Err(Error::InputNotFinite { index: i });
        }
        self.bound(cfg);
        if cfg.scan > 0 {
            self.scan(engine, goal, cfg)?;
        }
        self.m = [[0.0; MAX_ACTION]; T];
        self.v = [[0.0; MAX_ACTION]; T];
        shoot(
            self,
            cfg.iters,
            true,
            |p, grad| {
                if grad {
                    p.cost_and_grad(engine, goal, cfg)
                } else {
                    p.cost(engine, goal, cfg)
                }
            },
            |p, it| {
                for row in p.dplan.iter_mut() {
                    for (g, on) in row.iter_mut().zip(&cfg.controlled) {
                        if !*on {
                            *g = 0.0;
                        }
                    }
                }
                adam_update(
                    p.plan.as_flattened_mut(),
                    p.dplan.as_flattened(),
                    p.m.as_flattened_mut(),
                    p.v.as_flattened_mut(),
                    it as f32,
                    cfg.lr,
                );
                p.bound(cfg);
            },
            |p| p.best = p.plan,
            |p| {
                p.plan = p.best;
                p.integrate(cfg);
            },
        )
    }

    /// The scan of [`LatentPlanConfig::scan`]: leaves the cheapest of the current plan and
    /// the constant candidates as the plan (ties keep the earlier one), integrated: each
    /// candidate was kept right after [`LatentPlanner::cost`] integrated it.
    fn scan<const N: usize, const R: usize, const F: usize>(
        &mut self,
        engine: &mut Engine<'_, '_, N, R, F>,
        goal: &[f32; Z],
        cfg: &LatentPlanConfig,
    ) -> Result<()> {
        let mut best = self.cost(engine, goal, cfg)?;
        self.best = self.plan;
        for j in 0..cfg.scan {
            self.set_scan_candidate(cfg, j);
            let c = self.cost(engine, goal, cfg)?;
            if c < best {
                best = c;
                self.best = self.plan;
            }
        }
        self.plan = self.best;
        Ok(())
    }

    /// Sets the plan to constant candidate `j` of [`LatentPlanConfig::scan`]: every
    /// controlled component, at every step, at the fraction `(j + 1/2) / scan` of its range
    /// (the others keep their values; an integrated one follows at the next
    /// [`LatentPlanner::cost`]). A `j` outside `0..scan` leaves the plan as it is.
    pub fn set_scan_candidate(&mut self, cfg: &LatentPlanConfig, j: usize) {
        if j >= cfg.scan {
            return;
        }
        let f = (j as f32 + 0.5) / cfg.scan as f32;
        for row in self.plan.iter_mut() {
            for (k, a) in row.iter_mut().enumerate() {
                if cfg.controlled[k] {
                    *a = cfg.lo[k] + f * (cfg.hi[k] - cfg.lo[k]);
                }
            }
        }
    }

    /// Keeps the controlled components within the bounds (max then min: NaN bounds or
    /// `lo > hi` never panic), then re-integrates.
    fn bound(&mut self, cfg: &LatentPlanConfig) {
        for row in self.plan.iter_mut() {
            for (k, a) in row.iter_mut().enumerate() {
                if cfg.controlled[k] {
                    *a = a.max(cfg.lo[k]).min(cfg.hi[k]);
                }
            }
        }
        self.integrate(cfg);
    }
}
