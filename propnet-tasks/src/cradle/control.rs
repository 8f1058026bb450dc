//! The cradle's planner: one Adam step per call on the release angle, through the model's
//! rollout of [`HORIZON`] steps (back-propagated to the initial state by the core, then
//! chained to the angle), keeping the best angle seen; and the per-tick policy that holds
//! the ball while it plans and then releases it.
//!
//! The rollout keeps `C` checkpoints and recomputes `S` states at a time in the backward
//! pass (`C × S` = [`HORIZON`]): the host keeps every state (`C` = [`HORIZON`], `S` = 1,
//! nothing recomputed); the microcontroller configuration ([`McuAnglePlanner`]) keeps
//! [`MCU_CHECKPOINTS`] + [`MCU_SEGMENT`] states and recomputes each segment once. Both give
//! the same bits.

use super::{start_graph, CradleParams, F, HORIZON, MCU_CHECKPOINTS, MCU_F, MCU_SEGMENT, N, R};
use crate::tick::{Policy, Reading};
use propnet_core::control::{Adam, CheckpointedRollout, TargetHeight};
use propnet_core::{Engine, Error, Model, Work, Workspace};

/// Memory of the cradle planner: the core's workspace (`F` floats) and the checkpointed
/// rollout of [`HORIZON`] steps (`C` checkpoints of `S` steps).
pub type Memory<'w, const F_: usize = F, const C: usize = HORIZON, const S: usize = 1> = (
    &'w mut Workspace<N, R, F_>,
    &'w mut CheckpointedRollout<N, R, C, S>,
);

/// Memory of the microcontroller configuration's planner.
pub type McuMemory<'w> = Memory<'w, MCU_F, MCU_CHECKPOINTS, MCU_SEGMENT>;

/// The cradle planner of the microcontroller configuration: [`MCU_F`] workspace floats,
/// [`MCU_CHECKPOINTS`] checkpoints of [`MCU_SEGMENT`] steps.
pub type McuAnglePlanner<'b, 'w> = AnglePlanner<'b, 'w, MCU_F, MCU_CHECKPOINTS, MCU_SEGMENT>;

/// The cradle policy of the microcontroller configuration.
pub type McuCradlePolicy<'b, 'w> = CradlePolicy<'b, 'w, MCU_F, MCU_CHECKPOINTS, MCU_SEGMENT>;

/// How the cradle's cost reads the right ball's highest height from a predicted rollout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeightReading {
    /// The highest `y` over the rollout (the paper's wording).
    Peak,
    /// The highest apex height `y + |v|^2 / (2 g)` (`g`: the scene's gravity): the height the
    /// ball's energy carries it to, reached as soon as the ball leaves the collision, so the
    /// rollout can stop there.
    Apex,
}

/// The cradle's cost: `(highest height of the right ball - target)^2` over the first `until`
/// predicted steps (at most [`HORIZON`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CostSettings {
    /// How the height is read.
    pub reading: HeightReading,
    /// Steps of the rollout that count.
    pub until: usize,
    /// Bound on `|d(height)/d(angle)|` per radian before Adam (`f32::INFINITY`: none). The
    /// ball's height at pin angle `phi` is `y_anchor - l cos(phi)`, so it moves at most `l`
    /// (the pin length) per radian; a model gradient beyond that is a spike of the learned
    /// collision, and one spike would fill Adam's second moment and stall every later step.
    pub slope_bound: f32,
}

impl Default for CostSettings {
    /// The paper's: the highest `y` over the whole rollout.
    fn default() -> Self {
        Self {
            reading: HeightReading::Peak,
            until: HORIZON,
            slope_bound: f32::INFINITY,
        }
    }
}

impl CostSettings {
    /// The objective for `target`.
    pub fn objective(&self, target: f32) -> TargetHeight {
        let p = CradleParams::default();
        let t = TargetHeight::new(p.balls - 1, 1, target).until(self.until);
        match self.reading {
            HeightReading::Peak => t,
            HeightReading::Apex => t.apex(p.gravity as f32),
        }
    }
}

