//! The fault bench: the shared controllers of `propnet-tasks` (rope, cradle, box pushing)
//! in firmware shape (static memory, boot from a blob, one [`Controller::tick`] per tick),
//! run against the ground-truth scenes behind a sensor and an actuator that misbehave as
//! configured ([`Faults`]).
//!
//! Each controller's memory is `static` (rope: [`WORKSPACE`], [`PLANNER`], [`GRAD`]; cradle:
//! [`CRADLE_WORKSPACE`], [`CRADLE_ROLLOUT`], or [`MCU_CRADLE_WORKSPACE`],
//! [`MCU_CRADLE_ROLLOUT`]; box: [`BOX_WORKSPACE`], [`BOX_PLANNER`]):
//! nothing is allocated at boot or per tick. The simulators ([`run`] for the rope,
//! [`run_cradle`], [`run_box`]) inject noise and quantisation, one tick of latency, dropped,
//! stale and NaN/Inf readings, saturation, ticks that overrun their budget, a corrupted blob.
//! What the controller does about each is `propnet_tasks::tick`'s table; the bench adds:
//!
//! | fault | outcome |
//! |---|---|
//! | corrupted blob at boot | [`boot`] refuses with the blob error; nothing runs |
//! | command beyond the actuator's range | the actuator saturates; counted by the simulator |
//!
//! The box controller keeps one window entry per tick: a tick without a usable reading holds
//! the last latent with the action applied.

use crate::qemu::{self, Reply, Wire};
use crate::SimError;
use propnet_core::control::{CheckpointedRollout, LatentPlanner, Planner};
use propnet_core::graph::MAX_STATE;
use propnet_core::{Error, GraphGrad, Work, Workspace};
use propnet_tasks::boxes::{self, BoxMpc, BoxPolicy};
use propnet_tasks::clock::m4_cycles;
use propnet_tasks::cradle::{self, AnglePlanner, CradleCommand, CradlePolicy, McuAnglePlanner};
use propnet_tasks::rope::{self, Episode, McuRopeMpc, MpcSettings, RopeMpc, DIMS, HORIZON};
use propnet_tasks::rope::{MCU_F, MCU_HORIZON, MCU_N, MCU_R, MPC_F, N, R};
use propnet_tasks::tick::ROWS;
pub use propnet_tasks::tick::{boot, Command, Controller, Flags, Policy, Reading};
use propnet_tasks::Rng;
use std::cell::Cell;
use std::sync::Mutex;

/// The clock that judges whether a tick overran, with its budget per tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Budget {
    /// Cortex-M4F cycles: the cost model's for the tick's work
    /// ([`propnet_tasks::clock::m4_cycles`]: the same on every host), or with the firmware in
    /// the loop the firmware's own clock under QEMU (instructions, one per cycle).
    Cycles(u64),
    /// Microseconds of the host's time.
    HostMicros(u64),
}

impl Budget {
    /// The budget in the clock's unit.
    pub fn limit(self) -> u64 {
        match self {
            Budget::Cycles(b) | Budget::HostMicros(b) => b,
        }
    }

    /// The firmware's clock counts cycles: a host-time budget cannot judge its ticks.
    fn for_firmware(self) -> Result<u64, SimError> {
        match self {
            Budget::Cycles(b) => Ok(b),
            Budget::HostMicros(_) => Err(SimError::Core(Error::CallParameter {
                what: "the firmware in the loop counts cycles: a Budget::Cycles",
            })),
        }
    }
}

