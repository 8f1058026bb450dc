//! A firmware-shaped rope controller and the faults firmware meets.
//!
//! The controller's memory is `static` ([`WORKSPACE`], [`PLANNER`], [`GRAD`]): nothing is
//! allocated at boot or per tick. It boots from a weight blob given as `&'static [u8]`
//! (refusing a bad one with the core's typed error), and is then called once per tick
//! (50 Hz, the rope's dt) with the latest sensor reading, returning the impulses to apply.
//!
//! The simulator ([`run`]) puts the ground-truth rope behind a sensor and an actuator that
//! misbehave as configured ([`Faults`]): noise and quantisation, one tick of latency,
//! dropped, stale and NaN/Inf readings, saturation, ticks that overrun their budget, a
//! corrupted blob. Every fault has a defined outcome:
//!
//! | fault | outcome |
//! |---|---|
//! | corrupted blob at boot | [`boot`] refuses with the blob error; nothing runs |
//! | dropped reading | safe action (zero impulses), [`Flags::DROPPED`] |
//! | stale reading (sequence number not advanced) | safe action, [`Flags::STALE`] |
//! | NaN/Inf in a reading | safe action, [`Flags::NON_FINITE`] |
//! | planning error | safe action, [`Flags::PLAN_FAILED`] |
//! | tick over its budget | safe action, [`Flags::OVERRUN`] (the plan is kept as the next warm start) |
//! | command beyond the actuator's range | the actuator saturates; counted by the simulator |
//!
//! No command is ever non-finite: a last check replaces it by the safe action
//! ([`Flags::NON_FINITE_OUTPUT`]).

use crate::rope::{
    self, Episode, MpcSettings, RopeController, RopeMpc, DIMS, HORIZON, MPC_F, N, R,
};
use propnet_core::control::Planner;
use propnet_core::graph::MAX_STATE;
use propnet_core::{Error, GraphGrad, Model, Workspace};
use propnet_scenes::Rng;
use std::sync::Mutex;

/// The core's workspace of the rope controller (static, zeroed).
pub static WORKSPACE: Mutex<Workspace<N, R, MPC_F>> = Mutex::new(Workspace::new());
/// The planner's memory (static).
pub static PLANNER: Mutex<Planner<N, R, HORIZON>> = Mutex::new(Planner::new(DIMS));
/// Gradient scratch (static).
pub static GRAD: Mutex<GraphGrad<N, R>> = Mutex::new(GraphGrad::new());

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

/// A sensor reading: a sequence number and one state row per object (masses, then
/// cylinders).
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
pub struct Command {
    /// Impulses for the two controlled masses.
    pub impulses: [[f32; 2]; 2],
    /// What happened.
    pub flags: Flags,
}

/// The safe action: no impulse.
pub const SAFE: [[f32; 2]; 2] = [[0.0; 2]; 2];

