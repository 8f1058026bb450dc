//! Firmware-shaped controllers (rope, box pushing) and the faults firmware meets.
//!
//! Each controller's memory is `static` (rope: [`WORKSPACE`], [`PLANNER`], [`GRAD`]; cradle:
//! [`CRADLE_WORKSPACE`], [`CRADLE_PLANNER`]; box: [`BOX_WORKSPACE`], [`BOX_PLANNER`]):
//! nothing is allocated at boot or per tick. It boots
//! from a weight blob given as `&'static [u8]` (refusing a bad one with the core's typed
//! error), and is then called once per tick (50 Hz, the scenes' dt) with the latest sensor
//! reading, returning the actuator command. The tick logic ([`Controller`]) is the same for
//! every task; a task is a [`Policy`].
//!
//! The simulators ([`run`] for the rope, [`run_cradle`], [`run_box`]) put the ground-truth
//! scene behind a sensor and an actuator that misbehave as configured ([`Faults`]): noise
//! and quantisation, one tick of latency, dropped, stale and NaN/Inf readings, saturation,
//! ticks that overrun their budget, a corrupted blob. Every fault has a defined outcome:
//!
//! | fault | outcome |
//! |---|---|
//! | corrupted blob at boot | [`boot`] refuses with the blob error; nothing runs |
//! | dropped reading | safe action (rope: zero impulses; cradle: keep holding; box: pusher stopped), [`Flags::DROPPED`] |
//! | stale reading (sequence number not advanced) | safe action, [`Flags::STALE`] |
//! | NaN/Inf in a reading | safe action, [`Flags::NON_FINITE`] |
//! | planning error | safe action, [`Flags::PLAN_FAILED`] |
//! | tick over its budget | safe action, [`Flags::OVERRUN`] (the plan is kept as the next warm start) |
//! | command beyond the actuator's range | the actuator saturates; counted by the simulator |
//!
//! No command is ever non-finite: a last check replaces it by the safe action
//! ([`Flags::NON_FINITE_OUTPUT`]). The box controller keeps one window entry per tick: a
//! tick without a usable reading holds the last latent with the action applied.

use crate::boxes::{self, BoxMpc};
use crate::cradle::{self, AnglePlanner};
use crate::rope::{
    self, Episode, MpcSettings, RopeController, RopeMpc, DIMS, HORIZON, MCU_HORIZON, MPC_F, N, R,
};
use propnet_core::control::{LatentPlanner, Planner};
use propnet_core::graph::MAX_STATE;
use propnet_core::{Error, GraphGrad, Model, Workspace};
use propnet_scenes::Rng;
use std::sync::Mutex;

/// The core's workspace of the rope controller (static, zeroed).
pub static WORKSPACE: Mutex<Workspace<N, R, MPC_F>> = Mutex::new(Workspace::new());
/// The planner's memory (static).
pub static PLANNER: Mutex<Planner<N, R, HORIZON>> = Mutex::new(Planner::new(DIMS));
/// The planner's memory in the microcontroller configuration ([`MCU_HORIZON`] steps).
pub static MCU_PLANNER: Mutex<Planner<N, R, MCU_HORIZON>> = Mutex::new(Planner::new(DIMS));
/// Gradient scratch (static).
pub static GRAD: Mutex<GraphGrad<N, R>> = Mutex::new(GraphGrad::new());
/// The core's workspace of the cradle controller (static, zeroed).
pub static CRADLE_WORKSPACE: Mutex<Workspace<{ cradle::N }, { cradle::R }, { cradle::F }>> =
    Mutex::new(Workspace::new());
/// The cradle controller's planner: the predicted states of its 1000-step horizon (static).
pub static CRADLE_PLANNER: Mutex<Planner<{ cradle::N }, { cradle::R }, { cradle::HORIZON }>> =
    Mutex::new(Planner::new(cradle::DIMS));
