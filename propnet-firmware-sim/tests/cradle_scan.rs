//! The cradle planner's coarse scan: it moves the angle to the scanned angle of lowest model
//! cost and keeps that cost as the best seen.

use propnet_firmware_sim::firmware::{CRADLE_ROLLOUT, CRADLE_WORKSPACE};
use propnet_tasks::cradle::{self, AnglePlanner};
use propnet_tasks::propnet_core::Model;

#[test]
fn scan_moves_to_the_cheapest_angle() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/cradle-mcu.pnb");
    let blob = propnet_firmware_sim::read_flash(std::path::Path::new(path))
        .unwrap_or_else(|e| panic!("models/cradle-mcu.pnb is shipped: {e}"));
    let mut ws = CRADLE_WORKSPACE.lock().unwrap();
    let mut planner = CRADLE_ROLLOUT.lock().unwrap();
    let target = cradle::true_peak(30.0, cradle::HORIZON) as f32;
    let angles = [20f32, 35.0, 50.0, 65.0].map(f32::to_radians);
    let mut p = AnglePlanner::new(
        Model::from_blob(blob).unwrap(),
        (&mut ws, &mut planner),
        target,
        Default::default(),
        45f32.to_radians(),
        0.1,
    )
    .unwrap();
    // The cost of each angle alone, by the planner's own rollout.
    let mut costs = Vec::new();
    for &a in &angles {
        p.scan(&[a]).unwrap();
        assert_eq!(p.angle(), a);
        costs.push(p.evaluate().unwrap());
    }
    let (k, &cmin) = costs
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .unwrap();
    p.scan(&angles).unwrap();
    assert_eq!(p.angle(), angles[k], "costs {costs:?}");
    assert_eq!(p.best(), (angles[k], cmin));
    // The costs differ: the scan chose between them.
    assert!(costs.iter().any(|&c| c != cmin), "{costs:?}");
}