/// Boots the controller: validates `blob` and binds it to the static memory. A corrupted
/// blob is refused with the core's error and nothing runs.
pub fn boot(blob: &'static [u8]) -> Result<Model<'static>, Error> {
    Model::from_blob(blob)
}

/// The firmware's tick logic around a [`RopeMpc`].
pub struct Controller<'b, 'w> {
    mpc: RopeMpc<'b, 'w>,
    last_seq: Option<u32>,
    tick: usize,
    budget_us: u64,
}

impl<'b, 'w> Controller<'b, 'w> {
    /// A controller over `mpc` with a compute budget per tick.
    pub fn new(mpc: RopeMpc<'b, 'w>, budget_us: u64) -> Self {
        Self {
            mpc,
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
    ) -> Command {
        let t = self.tick;
        self.tick += 1;
        let flags = match reading {
            None => Flags::DROPPED,
            Some(r) if Some(r.seq) == self.last_seq => Flags::STALE,
            Some(r)
                if r.rows[..r.n]
                    .iter()
                    .any(|row| row.iter().any(|v| !v.is_finite())) =>
            {
                Flags::NON_FINITE
            }
            Some(_) => Flags::default(),
        };
        if flags.safe() {
            return Command {
                impulses: SAFE,
                flags,
            };
        }
        let Some(r) = reading else {
            return Command {
                impulses: SAFE,
                flags: Flags::DROPPED,
            };
        };
        self.last_seq = Some(r.seq);
        let cmd = match self.mpc.act(t, &r.rows[..r.n]) {
            Err(_) => Command {
                impulses: SAFE,
                flags: Flags::PLAN_FAILED,
            },
            // Late: the command would miss its slot; the plan stays as the next warm start.
            Ok(_) if elapsed_us() > self.budget_us => Command {
                impulses: SAFE,
                flags: Flags::OVERRUN,
            },
            Ok(a) => Command {
                impulses: a,
                flags: Flags::default(),
            },
        };
        if cmd.impulses.iter().flatten().all(|v| v.is_finite()) {
            cmd
        } else {
            Command {
                impulses: SAFE,
                flags: Flags::NON_FINITE_OUTPUT,
            }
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
    /// 5 % stale, 2 % NaN/Inf readings, ticks 10 and 25 overrun, actuator range 40.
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
}

/// What an episode under faults gave.
#[derive(Clone, Debug, Default)]
pub struct Report {
    /// Final goal MSE of the masses.
    pub goal_mse: f64,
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

/// Runs one rope episode through the firmware loop with `faults`; `blob` is the model.
/// A corrupted blob (by `faults.corrupt_blob`) is refused at boot: the error is returned.
pub fn run(
    blob: &'static [u8],
    ep: &Episode,
    settings: MpcSettings,
    faults: &Faults,
    budget_us: u64,
) -> Result<Report, Error> {
    let blob: &'static [u8] = if faults.corrupt_blob {
        let mut b = blob.to_vec();
        let mid = b.len() / 2;
        b[mid] ^= 0x5a;
        crate::leak_aligned(&b)
    } else {
        blob
    };
    let model = boot(blob)?;
    let mut ws = WORKSPACE.lock().unwrap_or_else(|p| p.into_inner());
    let mut planner = PLANNER.lock().unwrap_or_else(|p| p.into_inner());
    let mut grad = GRAD.lock().unwrap_or_else(|p| p.into_inner());
    let mpc = RopeMpc::new(model, (&mut ws, &mut planner, &mut grad), ep, settings)?;
    let mut ctl = Controller::new(mpc, budget_us);
    let mut rope = ep.init.clone();
    let mut vel = ep.init_vel.clone();
    let m = rope.pos.len();
    let mut rng = Rng::new(faults.seed);
    let mut history: Vec<Reading> = Vec::new();
    let mut last: Option<Reading> = None;
    let mut rep = Report {
        tick_us: (u64::MAX, 0.0, 0),
        ..Default::default()
    };
    let mut planned = 0usize;
    for t in 0..rope::EPISODE {
        // Measure: noise and quantisation on every state component.
        let rows = rope::sense(&rope, &vel);
        let mut r = Reading {
            seq: t as u32,
            rows: [[0.0; MAX_STATE]; N],
            n: rows.len(),
        };
        for (dst, src) in r.rows.iter_mut().zip(&rows) {
            for k in 0..4 {
                let mut v = src[k] + faults.noise * rng.normal() as f32;
                if faults.quant > 0.0 {
                    v = (v / faults.quant).round() * faults.quant;
                }
                dst[k] = v;
            }
        }
        if rng.unit() < faults.non_finite {
            let i = rng.below(r.n);
            r.rows[i][rng.below(4)] = if rng.unit() < 0.5 {
                f32::NAN
            } else {
                f32::INFINITY
            };
        }
        history.push(r);
        // Latency, then dropped or stale delivery (the last delivered reading again).
        let delivered: Option<Reading> = if t < faults.latency || rng.unit() < faults.drop {
            None
        } else if rng.unit() < faults.stale && last.is_some() {
            last.clone()
        } else {
            Some(history[t - faults.latency].clone())
        };
        if delivered.is_some() {
            last.clone_from(&delivered);
        }
        let start = std::time::Instant::now();
        let overrun = faults.overrun_ticks.contains(&t);
        let mut clock = || {
            let us = start.elapsed().as_micros() as u64;
            if overrun {
                us + budget_us + 1
            } else {
                us
            }
        };
        let cmd = ctl.tick(delivered.as_ref(), &mut clock);
        let us = start.elapsed().as_micros() as u64;
        let f = cmd.flags;
        let idx = [
            Flags::DROPPED,
            Flags::STALE,
            Flags::NON_FINITE,
            Flags::PLAN_FAILED,
            Flags::OVERRUN,
            Flags::NON_FINITE_OUTPUT,
        ]
        .iter()
        .position(|x| f.has(*x))
        .map_or(0, |i| i + 1);
        rep.counts[idx] += 1;
        if idx == 0 || idx == 5 {
            planned += 1;
            rep.tick_us.0 = rep.tick_us.0.min(us);
            rep.tick_us.1 += us as f64;
            rep.tick_us.2 = rep.tick_us.2.max(us);
        }
        rep.emitted_non_finite |= cmd.impulses.iter().flatten().any(|v| !v.is_finite());
        // Actuate: saturation, then the plant.
        let mut imp = vec![[0.0f64; 2]; m];
        for (j, a) in cmd.impulses.iter().enumerate() {
            let mut sat = false;
            let u = a.map(|v| {
                sat |= v.abs() > faults.actuator_max;
                v.clamp(-faults.actuator_max, faults.actuator_max) as f64
            });
            rep.saturated += sat as usize;
            imp[m - 2 + j] = u;
        }
        vel = rope.step(&imp);
    }
    rep.tick_us.1 /= planned.max(1) as f64;
    if planned == 0 {
        rep.tick_us.0 = 0;
    }
    rep.goal_mse = rope::goal_mse(&rope.pos, &ep.goal);
    Ok(rep)
}
