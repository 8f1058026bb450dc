//! Firmware: propnet-core and the shared controllers of propnet-tasks on a Cortex-M4F (QEMU
//! `netduinoplus2` = STM32F405). It embeds a blob (by default the task's shipped
//! microcontroller model, see `build.rs`), binds it to static memory and runs in one of two
//! modes, chosen at build time by `PROPNET_FW_MODE`:
//!
//! - `bench` (default): rolls a fixed graph (`scenario.rs`) out for `PROPNET_FW_STEPS` steps
//!   and prints every final state as f32 bits over semihosting, the SysTick count of the
//!   rollout and of a calibration loop of exactly 2,000,000 instructions (with `-icount
//!   shift=0` the ratio gives repeatable instruction counts), then one MPC tick timed the same
//!   way. `PROPNET_FW_TASK` picks the task: `cradle` (default; the MPC tick is the cost of the
//!   right ball's peak height over 20 steps and its gradient) or `rope` (the chain-graph rope
//!   and the rope MPC's tick: `PROPNET_FW_ITERS` Adam iterations, default 1).
//! - `loop`: the closed loop. The host sends the episode's task, then one sensor reading per
//!   tick; the firmware runs `propnet_tasks::tick::Controller` around the task's controller
//!   of the microcontroller configuration (rope: the MPC `McuRopeMpc`; cradle: the
//!   release-angle planner `McuCradlePolicy`) and answers each tick with the command's bits,
//!   its flags and its cost in instructions (`link.rs` has the protocol).
//!
//! Exit code 0 on success, 1 on any error or fault.
#![no_std]
#![no_main]

mod clock;
mod link;
mod scenario;

use clock::Clock;
use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::{debug, hprintln};
use panic_semihosting as _;
use propnet_core::blob::Relations;
use propnet_core::control::{CheckpointedRollout, Planner, TargetHeight};
use propnet_core::{include_blob, Engine, Graph, GraphGrad, Model, Workspace};
use propnet_tasks::clock::m4_cycles;
use propnet_tasks::cradle::{CradleCommand, CradlePolicy, McuAnglePlanner};
use propnet_tasks::rope::{self, McuRopeMpc, MpcSettings, RopeGoal};
use propnet_tasks::tick::{Command, Controller, Policy, Reading};
use propnet_tasks::{cradle, RopeGraph};
use static_cell::ConstStaticCell;

/// The model, read in place from flash.
static BLOB: &[u8] = include_blob!(concat!(env!("OUT_DIR"), "/model.pnb"));

/// A positive decimal build-time setting (`build.rs` refuses anything else).
const fn parse(s: &str) -> usize {
    let b = s.as_bytes();
    let mut i = 0;
    let mut v = 0;
    while i < b.len() {
        assert!(
            b[i].is_ascii_digit(),
            "a build-time setting is not a decimal integer"
        );
        v = v * 10 + (b[i] - b'0') as usize;
        i += 1;
    }
    v
}

