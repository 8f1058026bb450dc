//! Firmware: propnet-core on a Cortex-M4F. Embeds a blob, binds it to a `static`
//! workspace, rolls a fixed graph out for `STEPS` steps and prints every final state as f32
//! bits over semihosting, then the SysTick count around the rollout and around a calibration
//! loop of exactly 2,000,000 instructions: with `-icount shift=0` QEMU's virtual time
//! advances a fixed amount per instruction, so the ratio gives repeatable instruction counts.
//! Then one MPC tick, timed the same way. The task is chosen at build time by
//! `PROPNET_FW_TASK`: `cradle` (default; the MPC tick is the cost of the right ball's peak
//! height over 20 steps and its gradient) or `rope` (the chain-graph rope and the rope MPC's
//! tick: `PROPNET_FW_ITERS` Adam iterations, default 1, over 4 steps). Exit code 0 on
//! success, 1 on any error or fault.
#![no_std]
#![no_main]

mod scenario;

use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::{debug, hprintln};
use panic_semihosting as _;
use propnet_core::blob::Relations;
use propnet_core::control::{Planner, TargetHeight};
use propnet_core::{include_blob, Engine, Graph, Model, Workspace};

/// The model, read in place from flash.
static BLOB: &[u8] = include_blob!("../blob/model.pnb");

/// Activation memory: fixed at compile time (cradle capacity).
static mut WS: Workspace<10, 18, 16_384> = Workspace::new();

/// Horizon of the MPC tick.
const MPC_H: usize = 20;

/// The planner's memory: per-step states, plan, Adam moments (fixed at compile time).
static mut PLANNER: Planner<10, 18, MPC_H> = Planner::new(scenario::CRADLE_DIMS);

/// Rollout length (override at build time with `PROPNET_FW_STEPS`).
const STEPS: usize = match option_env!("PROPNET_FW_STEPS") {
    Some(s) => parse(s),
    None => 3,
};

/// Iterations of the calibration loop.
const CALIBRATION_ITERS: u32 = 1_000_000;

const fn parse(s: &str) -> usize {
    let b = s.as_bytes();
    let mut i = 0;
    let mut v = 0;
    while i < b.len() {
        v = v * 10 + (b[i] - b'0') as usize;
        i += 1;
    }
    v
}

fn fail(what: &str) -> ! {
    hprintln!("error: {}", what);
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}

/// Pattern painted over the free RAM between the statics and the stack at boot.
const PAINT: u32 = 0xA5A5_5A5A;

extern "C" {
    /// End of the statics (`.bss` / `.data`), from cortex-m-rt's linker script.
    static mut __sheap: u32;
    /// Initial stack pointer (top of RAM).
    static _stack_start: u32;
}

/// Paints the free RAM below the current stack pointer (leaving 256 bytes for this frame).
fn paint_stack() {
    let sp = cortex_m::register::msp::read() as usize;
    let start = core::ptr::addr_of_mut!(__sheap) as usize;
    let mut p = start;
    while p + 4 < sp - 256 {
        // SAFETY: [__sheap, sp - 256) is RAM owned by no one yet (no heap; stack above).
        unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
}

/// Bytes of stack ever used: from the top of RAM down to the lowest overwritten word.
fn stack_high_water() -> usize {
    let start = core::ptr::addr_of_mut!(__sheap) as usize;
    let top = core::ptr::addr_of!(_stack_start) as usize;
    let mut p = start;
    // SAFETY: reads of painted RAM words.
    while p < top && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
        p += 4;
    }
    top - p
}

/// The task, from `PROPNET_FW_TASK` at build time.
const ROPE: bool = match option_env!("PROPNET_FW_TASK") {
    Some(t) => is_rope(t),
    None => false,
};

/// Adam iterations of the rope MPC tick (override with `PROPNET_FW_ITERS`).
const ROPE_ITERS: usize = match option_env!("PROPNET_FW_ITERS") {
    Some(s) => parse(s),
    None => 1,
};

const fn is_rope(t: &str) -> bool {
    let b = t.as_bytes();
    b.len() == 4 && b[0] == b'r' && b[1] == b'o' && b[2] == b'p' && b[3] == b'e'
}

/// Workspace floats of the rope task (the chain-graph rope models' gradient calls).
const ROPE_F: usize = 12_288;

/// Activation memory of the rope task (fixed at compile time).
static mut ROPE_WS: Workspace<{ scenario::ROPE_N }, { scenario::ROPE_R }, ROPE_F> =
    Workspace::new();

/// The rope MPC's planner (fixed at compile time).
static mut ROPE_PLANNER: Planner<{ scenario::ROPE_N }, { scenario::ROPE_R }, { scenario::ROPE_H }> =
    Planner::new(scenario::ROPE_DIMS);

/// SysTick's 24-bit down-count from `a` to `b`.
fn ticks(a: u32, b: u32) -> u32 {
    a.wrapping_sub(b) & 0x00FF_FFFF
}