/// The core's workspace of the box controller (static, zeroed).
pub static BOX_WORKSPACE: Mutex<Workspace<{ boxes::N }, { boxes::R }, { boxes::F }>> =
    Mutex::new(Workspace::new());
/// The box controller's latent planner (static).
pub static BOX_PLANNER: Mutex<LatentPlanner<{ boxes::Z }, { boxes::H }, { boxes::EPISODE }>> =
    Mutex::new(LatentPlanner::new());

/// What happened at a tick, as bits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Flags(pub u8);

impl Flags {
    /// No reading arrived.
    pub const DROPPED: Flags = Flags(1);
    /// The reading's sequence number did not advance.
    pub const STALE: Flags = Flags(2);
    /// The reading held NaN or infinity.
    pub const NON_FINITE: Flags = Flags(4);
    /// The planner returned an error.
    pub const PLAN_FAILED: Flags = Flags(8);
    /// The tick exceeded its compute budget.
    pub const OVERRUN: Flags = Flags(16);
    /// The computed command was not finite.
    pub const NON_FINITE_OUTPUT: Flags = Flags(32);

    /// Whether every bit of `f` is set.
    pub fn has(self, f: Flags) -> bool {
        self.0 & f.0 == f.0
    }

    /// Whether the tick held the safe action.
    pub fn safe(self) -> bool {
        self.0 != 0
    }
}

/// A sensor reading: a sequence number and one state row per object (rope: masses, then
/// cylinders; box: the boxes the camera sees).
#[derive(Clone, Debug)]
pub struct Reading {
    /// Increments with every new measurement.
    pub seq: u32,
    /// State rows.
    pub rows: [[f32; MAX_STATE]; N],
    /// Rows in use.
    pub n: usize,
}

/// The command of one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Command<A> {
    /// The actuator command.
    pub action: A,
    /// What happened.
    pub flags: Flags,
}

/// The rope's safe action: no impulse.
pub const SAFE: [[f32; 2]; 2] = [[0.0; 2]; 2];