/// The core's workspace of the rope controller (static, zeroed).
pub static WORKSPACE: Mutex<Workspace<N, R, MPC_F>> = Mutex::new(Workspace::new());
/// The planner's memory (static).
pub static PLANNER: Mutex<Planner<N, R, HORIZON>> = Mutex::new(Planner::new(DIMS));
/// The rope MPC's workspace in the microcontroller configuration.
pub static MCU_WORKSPACE: Mutex<Workspace<MCU_N, MCU_R, MCU_F>> = Mutex::new(Workspace::new());
/// The planner's memory in the microcontroller configuration ([`MCU_HORIZON`] steps).
pub static MCU_PLANNER: Mutex<Planner<MCU_N, MCU_R, MCU_HORIZON>> = Mutex::new(Planner::new(DIMS));
/// Gradient scratch in the microcontroller configuration.
pub static MCU_GRAD: Mutex<GraphGrad<MCU_N, MCU_R>> = Mutex::new(GraphGrad::new());
/// Gradient scratch (static).
pub static GRAD: Mutex<GraphGrad<N, R>> = Mutex::new(GraphGrad::new());
/// The core's workspace of the cradle controller (static, zeroed).
pub static CRADLE_WORKSPACE: Mutex<Workspace<{ cradle::N }, { cradle::R }, { cradle::F }>> =
    Mutex::new(Workspace::new());
/// The cradle controller's rollout: every predicted state of its 1000-step horizon (static).
pub static CRADLE_ROLLOUT: Mutex<
    CheckpointedRollout<{ cradle::N }, { cradle::R }, { cradle::HORIZON }, 1>,
> = Mutex::new(CheckpointedRollout::new(cradle::DIMS));
/// The cradle controller's workspace in the microcontroller configuration.
pub static MCU_CRADLE_WORKSPACE: Mutex<Workspace<{ cradle::N }, { cradle::R }, { cradle::MCU_F }>> =
    Mutex::new(Workspace::new());
/// The cradle controller's rollout in the microcontroller configuration: checkpoints.
pub static MCU_CRADLE_ROLLOUT: Mutex<
    CheckpointedRollout<
        { cradle::N },
        { cradle::R },
        { cradle::MCU_CHECKPOINTS },
        { cradle::MCU_SEGMENT },
    >,
> = Mutex::new(CheckpointedRollout::new(cradle::DIMS));
/// The core's workspace of the box controller (static, zeroed).
pub static BOX_WORKSPACE: Mutex<Workspace<{ boxes::N }, { boxes::R }, { boxes::F }>> =
    Mutex::new(Workspace::new());
/// The box controller's latent planner (static).
pub static BOX_PLANNER: Mutex<LatentPlanner<{ boxes::Z }, { boxes::H }, { boxes::EPISODE }>> =
    Mutex::new(LatentPlanner::new());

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
    /// Compute time per planning tick (µs of the host): min, mean, max.
    pub tick_us: (u64, f64, u64),
    /// Estimated Cortex-M4F cycles per planning tick (the cost model's for its work, the
    /// same on every host): min, mean, max.
    pub tick_cycles: (u64, f64, u64),
    /// Ticks by outcome: normal, dropped, stale, non-finite, plan failed, overrun,
    /// non-finite output.
    pub counts: [usize; 7],
    /// Commands the actuator saturated.
    pub saturated: usize,
    /// Any non-finite command emitted (must stay false).
    pub emitted_non_finite: bool,
    /// With the firmware in the loop: how its commands compared with the host's.
    pub link: Option<LinkStats>,
}

/// The firmware in the loop against the host's copy of the controller.
#[derive(Clone, Debug, Default)]
pub struct LinkStats {
    /// Ticks exchanged.
    pub ticks: usize,
    /// Ticks whose overrun check ran (those that planned).
    pub timed: usize,
    /// The first tick whose command (bits, flags or clock reading) differed, and how.
    pub first_mismatch: Option<(usize, String)>,
    /// Instructions of the firmware's ticks that planned: min, mean, max.
    pub instructions: (u64, f64, u64),
    /// The tick budget in instructions.
    pub budget: u64,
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
    /// The clock and its budget per tick (the firmware's instructions when it is in the
    /// loop).
    budget: Budget,
}

