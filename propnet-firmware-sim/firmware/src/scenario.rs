//! The fixed inputs of the firmware's bench runs (a rollout and one MPC tick), built with the
//! scene facts and settings of `propnet-tasks`: the cradle at rest with the left ball
//! raised, and a bent, moving rope of the microcontroller configuration. The host test
//! (`tests/tests/firmware.rs`) includes this same file, so both sides run on the same bits.

use propnet_core::control::{GoalL2, PlanConfig};
use propnet_core::graph::MAX_ACTION;
use propnet_core::{Error, Graph};
use propnet_tasks::cradle;
use propnet_tasks::rope::{self, MpcSettings, RopeGraph, IMPULSE_MAX};

/// Masses of the rope.
pub const ROPE_M: usize = rope::MCU_MASSES;
/// Objects of the rope graph: the masses and 2 cylinders.
pub const ROPE_N: usize = rope::MCU_N;
/// Relations of the rope's chain graph.
pub const ROPE_R: usize = rope::MCU_R;
/// Horizon of the rope MPC tick.
pub const ROPE_H: usize = rope::MCU_HORIZON;
/// Workspace floats of the rope task.
pub const ROPE_F: usize = rope::MCU_F;

/// Release angle of the cradle's left ball (radians; 37.5°).
pub const CRADLE_THETA: f64 = 0.654_498_469_497_873_6;

/// The cradle at rest with the left ball raised by [`CRADLE_THETA`].
pub fn cradle() -> Result<Graph<{ cradle::N }, { cradle::R }>, Error> {
    Ok(cradle::start_graph(CRADLE_THETA)?.0)
}

/// A rope of 15 masses hanging from the pinned mass 0 at (300, 300), bent to the right and
/// moving, between two cylinders of radii 40 and 35, on the chain graph.
pub fn rope() -> Result<Graph<ROPE_N, ROPE_R>, Error> {
    let mut g = rope::rope_graph(ROPE_M, [40.0, 35.0], 1.0, RopeGraph::Chain)?;
    for k in 0..ROPE_M {
        let kf = k as f32;
        let v = if k == 0 {
            [0.0; 2]
        } else {
            [2.0 * kf, -1.5 * kf]
        };
        g.set_state(k, &[300.0 + 0.3 * kf * kf, 300.0 - 9.5 * kf, v[0], v[1]])?;
    }
    g.set_state(ROPE_M, &[240.0, 200.0, 0.0, 0.0])?;
    g.set_state(ROPE_M + 1, &[390.0, 170.0, 0.0, 0.0])?;
    Ok(g)
}

/// The rope MPC's goal: every mass, the rope swung to the left.
pub fn rope_goal() -> GoalL2<ROPE_N> {
    let mut goal = GoalL2::<ROPE_N> {
        goal: [[0.0; 2]; ROPE_N],
        mask: [false; ROPE_N],
        horizon: ROPE_H,
        running: 1.0,
    };
    for k in 0..ROPE_M {
        let kf = k as f32;
        goal.goal[k] = [300.0 - 4.0 * kf, 300.0 - 9.0 * kf];
        goal.mask[k] = true;
    }
    goal
}

/// The rope MPC's settings ([`MpcSettings::mcu`]) with `iters` Adam iterations on the impulses
/// of the two free-end masses.
pub fn rope_plan(iters: usize) -> PlanConfig<ROPE_N> {
    let mut controlled = [false; ROPE_N];
    controlled[ROPE_M - 2] = true;
    controlled[ROPE_M - 1] = true;
    PlanConfig {
        iters,
        lr: MpcSettings::mcu().lr,
        controlled,
        lo: [-IMPULSE_MAX; MAX_ACTION],
        hi: [IMPULSE_MAX; MAX_ACTION],
        evaluate_last: MpcSettings::mcu().evaluate_last,
    }
}
