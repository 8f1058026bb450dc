//! The firmware's clock: SysTick on the core clock, its 24-bit down-count extended by the
//! wraps its exception counts (so a long tick cannot wrap silently), and the ratio to
//! instructions measured once at boot over a loop of exactly 2,000,000 instructions (with
//! QEMU's `-icount shift=0` virtual time advances a fixed amount per instruction).

use core::cell::Cell;
use core::sync::atomic::{AtomicU32, Ordering};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m::peripheral::SYST;
use cortex_m_rt::exception;

/// SysTick's reload: the full 24 bits.
const RELOAD: u32 = 0x00FF_FFFF;

/// Wraps of the down-count so far.
static WRAPS: AtomicU32 = AtomicU32::new(0);

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

/// Iterations of the calibration loop (2 instructions each).
pub const CALIBRATION_ITERS: u32 = 1_000_000;

/// The running clock.
pub struct Clock {
    last: Cell<u64>,
    /// SysTick counts of the 2,000,000-instruction calibration loop.
    pub per_2m: u64,
}

impl Clock {
    /// Starts SysTick (core clock, full reload, wrap exception) and calibrates.
    pub fn start(syst: &mut SYST) -> Self {
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(RELOAD);
        syst.clear_current();
        syst.enable_interrupt();
        syst.enable_counter();
        let mut c = Self {
            last: Cell::new(0),
            per_2m: 1,
        };
        let t0 = c.now();
        let mut n: u32 = CALIBRATION_ITERS;
        // SAFETY: a register-only countdown loop of exactly 2 instructions per iteration.
        unsafe {
            core::arch::asm!("2:", "subs {0}, {0}, #1", "bne 2b", inout(reg) n);
        }
        let _ = n;
        c.per_2m = (c.now() - t0).max(1);
        c
    }

    /// SysTick counts since start: the wraps, then the down-count. A wrap whose exception
    /// is still pending when the count is read would make time go back by one period; the
    /// result never decreases.
    pub fn now(&self) -> u64 {
        let v = loop {
            let w = WRAPS.load(Ordering::Relaxed);
            let c = SYST::get_current();
            if WRAPS.load(Ordering::Relaxed) == w {
                break ((w as u64) << 24) + (RELOAD - c) as u64;
            }
        };
        let v = if v < self.last.get() {
            v + (1 << 24)
        } else {
            v
        };
        self.last.set(v);
        v
    }

    /// Instructions in `counts` SysTick counts; `u64::MAX` (an overrun) if the calibration
    /// counted nothing.
    pub fn instructions(&self, counts: u64) -> u64 {
        (counts * 2_000_000)
            .checked_div(self.per_2m)
            .unwrap_or(u64::MAX)
    }
}