/// Gradient descent on the release angle towards a target height of the right ball, in a
/// workspace of `F_` floats and a rollout of `C` checkpoints of `S` steps.
pub struct AnglePlanner<'b, 'w, const F_: usize = F, const C: usize = HORIZON, const S: usize = 1> {
    engine: Engine<'b, 'w, N, R, F_>,
    planner: &'w mut CheckpointedRollout<N, R, C, S>,
    adam: Adam<1>,
    obj: TargetHeight,
    slope_bound: f32,
    theta: f32,
    best: (f32, f32),
}

impl<'b, 'w, const F_: usize, const C: usize, const S: usize> AnglePlanner<'b, 'w, F_, C, S> {
    /// A planner for `target` under `cost`, starting from `start_rad`, Adam with learning
    /// rate `lr` (radians). A model whose gradient calls do not fit the workspace is refused,
    /// and so is a rollout memory shorter than [`HORIZON`].
    pub fn new(
        model: Model<'b>,
        mem: Memory<'w, F_, C, S>,
        target: f32,
        cost: CostSettings,
        start_rad: f32,
        lr: f32,
    ) -> Result<Self, Error> {
        let need = model.grad_arena_floats(N, R);
        if need > F_ {
            return Err(Error::WorkspaceTooSmall {
                need_bytes: 4 * need,
                have_bytes: 4 * F_,
            });
        }
        let (ws, planner) = mem;
        if planner.set_horizon(HORIZON) != HORIZON {
            return Err(Error::CallParameter {
                what: "cradle planner: C x S must cover the horizon",
            });
        }
        Ok(Self {
            engine: Engine::new(model, ws)?,
            planner,
            adam: Adam::new(lr),
            obj: cost.objective(target),
            slope_bound: cost.slope_bound,
            theta: start_rad,
            best: (f32::INFINITY, start_rad),
        })
    }

    /// Memory the planner owns: workspace and rollout, in bytes.
    pub fn memory_bytes() -> usize {
        Workspace::<N, R, F_>::BYTES + CheckpointedRollout::<N, R, C, S>::BYTES
    }

    /// One Adam step on the angle (kept within [0, π/2]); returns the model cost at the
    /// angle it started from.
    ///
    /// A model rollout that diverges there (a non-finite state, output or gradient:
    /// [`is_divergence`]) gives no step: the angle backs off halfway to the best one seen
    /// (by half the learning rate towards 45° while none is known), so that the next
    /// call tries another angle, and the error is returned.
    pub fn iterate(&mut self) -> Result<f32, Error> {
        let r = self.try_iterate();
        if let Err(e) = &r {
            if is_divergence(e) {
                self.back_off();
            }
        }
        r
    }

    /// Moves the angle away from one whose rollout diverged.
    fn back_off(&mut self) {
        let (best_c, best_th) = self.best;
        self.theta = if best_c.is_finite() && best_th != self.theta {
            0.5 * (self.theta + best_th)
        } else if self.theta < core::f32::consts::FRAC_PI_4 {
            self.theta + 0.5 * self.adam.lr
        } else {
            self.theta - 0.5 * self.adam.lr
        }
        .clamp(0.0, core::f32::consts::FRAC_PI_2);
    }

    fn try_iterate(&mut self) -> Result<f32, Error> {
        let (g, dpos) = start_graph(self.theta as f64)?;
        let c = self
            .planner
            .cost_and_grad(&mut self.engine, &mut (), &g, &mut self.obj)?;
        if c < self.best.0 {
            self.best = (c, self.theta);
        }
        let d0 = self.planner.initial_state_grad()[0];
        let dtheta = (d0[0] as f64 * dpos[0] + d0[1] as f64 * dpos[1]) as f32;
        // d(cost) = 2 (height - target) d(height): bound the d(height) factor.
        let bound = 2.0 * libm::sqrtf(c) * self.slope_bound;
        let dtheta = if dtheta.abs() > bound {
            libm::copysignf(bound, dtheta)
        } else {
            dtheta
        };
        let mut th = [self.theta];
        self.adam.step(&mut th, &[dtheta])?;
        self.theta = th[0].clamp(0.0, core::f32::consts::FRAC_PI_2);
        Ok(c)
    }