impl<'f> Bench<'f> {
    fn new(faults: &'f Faults, budget: Budget) -> Self {
        Self {
            faults,
            noise_rng: Rng::new(faults.seed),
            fault_rng: Rng::new(faults.seed ^ 0x9E37_79B9_7F4A_7C15),
            history: Vec::new(),
            last: None,
            rep: Report {
                tick_us: (u64::MAX, 0.0, 0),
                tick_cycles: (u64::MAX, 0.0, 0),
                ..Default::default()
            },
            planned: 0,
            budget,
        }
    }

    /// Measures step `t` (`width` components of each row get noise and quantisation, a
    /// NaN/Inf may appear), then delivers a reading after the latency, or none (dropped),
    /// or the last one again (stale).
    fn sense(&mut self, t: usize, rows: &[[f32; MAX_STATE]], width: usize) -> Option<Reading> {
        let f = self.faults;
        let n = rows.len().min(ROWS);
        let mut r = Reading {
            seq: t as u32,
            rows: [[0.0; MAX_STATE]; ROWS],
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
        let budget = self.budget;
        let cycles = Cell::new(None);
        let mut clock = |w: Work| {
            let c = m4_cycles(w);
            cycles.set(Some(c));
            let used = match budget {
                Budget::Cycles(_) => c,
                Budget::HostMicros(_) => start.elapsed().as_micros() as u64,
            };
            if overrun {
                used.saturating_add(budget.limit()).saturating_add(1)
            } else {
                used
            }
        };
        self.count(ctl, reading, &mut clock, start, &cycles)
    }

    /// Runs tick `t` of `ctl` on `reading`: alone ([`Bench::tick`]), or with the firmware
    /// `fw` in the loop, which gets the same reading and whether the tick overruns, and whose
    /// command is returned, to drive the plant ([`Bench::tick_linked`] checks the host's).
    fn tick_maybe_linked<P: Policy>(
        &mut self,
        t: usize,
        ctl: &mut Controller<P>,
        reading: Option<&Reading>,
        fw: Option<&mut qemu::Qemu>,
    ) -> Result<Command<P::Action>, SimError>
    where
        P::Action: Wire + core::fmt::Debug,
    {
        let Some(q) = fw else {
            return Ok(self.tick(t, ctl, reading));
        };
        let overrun = self.faults.overrun_ticks.contains(&t);
        let reply = q.tick(reading, overrun)?;
        let host = self.tick_linked(t, ctl, reading, overrun, &reply);
        Ok(Command {
            action: Wire::from_words(&reply.words)
                .ok_or_else(|| SimError::FirmwareProtocol(format!("{reply:?}")))?,
            flags: host.flags,
        })
    }

    /// Runs tick `t` of `ctl` with the firmware's answer to the same reading: the host's
    /// clock reads what the firmware's did, and the commands must agree bit for bit.
    fn tick_linked<P: Policy>(
        &mut self,
        t: usize,
        ctl: &mut Controller<P>,
        reading: Option<&Reading>,
        overrun: bool,
        fw: &Reply,
    ) -> Command<P::Action>
    where
        P::Action: Wire + core::fmt::Debug,
    {
        let start = std::time::Instant::now();
        let injected = if overrun {
            self.budget.limit().saturating_add(1)
        } else {
            0
        };
        let mut read = None;
        let cycles = Cell::new(None);
        let mut clock = |w: Work| {
            let own = m4_cycles(w);
            cycles.set(Some(own));
            read = Some(own.saturating_add(injected));
            fw.clock.unwrap_or(0)
        };
        let cmd = self.count(ctl, reading, &mut clock, start, &cycles);
        let why = if cmd.action.to_words() != fw.words {
            Some(format!(
                "host command {:?}, firmware {:?}",
                cmd.action,
                P::Action::from_words(&fw.words)
            ))
        } else if cmd.flags != fw.flags {
            Some(format!(
                "host flags {:?}, firmware {:?}",
                cmd.flags, fw.flags
            ))
        } else if read.is_some() != fw.clock.is_some() {
            Some("the overrun check ran on one side only".to_string())
        } else if read != fw.clock {
            // The same work counted on both targets: the same M4 cycles.
            Some(format!(
                "host M4 clock {read:?} cycles, firmware {:?}",
                fw.clock
            ))
        } else {
            None
        };
        let link = self.rep.link.get_or_insert_with(|| LinkStats {
            instructions: (u64::MAX, 0.0, 0),
            budget: self.budget.limit(),
            ..Default::default()
        });
        link.ticks += 1;
        if link.first_mismatch.is_none() {
            link.first_mismatch = why.map(|w| (t, w));
        }
        if fw.clock.is_some() {
            link.timed += 1;
            let i = fw.instructions;
            link.instructions.0 = link.instructions.0.min(i);
            link.instructions.1 += i as f64;
            link.instructions.2 = link.instructions.2.max(i);
        }
        cmd
    }

    /// Ticks `ctl` with `clock` and counts the outcome; `cycles` holds the tick's estimated
    /// cycles once the clock has read them.
    fn count<P: Policy>(
        &mut self,
        ctl: &mut Controller<P>,
        reading: Option<&Reading>,
        clock: &mut dyn FnMut(Work) -> u64,
        start: std::time::Instant,
        cycles: &Cell<Option<u64>>,
    ) -> Command<P::Action> {
        let cmd = ctl.tick(reading, clock);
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
            let c = cycles.get().unwrap_or(0);
            self.rep.tick_cycles.0 = self.rep.tick_cycles.0.min(c);
            self.rep.tick_cycles.1 += c as f64;
            self.rep.tick_cycles.2 = self.rep.tick_cycles.2.max(c);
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
        if let Some(l) = self.rep.link.as_mut() {
            l.instructions.1 /= l.timed.max(1) as f64;
            if l.instructions.0 == u64::MAX {
                l.instructions.0 = 0;
            }
        }
        self.rep.tick_us.1 /= self.planned.max(1) as f64;
        self.rep.tick_cycles.1 /= self.planned.max(1) as f64;
        if self.planned == 0 {
            self.rep.tick_us.0 = 0;
            self.rep.tick_cycles.0 = 0;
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
/// planning over `settings.horizon` steps ([`HORIZON`] or [`MCU_HORIZON`]; the latter in the
/// microcontroller's capacities, [`McuRopeMpc`]). A corrupted blob (by
/// `faults.corrupt_blob`) is refused at boot: the error is returned.
///
/// With `firmware` (an ELF from [`qemu::build`], microcontroller configuration only) the
/// same controller also runs inside the firmware under QEMU on the same readings: its
/// commands drive the plant, the host's copy must give the same bits at every tick
/// ([`Report::link`]), judged on the firmware's clock (instructions): `budget` must be a
/// [`Budget::Cycles`]. Without it, `budget` names the clock: the M4 cost model's cycles for
/// each tick's work, or the host's time.
pub fn run(
    blob: &'static [u8],
    ep: &Episode,
    settings: MpcSettings,
    faults: &Faults,
    budget: Budget,
    firmware: Option<&std::path::Path>,
) -> Result<Report, SimError> {
    let model = boot(flash(blob, faults))?;
    match settings.horizon {
        HORIZON if firmware.is_none() => {
            let mut ws = WORKSPACE.lock().unwrap_or_else(|p| p.into_inner());
            let mut planner = PLANNER.lock().unwrap_or_else(|p| p.into_inner());
            let mut grad = GRAD.lock().unwrap_or_else(|p| p.into_inner());
            let mem = (&mut *ws, &mut *planner, &mut *grad);
            let mpc = RopeMpc::<HORIZON>::new(model, mem, &ep.task(), settings)?;
            rope_loop(
                Controller::new(mpc, budget.limit()),
                ep,
                faults,
                budget,
                None,
            )
        }
        MCU_HORIZON => {
            let mut ws = MCU_WORKSPACE.lock().unwrap_or_else(|p| p.into_inner());
            let mut planner = MCU_PLANNER.lock().unwrap_or_else(|p| p.into_inner());
            let mut grad = MCU_GRAD.lock().unwrap_or_else(|p| p.into_inner());
            let mem = (&mut *ws, &mut *planner, &mut *grad);
            let task = ep.task();
            let (iters, lr) = (settings.iters, settings.lr);
            let mpc = McuRopeMpc::new(model, mem, &task, settings)?;
            let fw = match firmware {
                Some(elf) => Some(qemu::Qemu::start(
                    elf,
                    &qemu::rope_task(&task, iters, lr, budget.for_firmware()?),
                )?),
                None => None,
            };
            rope_loop(Controller::new(mpc, budget.limit()), ep, faults, budget, fw)
        }
        HORIZON => Err(SimError::Core(Error::CallParameter {
            what: "the firmware in the loop runs the microcontroller configuration",
        })),
        _ => Err(SimError::Core(Error::CallParameter {
            what: "rope MPC horizon: rope::HORIZON or rope::MCU_HORIZON",
        })),
    }
}

/// The rope's closed loop around `ctl` (and the firmware's copy, when linked).
fn rope_loop<P: Policy<Action = [[f32; 2]; 2]>>(
    mut ctl: Controller<P>,
    ep: &Episode,
    faults: &Faults,
    budget: Budget,
    mut fw: Option<qemu::Qemu>,
) -> Result<Report, SimError> {
    let mut rope = ep.init.clone();
    let mut vel = ep.init_vel.clone();
    let m = rope.pos.len();
    let mut bench = Bench::new(faults, budget);
    for t in 0..rope::EPISODE {
        let delivered = bench.sense(t, &rope::sense(&rope, &vel), 4);
        let cmd = bench.tick_maybe_linked(t, &mut ctl, delivered.as_ref(), fw.as_mut())?;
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
    if let Some(q) = fw {
        q.finish()?;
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
    budget: Budget,
) -> Result<Report, Error> {
    let model = boot(flash(blob, faults))?;
    let mut ws = BOX_WORKSPACE.lock().unwrap_or_else(|p| p.into_inner());
    let mut planner = BOX_PLANNER.lock().unwrap_or_else(|p| p.into_inner());
    let mpc = BoxMpc::new(model, (&mut ws, &mut planner), &ep.goal_visible(), settings)?;
    let (mut scene, _) = boxes::pile(ep.seed, ep.index);
    let mut ctl = Controller::new(BoxPolicy::new(mpc, scene.pusher_x), budget.limit());
    let range = propnet_tasks::BoxParams::default().xdot;
    let mut bench = Bench::new(faults, budget);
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

/// One cradle episode's task: the right ball's target height, where the holder starts, and
/// the planner's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CradleEpisode {
    /// Target of the right ball's peak height.
    pub target: f32,
    /// The holder's angle at the start (degrees).
    pub start_deg: f32,
    /// Adam's learning rate on the release angle (radians).
    pub lr: f32,
    /// Planning ticks (one Adam step each) before release.
    pub release_after: usize,
    /// Ticks the episode lasts at most.
    pub ticks: usize,
}

/// Runs one cradle episode through the firmware loop with `faults`: the holder keeps the
/// left ball at the commanded angle (the actuator saturates at `faults.actuator_max`
/// degrees, and at 0..90), the sensor reads the balls at rest (noise, quantisation,
/// latency, drops, stale and NaN/Inf readings), the controller plans for `ep.ticks` ticks at
/// most (`ep.release_after` Adam steps, then release). After release the ground truth runs
/// [`cradle::HORIZON`] steps; the metric is `(peak - target)^2`.
///
/// `mcu` picks the microcontroller configuration (`cradle::McuCradlePolicy`: a checkpointed
/// rollout in [`MCU_CRADLE_WORKSPACE`] and [`MCU_CRADLE_ROLLOUT`]; the same bits as the
/// host's). With `firmware` (an ELF from [`qemu::build`] for [`qemu::LoopTask::Cradle`],
/// microcontroller configuration only) the same controller also runs inside the firmware
/// under QEMU on the same readings: its commands drive the holder, the host's copy must give
/// the same bits at every tick ([`Report::link`]), judged on the firmware's clock: `budget`
/// must be a [`Budget::Cycles`].
pub fn run_cradle(
    blob: &'static [u8],
    ep: &CradleEpisode,
    faults: &Faults,
    budget: Budget,
    mcu: bool,
    firmware: Option<&std::path::Path>,
) -> Result<(Report, CradleRun), SimError> {
    let model = boot(flash(blob, faults))?;
    let start = ep.start_deg.to_radians();
    if !mcu {
        if firmware.is_some() {
            return Err(SimError::Core(Error::CallParameter {
                what: "the firmware in the loop runs the microcontroller configuration",
            }));
        }
        let mut ws = CRADLE_WORKSPACE.lock().unwrap_or_else(|p| p.into_inner());
        let mut ro = CRADLE_ROLLOUT.lock().unwrap_or_else(|p| p.into_inner());
        let mem = (&mut *ws, &mut *ro);
        let ap = AnglePlanner::new(model, mem, ep.target, Default::default(), start, ep.lr)?;
        let ctl = Controller::new(CradlePolicy::new(ap, ep.release_after), budget.limit());
        return cradle_loop(ctl, ep, faults, budget, None);
    }
    let mut ws = MCU_CRADLE_WORKSPACE
        .lock()
        .unwrap_or_else(|p| p.into_inner());
    let mut ro = MCU_CRADLE_ROLLOUT.lock().unwrap_or_else(|p| p.into_inner());
    let mem = (&mut *ws, &mut *ro);
    let ap = McuAnglePlanner::new(model, mem, ep.target, Default::default(), start, ep.lr)?;
    let ctl = Controller::new(CradlePolicy::new(ap, ep.release_after), budget.limit());
    let fw = match firmware {
        Some(elf) => {
            let limit = budget.for_firmware()?;
            let task = qemu::cradle_task(ep.target, start, ep.lr, ep.release_after, limit);
            Some(qemu::Qemu::start(elf, &task)?)
        }
        None => None,
    };
    cradle_loop(ctl, ep, faults, budget, fw)
}

/// The cradle's loop around `ctl` (and the firmware's copy, when linked).
fn cradle_loop<P: Policy<Action = CradleCommand>>(
    mut ctl: Controller<P>,
    ep: &CradleEpisode,
    faults: &Faults,
    budget: Budget,
    mut fw: Option<qemu::Qemu>,
) -> Result<(Report, CradleRun), SimError> {
    let mut bench = Bench::new(faults, budget);
    let mut hold = ep.start_deg;
    let mut released = None;
    for t in 0..ep.ticks {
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
        let cmd = bench.tick_maybe_linked(t, &mut ctl, delivered.as_ref(), fw.as_mut())?;
        let (u, sat) = bench.saturate(cmd.action.hold_deg);
        bench.rep.saturated += sat as usize;
        hold = u.clamp(0.0, 90.0);
        if cmd.action.release {
            released = Some(hold);
            break;
        }
    }
    if let Some(q) = fw {
        q.finish()?;
    }
    let peak = released.map_or(f64::NAN, |deg| {
        cradle::true_peak(deg as f64, cradle::HORIZON)
    });
    let err = (peak - ep.target as f64).powi(2);
    let metric = if err.is_finite() { err } else { f64::INFINITY };
    Ok((
        bench.finish(metric),
        CradleRun {
            released_deg: released,
            peak,
        },
    ))
}