const fn eq(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

/// Rollout length of the bench (`PROPNET_FW_STEPS`).
const STEPS: usize = match option_env!("PROPNET_FW_STEPS") {
    Some(s) => parse(s),
    None => 3,
};

/// The task (`PROPNET_FW_TASK`).
const ROPE: bool = match option_env!("PROPNET_FW_TASK") {
    Some(t) => eq(t, "rope"),
    None => false,
};

/// The closed loop (`PROPNET_FW_MODE=loop`) instead of the bench.
const LOOP: bool = match option_env!("PROPNET_FW_MODE") {
    Some(m) => eq(m, "loop"),
    None => false,
};

/// Adam iterations of the bench's rope MPC tick (`PROPNET_FW_ITERS`).
const ROPE_ITERS: usize = match option_env!("PROPNET_FW_ITERS") {
    Some(s) => parse(s),
    None => 1,
};

/// Horizon of the bench's cradle MPC tick.
const MPC_H: usize = 20;
/// Workspace floats of the cradle bench.
const CRADLE_F: usize = 16_384;

/// Activation memory of the cradle bench.
static CRADLE_WS: ConstStaticCell<Workspace<{ cradle::N }, { cradle::R }, CRADLE_F>> =
    ConstStaticCell::new(Workspace::new());
/// The cradle bench's planner: per-step states, plan, Adam moments.
static CRADLE_PLANNER: ConstStaticCell<Planner<{ cradle::N }, { cradle::R }, MPC_H>> =
    ConstStaticCell::new(Planner::new(cradle::DIMS));
/// Activation memory of the rope (bench and loop).
static ROPE_WS: ConstStaticCell<Workspace<{ rope::MCU_N }, { rope::MCU_R }, { rope::MCU_F }>> =
    ConstStaticCell::new(Workspace::new());
/// The rope MPC's planner.
static ROPE_PLANNER: ConstStaticCell<
    Planner<{ rope::MCU_N }, { rope::MCU_R }, { rope::MCU_HORIZON }>,
> = ConstStaticCell::new(Planner::new(rope::DIMS));
/// The rope MPC's gradient scratch (online adaptation).
static ROPE_GRAD: ConstStaticCell<GraphGrad<{ rope::MCU_N }, { rope::MCU_R }>> =
    ConstStaticCell::new(GraphGrad::new());
/// Activation memory of the cradle loop's planner.
static CRADLE_LOOP_WS: ConstStaticCell<Workspace<{ cradle::N }, { cradle::R }, { cradle::MCU_F }>> =
    ConstStaticCell::new(Workspace::new());
/// The cradle loop's rollout: its checkpoints and one segment of states.
static CRADLE_LOOP_ROLLOUT: ConstStaticCell<
    CheckpointedRollout<
        { cradle::N },
        { cradle::R },
        { cradle::MCU_CHECKPOINTS },
        { cradle::MCU_SEGMENT },
    >,
> = ConstStaticCell::new(CheckpointedRollout::new(cradle::DIMS));

fn fail(what: &str) -> ! {
    hprintln!("error: {}", what);
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}

/// Bytes of stack ever used: cortex-m-rt (`paint-stack`) paints the stack region at reset;
/// the words no longer painted are the high-water mark. With flip-link the stack sits below
/// the statics, so an overflow faults at the bottom of RAM instead of writing over them.
fn stack_high_water() -> u32 {
    cortex_m_stack::stack_size() - cortex_m_stack::stack_painted()
}

/// `STEPS` forward steps of `g`: its own symbol, so that the cycle estimate
/// (`firmware_cycles`) can find the code of a step.
#[inline(never)]
fn steps<const N: usize, const R: usize, const F: usize>(
    engine: &mut Engine<'_, '_, N, R, F>,
    g: &mut Graph<N, R>,
) -> Result<(), propnet_core::Error> {
    for _ in 0..STEPS {
        engine.step(g)?;
    }
    Ok(())
}

/// Steps `g` `STEPS` times; prints the final states and the SysTick count.
fn rollout<const N: usize, const R: usize, const F: usize>(
    clock: &Clock,
    engine: &mut Engine<'_, '_, N, R, F>,
    g: &mut Graph<N, R>,
) {
    let t0 = clock.now();
    if steps(engine, g).is_err() {
        fail("step");
    }
    let t1 = clock.now();
    for i in 0..g.n_objects() {
        let Some(&[x, y, vx, vy, ..]) = g.state(i) else {
            fail("state");
        };
        hprintln!(
            "state {} {:08x} {:08x} {:08x} {:08x}",
            i,
            x.to_bits(),
            y.to_bits(),
            vx.to_bits(),
            vy.to_bits()
        );
    }
    hprintln!("steps {} systick {}", STEPS, t1 - t0);
    hprintln!(
        "calibration {} instructions systick {}",
        2 * clock::CALIBRATION_ITERS,
        clock.per_2m
    );
}

/// The cradle bench's MPC tick: the cost and its gradient through `MPC_H` steps. Its own
/// symbol, for the cycle estimate.
#[inline(never)]
fn cradle_mpc_tick(
    planner: &mut Planner<{ cradle::N }, { cradle::R }, MPC_H>,
    engine: &mut Engine<'_, '_, { cradle::N }, { cradle::R }, CRADLE_F>,
    g0: &Graph<{ cradle::N }, { cradle::R }>,
    obj: &mut TargetHeight,
) -> Result<f32, propnet_core::Error> {
    planner.cost_and_grad(engine, &mut (), g0, obj)
}

/// The cradle bench: rollout, then the MPC tick (cost of the right ball's peak height over
/// MPC_H predicted steps and its gradient with respect to the initial state, by
/// back-propagation through time), if the gradient calls fit the workspace.
fn cradle_bench(clock: &Clock, model: Model<'static>) {
    let mut engine =
        Engine::new(model, CRADLE_WS.take()).unwrap_or_else(|_| fail("workspace too small"));
    let mut g = scenario::cradle().unwrap_or_else(|_| fail("graph"));
    rollout(clock, &mut engine, &mut g);
    let need = engine.model().grad_arena_floats(cradle::N, cradle::R);
    if need > CRADLE_F {
        hprintln!(
            "mpc skipped: the gradient calls need {} floats of workspace",
            need
        );
        return;
    }
    let planner = CRADLE_PLANNER.take();
    let g0 = scenario::cradle().unwrap_or_else(|_| fail("graph"));
    let mut obj = TargetHeight::new(4, 1, -100.0);
    let m0 = clock.now();
    let cost =
        cradle_mpc_tick(planner, &mut engine, &g0, &mut obj).unwrap_or_else(|_| fail("mpc tick"));
    let m1 = clock.now();
    let d = planner.initial_state_grad()[0];
    hprintln!(
        "mpc {} {:08x} {:08x} {:08x} {:08x} {:08x}",
        MPC_H,
        cost.to_bits(),
        d[0].to_bits(),
        d[1].to_bits(),
        d[2].to_bits(),
        d[3].to_bits()
    );
    hprintln!("mpc horizon {} systick {}", MPC_H, m1 - m0);
}

/// The rope bench's MPC tick: shift the plan, then the Adam iterations over the horizon. Its
/// own symbol, for the cycle estimate.
#[inline(never)]
fn rope_mpc_tick(
    planner: &mut Planner<{ rope::MCU_N }, { rope::MCU_R }, { rope::MCU_HORIZON }>,
    engine: &mut Engine<'_, '_, { rope::MCU_N }, { rope::MCU_R }, { rope::MCU_F }>,
    g0: &Graph<{ rope::MCU_N }, { rope::MCU_R }>,
    goal: &mut propnet_core::control::GoalL2<{ rope::MCU_N }>,
    cfg: &propnet_core::control::PlanConfig<{ rope::MCU_N }>,
) -> Result<propnet_core::control::PlanReport, propnet_core::Error> {
    planner.shift();
    planner.optimize(engine, &mut (), g0, goal, cfg)
}

/// The rope bench (chain graph): rollout with zero impulses, then one tick of the rope MPC:
/// shift the plan, `ROPE_ITERS` Adam iterations over the horizon towards the goal, keep the
/// best plan, read the first impulses of the two free-end masses.
fn rope_bench(clock: &Clock, model: Model<'static>) {
    let mut engine =
        Engine::new(model, ROPE_WS.take()).unwrap_or_else(|_| fail("workspace too small"));
    let mut g = scenario::rope().unwrap_or_else(|_| fail("graph"));
    rollout(clock, &mut engine, &mut g);
    let need = engine
        .model()
        .grad_arena_floats(scenario::ROPE_N, scenario::ROPE_R);
    if need > scenario::ROPE_F {
        hprintln!(
            "mpc skipped: the gradient calls need {} floats of workspace",
            need
        );
        return;
    }
    let planner = ROPE_PLANNER.take();
    let g0 = scenario::rope().unwrap_or_else(|_| fail("graph"));
    let mut goal = scenario::rope_goal();
    let cfg = scenario::rope_plan(ROPE_ITERS);
    let m0 = clock.now();
    let rep = rope_mpc_tick(planner, &mut engine, &g0, &mut goal, &cfg)
        .unwrap_or_else(|_| fail("mpc tick"));
    let a = planner.first_action();
    let m1 = clock.now();
    let (i, j) = (scenario::ROPE_M - 2, scenario::ROPE_M - 1);
    hprintln!(
        "mpc {} {:08x} {:08x} {:08x} {:08x} {:08x}",
        ROPE_ITERS,
        rep.best_cost.to_bits(),
        a[i][0].to_bits(),
        a[i][1].to_bits(),
        a[j][0].to_bits(),
        a[j][1].to_bits()
    );
    hprintln!(
        "mpc horizon {} iterations {} systick {}",
        scenario::ROPE_H,
        ROPE_ITERS,
        m1 - m0
    );
}

/// The closed loop of the rope (protocol in `link.rs`'s terms, one line each way):
///
/// - host: `T <masses> <iters> <lr> <budget> <r0> <r1> <goal x y ...>`; firmware: `ok` or
///   `err <what>`.
/// - host, per tick: `R <seq> <overrun> <n> <x y vx vy ...>` (a reading of `n` rows) or
///   `D <overrun>` (none arrived); firmware: `C <flags> <clock> <instructions> <a00> <a01>
///   <a10> <a11>`: the command's flags, the cycles the M4 clock gave the overrun check
///   (`-` when the check did not run), the tick's instructions, and the impulses' bits.
/// - host: `Q`; the firmware exits with code 0.
///
/// Floats are the hex of their bits; `overrun` 1 makes the tick's clock report one
/// cycle over the budget (the fault bench's injected overrun).
fn rope_loop(clock: &Clock, model: Model<'static>) {
    let mut link = link::Link::open().unwrap_or_else(|_| fail("the host link's pipes"));
    let (task, settings, budget) = {
        let mut t = link.line().unwrap_or_else(|_| fail("task line"));
        let task = (|| {
            if t.word()? != "T" {
                return Err(link::LinkError::Field);
            }
            let masses = t.int()?;
            let iters = t.int()?;
            let lr = t.f32()?;
            let budget = t.int()? as u64;
            let cyl_radius = [t.f32()?, t.f32()?];
            let mut goal = [[0f32; 2]; rope::N];
            for g in goal.iter_mut().take(masses.min(rope::N)) {
                *g = [t.f32()?, t.f32()?];
            }
            let settings = MpcSettings {
                iters,
                lr,
                ..MpcSettings::mcu()
            };
            Ok((
                RopeGoal {
                    masses,
                    cyl_radius,
                    goal,
                },
                settings,
                budget,
            ))
        })();
        task.unwrap_or_else(|_| fail("task line fields"))
    };
    let mpc = match bind_mpc(model, &task, settings) {
        Some(m) => m,
        None => {
            let _ = link.send(format_args!("err mpc"));
            fail("the rope MPC refused the task");
        }
    };
    serve(&mut link, Controller::new(mpc, budget), clock, budget);
}

/// The closed loop of the cradle (the rope's protocol, another task line and command):
///
/// - host: `T <target> <start> <lr> <release_after> <budget>`: the right ball's target
///   height, the starting angle and Adam's learning rate (radians), the planning ticks
///   before release, the tick budget; firmware: `ok` or `err <what>`.
/// - per tick, as the rope's; the command's words are the holding angle's bits (degrees)
///   and the release (0 or 1).
fn cradle_loop(clock: &Clock, model: Model<'static>) {
    let mut link = link::Link::open().unwrap_or_else(|_| fail("the host link's pipes"));
    let (target, start, lr, release_after, budget) = {
        let mut t = link.line().unwrap_or_else(|_| fail("task line"));
        let task = (|| {
            if t.word()? != "T" {
                return Err(link::LinkError::Field);
            }
            Ok((t.f32()?, t.f32()?, t.f32()?, t.int()?, t.int()? as u64))
        })();
        task.unwrap_or_else(|_| fail("task line fields"))
    };
    let planner = match bind_planner(model, target, start, lr) {
        Some(p) => p,
        None => {
            let _ = link.send(format_args!("err planner"));
            fail("the cradle planner refused the task");
        }
    };
    let policy = CradlePolicy::new(planner, release_after);
    serve(&mut link, Controller::new(policy, budget), clock, budget);
}

/// A command's words on the link (floats as their bits).
trait Wire {
    /// The words, and how many of them are used.
    fn words(&self) -> ([u32; 4], usize);
}

impl Wire for [[f32; 2]; 2] {
    fn words(&self) -> ([u32; 4], usize) {
        let a = self;
        let w = [a[0][0], a[0][1], a[1][0], a[1][1]].map(f32::to_bits);
        (w, 4)
    }
}

impl Wire for CradleCommand {
    fn words(&self) -> ([u32; 4], usize) {
        ([self.hold_deg.to_bits(), self.release as u32, 0, 0], 2)
    }
}

/// Words as ` <hex> <hex> ...`.
struct Words([u32; 4], usize);

impl core::fmt::Display for Words {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        for w in self.0.iter().take(self.1) {
            write!(f, " {w:08x}")?;
        }
        Ok(())
    }
}

