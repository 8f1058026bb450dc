//! The fixed inputs of the firmware's runs: the cradle graph and the rope MPC tick. The
//! host test (`tests/tests/firmware.rs`) includes this same file, so both sides run on the
//! same bits.

use propnet_core::control::{GoalL2, PlanConfig};
use propnet_core::graph::MAX_ACTION;
use propnet_core::{Error, Graph, GraphDims};

/// The cradle graph's feature lengths.
pub const CRADLE_DIMS: GraphDims = GraphDims {
    attr: 2,
    state: 4,
    action: 0,
    rel_attr: 1,
};

/// The cradle at rest with the left ball raised.
pub fn cradle() -> Result<Graph<10, 18>, Error> {
    let mut g: Graph<10, 18> = Graph::new(CRADLE_DIMS)?;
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
        g.add_object(&s, &attr, &[])?;
    }
    for k in 0..5 {
        g.add_relation(k, k + 5, &[0.0])?;
        g.add_relation(k + 5, k, &[0.0])?;
    }
    for k in 0..4 {
        g.add_relation(k, k + 1, &[0.0])?;
        g.add_relation(k + 1, k, &[0.0])?;
    }
    Ok(g)
}

/// Masses of the rope.
pub const ROPE_M: usize = 15;
/// Objects of the rope graph: the masses and 2 cylinders.
pub const ROPE_N: usize = ROPE_M + 2;
/// Relations of the rope's chain graph: mass-cylinder contacts, one-hop and two-hop springs.
pub const ROPE_R: usize = 6 * ROPE_M - 6;
/// Horizon of the rope MPC tick (`propnet_firmware_sim::rope::MCU_HORIZON`).
pub const ROPE_H: usize = 3;
/// The rope graph's feature lengths.
pub const ROPE_DIMS: GraphDims = GraphDims {
    attr: 3,
    state: 4,
    action: 2,
    rel_attr: 3,
};

/// A rope of 15 masses hanging from the pinned mass 0 at (300, 300), bent to the right and
/// moving, between two cylinders: the chain graph of `propnet_scenes::rope::relations_of(15,
/// RopeGraph::Chain)`, in its order.
pub fn rope() -> Result<Graph<ROPE_N, ROPE_R>, Error> {
    let mut g: Graph<ROPE_N, ROPE_R> = Graph::new(ROPE_DIMS)?;
    for k in 0..ROPE_M {
        let kf = k as f32;
        let s = [
            300.0 + 0.3 * kf * kf,
            300.0 - 9.5 * kf,
            if k == 0 { 0.0 } else { 2.0 * kf },
            if k == 0 { 0.0 } else { -1.5 * kf },
        ];
        let a = if k == 0 {
            [0.0, 1.0, 5.0]
        } else {
            [1.0, 0.0, 5.0]
        };
        g.add_object(&s, &a, &[0.0; 2])?;
    }
    g.add_object(&[240.0, 200.0, 0.0, 0.0], &[0.0, 1.0, 40.0], &[0.0; 2])?;
    g.add_object(&[390.0, 170.0, 0.0, 0.0], &[0.0, 1.0, 35.0], &[0.0; 2])?;
    let (m, cyl, one, two) = (ROPE_M, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]);
    for i in 0..m {
        g.add_relation(i, m, &cyl)?;
        g.add_relation(i, m + 1, &cyl)?;
    }
    for i in 0..m - 1 {
        g.add_relation(i, i + 1, &one)?;
        g.add_relation(i + 1, i, &one)?;
    }
    for i in 0..m - 2 {
        g.add_relation(i, i + 2, &two)?;
        g.add_relation(i + 2, i, &two)?;
    }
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

/// The rope MPC's settings (those of `propnet_firmware_sim::rope::MpcSettings::mcu`): `iters`
/// Adam iterations of step 40 on the impulses of the two free-end masses, within ±60.
pub fn rope_plan(iters: usize) -> PlanConfig<ROPE_N> {
    let mut controlled = [false; ROPE_N];
    controlled[ROPE_M - 2] = true;
    controlled[ROPE_M - 1] = true;
    PlanConfig {
        iters,
        lr: 40.0,
        controlled,
        lo: [-60.0; MAX_ACTION],
        hi: [60.0; MAX_ACTION],
    }
}
