//! The Cortex-M4F clock of the fault bench: a tick charged in cycles for the work its model
//! passes did, so that whether a tick overruns depends on the controller and the model, not
//! on the host that simulates it.
//!
//! The cost model charges each forward pass `A` cycles per multiply-add and `B` per layer
//! output (bias, activation, store and the row's gather and scatter), and each backward pass
//! `A_BACK` per multiply-add and `B_BACK` per layer output ([`Work`] counts both). The four
//! constants are fitted to the cycles that `propnet-firmware-sim/src/cycles.rs` estimates
//! from the firmware's execution under QEMU for the shipped microcontroller models
//! (`results/firmware-cycles.json`: a `cradle-mcu` and a `rope-mcu` step give `A` and `B`,
//! what their MPC ticks leave gives `A_BACK` and `B_BACK`); `tests/tests/clock.rs` repeats
//! the fit from that record and requires the constants below to match it.

use propnet_core::Work;

/// The Cortex-M4F's clock (the STM32F405 of the netduinoplus2 board at its rated speed).
pub const M4_HZ: u64 = 168_000_000;

/// The control rate of the rope and the box.
pub const TICK_HZ: u64 = 50;

/// Cycles in one 20 ms tick at [`M4_HZ`]: the budget of a rope or box tick.
pub const TICK_CYCLES: u64 = M4_HZ / TICK_HZ;

/// The budget of one planning tick of the cradle, which plans while it holds the ball: 10 s
/// at [`M4_HZ`] (one tick of the cradle's angle planner is a forward and a backward pass
/// through 1000 steps).
pub const CRADLE_PLAN_CYCLES: u64 = 10 * M4_HZ;

/// Cycles per multiply-add of a forward pass, in thousandths.
pub const A_MILLI: u64 = 2_900;

/// Cycles per layer output of a forward pass, in thousandths.
pub const B_MILLI: u64 = 46_633;

/// Cycles per multiply-add of a backward pass, in thousandths.
pub const A_BACK_MILLI: u64 = 6_101;

/// Cycles per layer output of a backward pass, in thousandths.
pub const B_BACK_MILLI: u64 = 142_509;

/// The estimated Cortex-M4F cycles of `work` (integer arithmetic: the same number on every
/// host and target).
pub fn m4_cycles(work: Work) -> u64 {
    let pass = |(a, b): (u64, u64), macs: u64, outputs: u64| {
        u128::from(a) * u128::from(macs) + u128::from(b) * u128::from(outputs)
    };
    let forward = pass((A_MILLI, B_MILLI), work.forward_macs, work.forward_outputs);
    let backward = pass(
        (A_BACK_MILLI, B_BACK_MILLI),
        work.backward_macs,
        work.backward_outputs,
    );
    let milli = forward + backward;
    u64::try_from(milli / 1000).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tick_budget_is_20_ms() {
        assert_eq!(TICK_CYCLES, 3_360_000);
        assert_eq!(CRADLE_PLAN_CYCLES, 1_680_000_000);
    }

    #[test]
    fn cycles_grow_with_each_kind_of_work_and_saturate() {
        let w = |a, b, c, d| Work {
            forward_macs: a,
            forward_outputs: b,
            backward_macs: c,
            backward_outputs: d,
        };
        assert_eq!(m4_cycles(Work::default()), 0);
        assert_eq!(m4_cycles(w(1000, 0, 0, 0)), A_MILLI);
        assert_eq!(m4_cycles(w(0, 1000, 0, 0)), B_MILLI);
        assert_eq!(m4_cycles(w(0, 0, 1000, 0)), A_BACK_MILLI);
        assert_eq!(m4_cycles(w(0, 0, 0, 1000)), B_BACK_MILLI);
        // The sum of the thousandths is rounded down once.
        let milli = 1000 * A_MILLI + 100 * B_MILLI; // the forward pass, in thousandths
        assert_eq!(m4_cycles(w(1000, 100, 0, 0)), milli / 1000);
        let back = 1000 * A_BACK_MILLI + 100 * B_BACK_MILLI;
        let fb = m4_cycles(w(1000, 100, 1000, 100));
        assert_eq!(fb, (milli + back) / 1000);
        assert!(
            fb > 2 * (milli / 1000),
            "a backward pass costs more than its forward"
        );
        assert_eq!(
            m4_cycles(w(u64::MAX, u64::MAX, u64::MAX, u64::MAX)),
            u64::MAX
        );
    }
}
