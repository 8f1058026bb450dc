//! Firmware: propnet-core on a Cortex-M4F. Embeds a blob, binds it to a `static`
//! workspace, rolls the cradle graph out for `STEPS` steps from a fixed state and prints
//! every final state as f32 bits over semihosting, then the SysTick count around the
//! rollout and around a calibration loop of exactly 2,000,000 instructions: with
//! `-icount shift=0` QEMU's virtual time advances a fixed amount per instruction, so the
//! ratio gives repeatable instruction counts. Exit code 0 on success, 1 on any error or fault.
#![no_std]
#![no_main]

use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::{debug, hprintln};
use panic_semihosting as _;
use propnet_core::control::{Planner, TargetHeight};
use propnet_core::{include_blob, Engine, Graph, GraphDims, Model, Workspace};

/// The model, read in place from flash.
static BLOB: &[u8] = include_blob!("../blob/model.pnb");

/// Activation memory: fixed at compile time (cradle capacity).
static mut WS: Workspace<10, 18, 16_384> = Workspace::new();

/// Horizon of the MPC tick.
const MPC_H: usize = 20;

/// The graph's feature lengths (cradle).
const DIMS: GraphDims = GraphDims {
    attr: 2,
    state: 4,
    action: 0,
    rel_attr: 1,
};

/// The planner's memory: per-step states, plan, Adam moments (fixed at compile time).
static mut PLANNER: Planner<10, 18, MPC_H> = Planner::new(DIMS);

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
    loop {}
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

/// The cradle at rest with the left ball raised (the host test builds the same graph).
fn cradle() -> Graph<10, 18> {
    let mut g: Graph<10, 18> = Graph::new(DIMS).unwrap_or_else(|_| fail("graph"));
    for k in 0..10 {
        let x = -100.0 + 50.0 * (k % 5) as f32;
        let (y, attr) = if k < 5 {
            (-125.0, [1.0, 0.0])
        } else {
            (125.0, [0.0, 1.0])
        };
        let s = if k == 0 {
            [-252.30104, -73.25336, 0.0, 0.0]
        } else {
            [x, y, 0.0, 0.0]
        };
        g.add_object(&s, &attr, &[])
            .unwrap_or_else(|_| fail("object"));
    }
    for k in 0..5 {
        let _ = g.add_relation(k, k + 5, &[0.0]);
        let _ = g.add_relation(k + 5, k, &[0.0]);
    }
    for k in 0..4 {
        let _ = g.add_relation(k, k + 1, &[0.0]);
        let _ = g.add_relation(k + 1, k, &[0.0]);
    }
    g
}

#[entry]
fn main() -> ! {
    paint_stack();
    let mut cp = cortex_m::Peripherals::take().unwrap_or_else(|| fail("peripherals"));
    let model = Model::from_blob(BLOB).unwrap_or_else(|_| fail("blob refused"));
    // SAFETY: the only reference to WS, taken once at boot.
    let ws = unsafe { &mut *core::ptr::addr_of_mut!(WS) };
    let mut engine = Engine::new(model, ws).unwrap_or_else(|_| fail("workspace too small"));
    let mut g = cradle();
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(0x00FF_FFFF);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();
    let t0 = cortex_m::peripheral::SYST::get_current();
    for _ in 0..STEPS {
        if engine.step(&mut g).is_err() {
            fail("step");
        }
    }
    let t1 = cortex_m::peripheral::SYST::get_current();
    // Calibration: a loop of exactly 2 instructions per iteration (subs + bne).
    let c0 = cortex_m::peripheral::SYST::get_current();
    let mut n: u32 = CALIBRATION_ITERS;
    // SAFETY: a register-only countdown loop.
    unsafe {
        core::arch::asm!("2:", "subs {0}, {0}, #1", "bne 2b", inout(reg) n);
    }
    let c1 = cortex_m::peripheral::SYST::get_current();
    let _ = n;
    for i in 0..10 {
        let s = g.state(i).unwrap_or(&[]);
        hprintln!(
            "state {} {:08x} {:08x} {:08x} {:08x}",
            i,
            s[0].to_bits(),
            s[1].to_bits(),
            s[2].to_bits(),
            s[3].to_bits()
        );
    }
    hprintln!(
        "steps {} systick {}",
        STEPS,
        t0.wrapping_sub(t1) & 0x00FF_FFFF
    );
    hprintln!(
        "calibration {} instructions systick {}",
        2 * CALIBRATION_ITERS,
        c0.wrapping_sub(c1) & 0x00FF_FFFF
    );
    // One MPC tick: the cost of the right ball's peak height over MPC_H predicted steps
    // from the initial state and its gradient with respect to that state (back-propagation
    // through time, activations recomputed), if the gradient calls fit the workspace.
    let need = engine.model().grad_arena_floats(10, 18);
    if need <= 16_384 {
        // SAFETY: the only reference to PLANNER, taken once.
        let planner = unsafe { &mut *core::ptr::addr_of_mut!(PLANNER) };
        let g0 = cradle();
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
        hprintln!("mpc horizon {} systick {}", MPC_H, m0.wrapping_sub(m1) & 0x00FF_FFFF);
    } else {
        hprintln!("mpc skipped: the gradient calls need {} floats of workspace", need);
    }
    hprintln!("stack high-water {} bytes", stack_high_water());
    debug::exit(debug::EXIT_SUCCESS);
    loop {}
}

#[exception]
unsafe fn HardFault(_ef: &ExceptionFrame) -> ! {
    hprintln!("hard fault");
    debug::exit(debug::EXIT_FAILURE);
    loop {}
}