/// Steps `g` `STEPS` times; prints the final states and the SysTick count.
fn rollout<const N: usize, const R: usize, const F: usize>(
    engine: &mut Engine<'_, '_, N, R, F>,
    g: &mut Graph<N, R>,
) {
    let t0 = cortex_m::peripheral::SYST::get_current();
    for _ in 0..STEPS {
        if engine.step(g).is_err() {
            fail("step");
        }
    }
    let t1 = cortex_m::peripheral::SYST::get_current();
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
    hprintln!("steps {} systick {}", STEPS, ticks(t0, t1));
}

/// Prints the SysTick count of exactly 2,000,000 instructions.
fn calibrate() {
    // A loop of exactly 2 instructions per iteration (subs + bne).
    let c0 = cortex_m::peripheral::SYST::get_current();
    let mut n: u32 = CALIBRATION_ITERS;
    // SAFETY: a register-only countdown loop.
    unsafe {
        core::arch::asm!("2:", "subs {0}, {0}, #1", "bne 2b", inout(reg) n);
    }
    let c1 = cortex_m::peripheral::SYST::get_current();
    let _ = n;
    hprintln!(
        "calibration {} instructions systick {}",
        2 * CALIBRATION_ITERS,
        ticks(c0, c1)
    );
}

/// The cradle: rollout, then the MPC tick (cost of the right ball's peak height over MPC_H
/// predicted steps and its gradient with respect to the initial state, by back-propagation
/// through time), if the gradient calls fit the workspace.
fn cradle(model: Model<'static>) {
    // SAFETY: the only reference to WS, taken once at boot.
    let ws = unsafe { &mut *core::ptr::addr_of_mut!(WS) };
    let mut engine = Engine::new(model, ws).unwrap_or_else(|_| fail("workspace too small"));
    let mut g = scenario::cradle().unwrap_or_else(|_| fail("graph"));
    rollout(&mut engine, &mut g);
    calibrate();
    let need = engine.model().grad_arena_floats(10, 18);
    if need > 16_384 {
        hprintln!(
            "mpc skipped: the gradient calls need {} floats of workspace",
            need
        );
        return;
    }
    // SAFETY: the only reference to PLANNER, taken once.
    let planner = unsafe { &mut *core::ptr::addr_of_mut!(PLANNER) };
    let g0 = scenario::cradle().unwrap_or_else(|_| fail("graph"));
    let mut obj = TargetHeight::new(4, 1, -100.0);
    let m0 = cortex_m::peripheral::SYST::get_current();
    let cost = planner
        .cost_and_grad(&mut engine, &mut (), &g0, &mut obj)
        .unwrap_or_else(|_| fail("mpc tick"));
    let m1 = cortex_m::peripheral::SYST::get_current();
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
    hprintln!("mpc horizon {} systick {}", MPC_H, ticks(m0, m1));
}

/// The rope (chain graph): rollout with zero impulses, then one tick of the rope MPC: shift
/// the plan, `ROPE_ITERS` Adam iterations over `ROPE_H` steps towards the goal, keep the best
/// plan, read the first impulses of the two free-end masses.
fn rope(model: Model<'static>) {
    // SAFETY: the only reference to ROPE_WS, taken once at boot.
    let ws = unsafe { &mut *core::ptr::addr_of_mut!(ROPE_WS) };
    let mut engine = Engine::new(model, ws).unwrap_or_else(|_| fail("workspace too small"));
    let mut g = scenario::rope().unwrap_or_else(|_| fail("graph"));
    rollout(&mut engine, &mut g);
    calibrate();
    let need = engine
        .model()
        .grad_arena_floats(scenario::ROPE_N, scenario::ROPE_R);
    if need > ROPE_F {
        hprintln!(
            "mpc skipped: the gradient calls need {} floats of workspace",
            need
        );
        return;
    }
    // SAFETY: the only reference to ROPE_PLANNER, taken once.
    let planner = unsafe { &mut *core::ptr::addr_of_mut!(ROPE_PLANNER) };
    let g0 = scenario::rope().unwrap_or_else(|_| fail("graph"));
    let mut goal = scenario::rope_goal();
    let cfg = scenario::rope_plan(ROPE_ITERS);
    let m0 = cortex_m::peripheral::SYST::get_current();
    planner.shift();
    let rep = planner
        .optimize(&mut engine, &mut (), &g0, &mut goal, &cfg)
        .unwrap_or_else(|_| fail("mpc tick"));
    let a = planner.first_action();
    let m1 = cortex_m::peripheral::SYST::get_current();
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
        ticks(m0, m1)
    );
}

#[entry]
fn main() -> ! {
    paint_stack();
    let mut cp = cortex_m::Peripherals::take().unwrap_or_else(|| fail("peripherals"));
    let model = Model::from_blob(BLOB).unwrap_or_else(|_| fail("blob refused"));
    // The graphs built here: the rope's chain, or the cradle's full relation set.
    let layout = if ROPE {
        Relations::Chain
    } else {
        Relations::Full
    };
    model
        .check_relations(layout)
        .unwrap_or_else(|_| fail("blob trained on another relation layout"));
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(0x00FF_FFFF);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();
    if ROPE {
        rope(model);
    } else {
        cradle(model);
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