/// The ticks of a closed loop after its task line was accepted: answers `ok`, then one `C`
/// line per `R` or `D` line until `Q`.
fn serve<P: Policy>(link: &mut link::Link, mut ctl: Controller<P>, clock: &Clock, budget: u64)
where
    P::Action: Wire,
{
    let ok = link.send(format_args!("ok"));
    ok.unwrap_or_else(|_| fail("host link"));
    let mut rows = [[0f32; propnet_core::graph::MAX_STATE]; propnet_tasks::tick::ROWS];
    loop {
        let mut t = link.line().unwrap_or_else(|_| fail("tick line"));
        let (reading, overrun) = match t.word() {
            Ok("Q") => return,
            Ok("R") => {
                let r = (|| {
                    let seq = t.int()? as u32;
                    let overrun = t.int()? != 0;
                    let n = t.int()?.min(rows.len());
                    for row in rows.iter_mut().take(n) {
                        for v in row.iter_mut().take(4) {
                            *v = t.f32()?;
                        }
                    }
                    Ok::<_, link::LinkError>((Reading::new(seq, &rows[..n]), overrun))
                })();
                let (r, o) = r.unwrap_or_else(|_| fail("reading fields"));
                (Some(r), o)
            }
            Ok("D") => (None, t.int().unwrap_or_else(|_| fail("D fields")) != 0),
            _ => fail("tick line kind"),
        };
        let (cmd, seen, spent) = control_tick(&mut ctl, reading.as_ref(), clock, overrun, budget);
        let (w, n) = cmd.action.words();
        let sent = link.send(format_args!(
            "C {} {} {}{}",
            cmd.flags.0,
            ClockField(seen),
            spent,
            Words(w, n)
        ));
        sent.unwrap_or_else(|_| fail("host link"));
    }
}