    /// Rolls the model out from each of `angles` (radians; forward only; an angle whose
    /// rollout diverges is skipped) and moves the current angle to the one of lowest model
    /// cost, counted in the best kept: a coarse scan before the Adam steps, so that they
    /// start in the basin of the target's swing (the cost, a maximum over the horizon, is
    /// piecewise and its gradient can point away). Returns how many angles were skipped.
    pub fn scan(&mut self, angles: &[f32]) -> Result<usize, Error> {
        let mut best = (f32::INFINITY, self.theta);
        let mut skipped = 0;
        for &a in angles {
            let a = a.clamp(0.0, core::f32::consts::FRAC_PI_2);
            let (g, _) = start_graph(a as f64)?;
            let c = match self
                .planner
                .cost(&mut self.engine, &mut (), &g, &mut self.obj)
            {
                Ok(c) => c,
                // An angle whose rollout diverges is not a candidate.
                Err(e) if is_divergence(&e) => {
                    skipped += 1;
                    continue;
                }
                Err(e) => return Err(e),
            };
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
        Ok(skipped)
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

/// Whether `e` is a model rollout's divergence: the core refused a non-finite state, model
/// output or gradient.
pub fn is_divergence(e: &Error) -> bool {
    matches!(
        e,
        Error::OutputNotFinite { .. } | Error::InputNotFinite { .. }
    )
}

/// The cradle controller's command: the angle (degrees) at which the holder keeps the left
/// ball, and whether to release it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CradleCommand {
    /// Holding angle, degrees.
    pub hold_deg: f32,
    /// Release the ball (final: a released ball is not caught again).
    pub release: bool,
}

/// The cradle controller: while holding the left ball it runs one Adam step on the release
/// angle per tick with a usable reading (the balls at rest, as measured), moves the holder to
/// the new angle, and releases at the best angle after `release_after` planning ticks. Safe
/// action: keep holding where it is (or stay released); a cradle that never gets readings
/// is never released.
pub struct CradlePolicy<'b, 'w, const F_: usize = F, const C: usize = HORIZON, const S: usize = 1> {
    planner: AnglePlanner<'b, 'w, F_, C, S>,
    release_after: usize,
    planned: usize,
    hold_deg: f32,
    released: bool,
}

impl<'b, 'w, const F_: usize, const C: usize, const S: usize> CradlePolicy<'b, 'w, F_, C, S> {
    /// A cradle policy over `planner`, releasing after `release_after` planning ticks.
    pub fn new(planner: AnglePlanner<'b, 'w, F_, C, S>, release_after: usize) -> Self {
        let hold_deg = planner.angle().to_degrees();
        Self {
            planner,
            release_after,
            planned: 0,
            hold_deg,
            released: false,
        }
    }
}

impl<const F_: usize, const C: usize, const S: usize> Policy for CradlePolicy<'_, '_, F_, C, S> {
    type Action = CradleCommand;
    fn safe(&self) -> CradleCommand {
        CradleCommand {
            hold_deg: self.hold_deg,
            release: self.released,
        }
    }
    fn act(&mut self, _t: usize, r: &Reading) -> Result<CradleCommand, Error> {
        if r.n != N {
            return Err(Error::CallShape {
                what: "cradle reading rows",
                expected: N,
                found: r.n,
            });
        }
        if self.released {
            return Ok(self.safe());
        }
        if self.planned < self.release_after {
            // A failed step (a diverged rollout, backed off from) spends its tick too.
            self.planned += 1;
            self.planner.iterate()?;
            return Ok(CradleCommand {
                hold_deg: self.planner.angle().to_degrees(),
                release: false,
            });
        }
        // The budget is spent: go to the best angle seen and release there (the current
        // angle counts unless its rollout diverges; with no usable rollout at all, it keeps
        // holding).
        if let Err(e) = self.planner.evaluate() {
            if !is_divergence(&e) || !self.planner.best().1.is_finite() {
                return Err(e);
            }
        }
        Ok(CradleCommand {
            hold_deg: self.planner.best().0.to_degrees(),
            release: true,
        })
    }
    fn emitted(&mut self, a: &CradleCommand) {
        self.hold_deg = a.hold_deg;
        self.released |= a.release;
    }
    fn finite(a: &CradleCommand) -> bool {
        a.hold_deg.is_finite()
    }
    fn work(&self) -> Work {
        self.planner.engine.work()
    }
}