/// Boots the controller: validates `blob` and binds it to the static memory. A corrupted
/// blob is refused with the core's error and nothing runs.
pub fn boot(blob: &'static [u8]) -> Result<Model<'static>, Error> {
    Model::from_blob(blob)
}

/// A task's control law inside the firmware tick.
pub trait Policy {
    /// The actuator command.
    type Action: Copy;
    /// The action held when a tick cannot compute one.
    fn safe(&self) -> Self::Action;
    /// Computes the command of tick `t` from a usable reading.
    fn act(&mut self, t: usize, reading: &Reading) -> Result<Self::Action, Error>;
    /// Tick `t` had no usable reading (dropped, stale or non-finite).
    fn missed(&mut self, _t: usize) {}
    /// The command emitted at the end of every tick (safe or not).
    fn emitted(&mut self, _a: &Self::Action) {}
    /// Whether every component of `a` is finite.
    fn finite(a: &Self::Action) -> bool;
}

impl<const H: usize> Policy for RopeMpc<'_, '_, H> {
    type Action = [[f32; 2]; 2];
    fn safe(&self) -> Self::Action {
        SAFE
    }
    fn act(&mut self, t: usize, r: &Reading) -> Result<Self::Action, Error> {
        RopeController::act(self, t, &r.rows[..r.n])
    }
    fn finite(a: &Self::Action) -> bool {
        a.iter().flatten().all(|v| v.is_finite())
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
            dt: propnet_scenes::BoxParams::default().dt,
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
        let vis: Vec<[f32; 6]> = r.rows[..r.n.min(boxes::N)]
            .iter()
            .map(|row| core::array::from_fn(|k| row[k]))
            .collect();
        self.mpc.observe(&vis, self.action)?;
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
    fn finite(a: &f32) -> bool {
        a.is_finite()
    }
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
pub struct CradlePolicy<'b, 'w> {
    planner: AnglePlanner<'b, 'w>,
    release_after: usize,
    planned: usize,
    hold_deg: f32,
    released: bool,
}

impl<'b, 'w> CradlePolicy<'b, 'w> {
    /// A cradle policy over `planner`, releasing after `release_after` planning ticks.
    pub fn new(planner: AnglePlanner<'b, 'w>, release_after: usize) -> Self {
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

impl Policy for CradlePolicy<'_, '_> {
    type Action = CradleCommand;
    fn safe(&self) -> CradleCommand {
        CradleCommand {
            hold_deg: self.hold_deg,
            release: self.released,
        }
    }
    fn act(&mut self, _t: usize, r: &Reading) -> Result<CradleCommand, Error> {
        if r.n != cradle::N {
            return Err(Error::CallShape {
                what: "cradle reading rows",
                expected: cradle::N,
                found: r.n,
            });
        }
        if self.released {
            return Ok(self.safe());
        }
        if self.planned < self.release_after {
            self.planner.iterate()?;
            self.planned += 1;
            return Ok(CradleCommand {
                hold_deg: self.planner.angle().to_degrees(),
                release: false,
            });
        }
        // The budget is spent: go to the best angle seen and release there.
        self.planner.evaluate()?;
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
}

/// The firmware's tick logic around a [`Policy`].
pub struct Controller<P> {
    policy: P,
    last_seq: Option<u32>,
    tick: usize,
    budget_us: u64,
}

impl<P: Policy> Controller<P> {
    /// A controller over `policy` with a compute budget per tick.
    pub fn new(policy: P, budget_us: u64) -> Self {
        Self {
            policy,
            last_seq: None,
            tick: 0,
            budget_us,
        }
    }

    /// One tick: `reading` is the latest measurement (None if none arrived); `elapsed_us`
    /// reports the tick's compute time once planning is done (the simulator's clock).
    pub fn tick(
        &mut self,
        reading: Option<&Reading>,
        elapsed_us: &mut dyn FnMut() -> u64,
    ) -> Command<P::Action> {
        let cmd = self.decide(reading, elapsed_us);
        self.policy.emitted(&cmd.action);
        cmd
    }

    fn decide(
        &mut self,
        reading: Option<&Reading>,
        elapsed_us: &mut dyn FnMut() -> u64,
    ) -> Command<P::Action> {
        let t = self.tick;
        self.tick += 1;
        let safe_action = self.policy.safe();
        let safe = |flags| Command {
            action: safe_action,
            flags,
        };
        let r = match reading {
            None => None,
            Some(r) if Some(r.seq) == self.last_seq => {
                self.policy.missed(t);
                return safe(Flags::STALE);
            }
            Some(r)
                if r.rows[..r.n.min(N)]
                    .iter()
                    .any(|row| row.iter().any(|v| !v.is_finite())) =>
            {
                self.policy.missed(t);
                return safe(Flags::NON_FINITE);
            }
            Some(r) => Some(r),
        };
        let Some(r) = r else {
            self.policy.missed(t);
            return safe(Flags::DROPPED);
        };
        self.last_seq = Some(r.seq);
        let cmd = match self.policy.act(t, r) {
            Err(_) => safe(Flags::PLAN_FAILED),
            // Late: the command would miss its slot; the plan stays as the next warm start.
            Ok(_) if elapsed_us() > self.budget_us => safe(Flags::OVERRUN),
            Ok(a) => Command {
                action: a,
                flags: Flags::default(),
            },
        };
        if P::finite(&cmd.action) {
            cmd
        } else {
            safe(Flags::NON_FINITE_OUTPUT)
        }
    }
}

/// What the simulator injects.
#[derive(Clone, Debug)]
pub struct Faults {
    /// Std of Gaussian noise on positions and velocities.
    pub noise: f32,
    /// Quantisation step of positions and velocities (0: none).
    pub quant: f32,
    /// Ticks of latency between measurement and the controller.
    pub latency: usize,
    /// Probability a reading is dropped.
    pub drop: f64,
    /// Probability a reading is repeated (stale).
    pub stale: f64,
    /// Probability a reading holds a NaN or infinity.
    pub non_finite: f64,
    /// Ticks that overrun their budget.
    pub overrun_ticks: Vec<usize>,
    /// The actuator's range (it saturates beyond).
    pub actuator_max: f32,
    /// Flip a byte of the blob before boot.
    pub corrupt_blob: bool,
    /// Seed of the fault draws.
    pub seed: u64,
}

impl Faults {
    /// No faults (ideal sensor and actuator, no latency).
    pub fn none() -> Self {
        Self {
            noise: 0.0,
            quant: 0.0,
            latency: 0,
            drop: 0.0,
            stale: 0.0,
            non_finite: 0.0,
            overrun_ticks: Vec::new(),
            actuator_max: f32::INFINITY,
            corrupt_blob: false,
            seed: 0,
        }
    }

    /// A bit of everything: noise 0.5, quantisation 0.1, one tick of latency, 5 % dropped,
    /// 5 % stale, 2 % NaN/Inf readings, ticks 10 and 25 overrun, actuator range 40 (the
    /// rope's impulses; the box loop uses [`Faults::typical_box`]).
    pub fn typical() -> Self {
        Self {
            noise: 0.5,
            quant: 0.1,
            latency: 1,
            drop: 0.05,
            stale: 0.05,
            non_finite: 0.02,
            overrun_ticks: vec![10, 25],
            actuator_max: 40.0,
            corrupt_blob: false,
            seed: 7,
        }
    }

    /// [`Faults::typical`] with the cradle holder's range: 80 degrees.
    pub fn typical_cradle() -> Self {
        Self {
            actuator_max: 80.0,
            ..Self::typical()
        }
    }

    /// [`Faults::typical`] with the pusher's actuator range: 300 units/s (the scene's
    /// velocities reach 600).
    pub fn typical_box() -> Self {
        Self {
            actuator_max: 300.0,
            ..Self::typical()
        }
    }
}

/// What an episode under faults gave.
#[derive(Clone, Debug, Default)]
pub struct Report {
    /// The task metric: the rope's final goal MSE of the masses, or the box pile's final
    /// Chamfer distance to the goal's visible boxes.
    pub metric: f64,
    /// Compute time per planning tick (µs): min, mean, max.
    pub tick_us: (u64, f64, u64),
    /// Ticks by outcome: normal, dropped, stale, non-finite, plan failed, overrun,
    /// non-finite output.
    pub counts: [usize; 7],
    /// Commands the actuator saturated.
    pub saturated: usize,
    /// Any non-finite command emitted (must stay false).
    pub emitted_non_finite: bool,
}

/// The simulated sensor bus, clock and bookkeeping shared by the task loops.
struct Bench<'f> {
    faults: &'f Faults,
    /// Sensor noise: one draw per measured component, so as many as the plant shows rows.
    noise_rng: Rng,
    /// Fault draws: the same number every tick, so the fault pattern of a seed does not
    /// depend on what the plant shows (how many boxes are visible) or on the controller.
    fault_rng: Rng,
    history: Vec<Reading>,
    last: Option<Reading>,
    rep: Report,
    planned: usize,
    budget_us: u64,
}

impl<'f> Bench<'f> {
    fn new(faults: &'f Faults, budget_us: u64) -> Self {
        Self {
            faults,
            noise_rng: Rng::new(faults.seed),
            fault_rng: Rng::new(faults.seed ^ 0x9E37_79B9_7F4A_7C15),
            history: Vec::new(),
            last: None,
            rep: Report {
                tick_us: (u64::MAX, 0.0, 0),
                ..Default::default()
            },
            planned: 0,
            budget_us,
        }
    }

    /// Measures step `t` (`width` components of each row get noise and quantisation, a
    /// NaN/Inf may appear), then delivers a reading after the latency, or none (dropped),
    /// or the last one again (stale).
    fn sense(&mut self, t: usize, rows: &[[f32; MAX_STATE]], width: usize) -> Option<Reading> {
        let f = self.faults;
        let n = rows.len().min(N);
        let mut r = Reading {
            seq: t as u32,
            rows: [[0.0; MAX_STATE]; N],
            n,
        };
        for (dst, src) in r.rows.iter_mut().zip(&rows[..n]) {
            for k in 0..width {
                let mut v = src[k] + f.noise * self.noise_rng.normal() as f32;
                if f.quant > 0.0 {
                    v = (v / f.quant).round() * f.quant;
                }
                dst[k] = v;
            }
        }
        // Every tick draws the same six fault numbers, whether or not they fire.
        let u = [(); 6].map(|_| self.fault_rng.unit());
        if u[0] < f.non_finite && n > 0 {
            let i = ((u[1] * n as f64) as usize).min(n - 1);
            let k = ((u[2] * width as f64) as usize).min(width.saturating_sub(1));
            r.rows[i][k] = if u[3] < 0.5 { f32::NAN } else { f32::INFINITY };
        }
        self.history.push(r);
        let delivered = if t < f.latency || u[4] < f.drop {
            None
        } else if u[5] < f.stale && self.last.is_some() {
            self.last.clone()
        } else {
            Some(self.history[t - f.latency].clone())
        };
        if delivered.is_some() {
            self.last.clone_from(&delivered);
        }
        delivered
    }

    /// Runs tick `t` of `ctl` on `reading` with the overrun clock, and counts its outcome.
    fn tick<P: Policy>(
        &mut self,
        t: usize,
        ctl: &mut Controller<P>,
        reading: Option<&Reading>,
    ) -> Command<P::Action> {
        let start = std::time::Instant::now();
        let overrun = self.faults.overrun_ticks.contains(&t);
        let budget = self.budget_us;
        let mut clock = || {
            let us = start.elapsed().as_micros() as u64;
            if overrun {
                us + budget + 1
            } else {
                us
            }
        };
        let cmd = ctl.tick(reading, &mut clock);
        let us = start.elapsed().as_micros() as u64;
        let idx = [
            Flags::DROPPED,
            Flags::STALE,
            Flags::NON_FINITE,
            Flags::PLAN_FAILED,
            Flags::OVERRUN,
            Flags::NON_FINITE_OUTPUT,
        ]
        .iter()
        .position(|x| cmd.flags.has(*x))
        .map_or(0, |i| i + 1);
        self.rep.counts[idx] += 1;
        if idx == 0 || idx == 5 {
            self.planned += 1;
            self.rep.tick_us.0 = self.rep.tick_us.0.min(us);
            self.rep.tick_us.1 += us as f64;
            self.rep.tick_us.2 = self.rep.tick_us.2.max(us);
        }
        self.rep.emitted_non_finite |= !P::finite(&cmd.action);
        cmd
    }

    /// The actuator: `v` saturated at the fault's range (counted).
    fn saturate(&mut self, v: f32) -> (f32, bool) {
        let m = self.faults.actuator_max;
        (v.max(-m).min(m), v.abs() > m)
    }

    fn finish(mut self, metric: f64) -> Report {
        self.rep.tick_us.1 /= self.planned.max(1) as f64;
        if self.planned == 0 {
            self.rep.tick_us.0 = 0;
        }
        self.rep.metric = metric;
        self.rep
    }
}

/// The blob in simulated flash, a byte flipped if the faults say so.
fn flash(blob: &'static [u8], faults: &Faults) -> &'static [u8] {
    if faults.corrupt_blob {
        let mut b = blob.to_vec();
        let mid = b.len() / 2;
        b[mid] ^= 0x5a;
        crate::leak_aligned(&b)
    } else {
        blob
    }
}

/// Runs one rope episode through the firmware loop with `faults`; `blob` is the model,
/// planning over `settings.horizon` steps ([`HORIZON`] or [`MCU_HORIZON`]).
/// A corrupted blob (by `faults.corrupt_blob`) is refused at boot: the error is returned.
pub fn run(
    blob: &'static [u8],
    ep: &Episode,
    settings: MpcSettings,
    faults: &Faults,
    budget_us: u64,
) -> Result<Report, Error> {
    match settings.horizon {
        HORIZON => run_on(&PLANNER, blob, ep, settings, faults, budget_us),
        MCU_HORIZON => run_on(&MCU_PLANNER, blob, ep, settings, faults, budget_us),
        _ => Err(Error::CallParameter {
            what: "rope MPC horizon: rope::HORIZON or rope::MCU_HORIZON",
        }),
    }
}

fn run_on<const H: usize>(
    planner: &Mutex<Planner<N, R, H>>,
    blob: &'static [u8],
    ep: &Episode,
    settings: MpcSettings,
    faults: &Faults,
    budget_us: u64,
) -> Result<Report, Error> {
    let model = boot(flash(blob, faults))?;
    let mut ws = WORKSPACE.lock().unwrap_or_else(|p| p.into_inner());
    let mut planner = planner.lock().unwrap_or_else(|p| p.into_inner());
    let mut grad = GRAD.lock().unwrap_or_else(|p| p.into_inner());
    let mpc = RopeMpc::new(model, (&mut ws, &mut planner, &mut grad), ep, settings)?;
    let mut ctl = Controller::new(mpc, budget_us);
    let mut rope = ep.init.clone();
    let mut vel = ep.init_vel.clone();
    let m = rope.pos.len();
    let mut bench = Bench::new(faults, budget_us);
    for t in 0..rope::EPISODE {
        let delivered = bench.sense(t, &rope::sense(&rope, &vel), 4);
        let cmd = bench.tick(t, &mut ctl, delivered.as_ref());
        // Actuate: saturation, then the plant.
        let mut imp = vec![[0.0f64; 2]; m];
        for (j, a) in cmd.action.iter().enumerate() {
            let mut sat = false;
            let u = a.map(|v| {
                let (u, s) = bench.saturate(v);
                sat |= s;
                u as f64
            });
            bench.rep.saturated += sat as usize;
            imp[m - 2 + j] = u;
        }
        vel = rope.step(&imp);
    }
    Ok(bench.finish(rope::goal_mse(&rope.pos, &ep.goal)))
}

/// Runs one box-pushing episode through the firmware loop with `faults`: the camera gives
/// the visible boxes' states (noise, quantisation, latency, drops, stale and NaN/Inf
/// readings), the controller commands the pusher's velocity (saturating at
/// `faults.actuator_max`, then at the scene's range). `blob` is the latent model; a
/// corrupted blob is refused at boot. The metric is the final Chamfer distance.
pub fn run_box(
    blob: &'static [u8],
    ep: &boxes::Episode,
    settings: &boxes::MpcSettings,
    faults: &Faults,
    budget_us: u64,
) -> Result<Report, Error> {
    let model = boot(flash(blob, faults))?;
    let mut ws = BOX_WORKSPACE.lock().unwrap_or_else(|p| p.into_inner());
    let mut planner = BOX_PLANNER.lock().unwrap_or_else(|p| p.into_inner());
    let mpc = BoxMpc::new(model, (&mut ws, &mut planner), ep, settings)?;
    let (mut scene, _) = boxes::pile(ep.seed, ep.index);
    let mut ctl = Controller::new(BoxPolicy::new(mpc, scene.pusher_x), budget_us);
    let range = propnet_scenes::BoxParams::default().xdot;
    let mut bench = Bench::new(faults, budget_us);
    let mut st = scene.step(0.0);
    for t in 0..boxes::EPISODE - 1 {
        let vis = scene.visible(&st);
        let rows: Vec<[f32; MAX_STATE]> = boxes::visible_states(&st, &vis)
            .iter()
            .map(|b| {
                let mut r = [0f32; MAX_STATE];
                r[..6].copy_from_slice(b);
                r
            })
            .collect();
        let delivered = bench.sense(t, &rows, 6);
        let cmd = bench.tick(t, &mut ctl, delivered.as_ref());
        let (u, sat) = bench.saturate(cmd.action);
        bench.rep.saturated += sat as usize;
        st = scene.step(u.max(range[0]).min(range[1]));
    }
    let vis = scene.visible(&st);
    let cd = boxes::chamfer(&boxes::visible_states(&st, &vis), &ep.goal_visible());
    Ok(bench.finish(cd))
}

/// What a cradle episode in the firmware loop gave (beside the [`Report`], whose metric is
/// the squared error of the right ball's peak height).
#[derive(Clone, Debug)]
pub struct CradleRun {
    /// Angle at release (degrees), if released.
    pub released_deg: Option<f32>,
    /// The right ball's peak height after release in the ground truth.
    pub peak: f64,
}

/// Runs one cradle episode through the firmware loop with `faults`: the holder keeps the
/// left ball at the commanded angle (the actuator saturates at `faults.actuator_max`
/// degrees, and at 0..90), the sensor reads the balls at rest (noise, quantisation,
/// latency, drops, stale and NaN/Inf readings), the controller plans for `ticks` ticks at
/// most (`release_after` Adam steps, then release). After release the ground truth runs
/// [`cradle::HORIZON`] steps; the metric is `(peak - target)^2`.
#[allow(clippy::too_many_arguments)]
pub fn run_cradle(
    blob: &'static [u8],
    target: f32,
    start_deg: f32,
    lr: f32,
    release_after: usize,
    ticks: usize,
    faults: &Faults,
    budget_us: u64,
) -> Result<(Report, CradleRun), Error> {
    let model = boot(flash(blob, faults))?;
    let mut ws = CRADLE_WORKSPACE.lock().unwrap_or_else(|p| p.into_inner());
    let mut planner = CRADLE_PLANNER.lock().unwrap_or_else(|p| p.into_inner());
    let ap = AnglePlanner::new(
        model,
        (&mut ws, &mut planner),
        target,
        start_deg.to_radians(),
        lr,
    )?;
    let mut ctl = Controller::new(CradlePolicy::new(ap, release_after), budget_us);
    let mut bench = Bench::new(faults, budget_us);
    let mut hold = start_deg;
    let mut released = None;
    for t in 0..ticks {
        // The balls at rest, the left one held at the holder's angle.
        let (g, _) = cradle::start_graph((hold as f64).to_radians())?;
        let rows: Vec<[f32; MAX_STATE]> = (0..g.n_objects())
            .map(|i| {
                let mut r = [0f32; MAX_STATE];
                let s = g.state(i).unwrap_or(&[]);
                r[..s.len()].copy_from_slice(s);
                r
            })
            .collect();
        let delivered = bench.sense(t, &rows, 4);
        let cmd = bench.tick(t, &mut ctl, delivered.as_ref());
        let (u, sat) = bench.saturate(cmd.action.hold_deg);
        bench.rep.saturated += sat as usize;
        hold = u.clamp(0.0, 90.0);
        if cmd.action.release {
            released = Some(hold);
            break;
        }
    }
    let peak = released.map_or(f64::NAN, |deg| {
        cradle::true_peak(deg as f64, cradle::HORIZON)
    });
    let err = (peak - target as f64).powi(2);
    let metric = if err.is_finite() { err } else { f64::INFINITY };
    Ok((
        bench.finish(metric),
        CradleRun {
            released_deg: released,
            peak,
        },
    ))
}