/// Model load: reads the blob in place and checks it against the graphs this firmware builds
/// (`layout`). Its own symbol, a root of the panic-path check (`propnet-firmware-sim
/// --panic-path`): nothing it reaches may panic.
#[inline(never)]
fn load_model(blob: &'static [u8], layout: Relations) -> Option<Model<'static>> {
    let model = Model::from_blob(blob).ok()?;
    model.check_relations(layout).ok()?;
    Some(model)
}

/// Binds the rope MPC to its static memory for `task` (`None`: refused). A root of the
/// panic-path check, like the tick.
#[inline(never)]
fn bind_mpc(
    model: Model<'static>,
    task: &RopeGoal,
    settings: MpcSettings,
) -> Option<McuRopeMpc<'static, 'static>> {
    let mem = (
        ROPE_WS.try_take()?,
        ROPE_PLANNER.try_take()?,
        ROPE_GRAD.try_take()?,
    );
    McuRopeMpc::new(model, mem, task, settings).ok()
}

/// Binds the cradle planner to its static memory for the target height `target`, from the
/// angle `start` with Adam's step `lr` (`None`: refused). A root of the panic-path check.
#[inline(never)]
fn bind_planner(
    model: Model<'static>,
    target: f32,
    start: f32,
    lr: f32,
) -> Option<McuAnglePlanner<'static, 'static>> {
    let mem = (CRADLE_LOOP_WS.try_take()?, CRADLE_LOOP_ROLLOUT.try_take()?);
    McuAnglePlanner::new(model, mem, target, Default::default(), start, lr).ok()
}

/// One control tick: the shared controller on `reading`, its overrun check on the M4 clock
/// (`propnet_tasks::clock::m4_cycles` of the tick's work, the fault bench's clock: QEMU
/// counts instructions, not cycles; a board would read its cycle counter here), `overrun`
/// the host's injected overrun, one cycle over `budget`. Returns the command, the value the
/// check read (`None`: it did not run) and the tick's instructions. A root of the panic-path
/// check: nothing it reaches may panic.
#[inline(never)]
fn control_tick<P: Policy>(
    ctl: &mut Controller<P>,
    reading: Option<&Reading>,
    clock: &Clock,
    overrun: bool,
    budget: u64,
) -> (Command<P::Action>, Option<u64>, u64) {
    let mut seen = None;
    let t0 = clock.now();
    let cmd = ctl.tick(reading, &mut |work| {
        let injected = if overrun { budget.saturating_add(1) } else { 0 };
        let c = m4_cycles(work).saturating_add(injected);
        seen = Some(c);
        c
    });
    (cmd, seen, clock.instructions(clock.now() - t0))
}

/// The clock field of a `C` line: the value the overrun check read, or `-` when it did not run.
struct ClockField(Option<u64>);

impl core::fmt::Display for ClockField {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.0 {
            Some(c) => write!(f, "{c}"),
            None => f.write_str("-"),
        }
    }
}

#[entry]
fn main() -> ! {
    let mut cp = cortex_m::Peripherals::take().unwrap_or_else(|| fail("peripherals"));
    // The graphs built here: the rope's chain, or the cradle's full relation set.
    let layout = if ROPE {
        RopeGraph::Chain.layout()
    } else {
        Relations::Full
    };
    let model = load_model(BLOB, layout)
        .unwrap_or_else(|| fail("blob refused (corrupt, or trained on another relation layout)"));
    let clock = Clock::start(&mut cp.SYST);
    match (ROPE, LOOP) {
        (true, true) => rope_loop(&clock, model),
        (true, false) => rope_bench(&clock, model),
        (false, true) => cradle_loop(&clock, model),
        (false, false) => cradle_bench(&clock, model),
    }
    hprintln!("stack high-water {} bytes", stack_high_water());
    debug::exit(debug::EXIT_SUCCESS);
    loop {
        cortex_m::asm::wfi();
    }
}

#[exception]
unsafe fn HardFault(_ef: &ExceptionFrame) -> ! {
    hprintln!("hard fault");
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}
