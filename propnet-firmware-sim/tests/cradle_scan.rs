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

/// `models/cradle-mcu.pnb`'s 1000-step rollout from this angle diverges (the core refuses a
/// non-finite output); its neighbours' do not.
const DIVERGING_DEG: f32 = 24.8;

fn planner_at<'w>(
    start_deg: f32,
    mem: propnet_tasks::cradle::Memory<'w>,
) -> AnglePlanner<'static, 'w> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/cradle-mcu.pnb");
    let blob = propnet_firmware_sim::read_flash(std::path::Path::new(path))
        .unwrap_or_else(|e| panic!("models/cradle-mcu.pnb is shipped: {e}"));
    let target = cradle::true_peak(30.0, cradle::HORIZON) as f32;
    AnglePlanner::new(
        Model::from_blob(blob).unwrap(),
        mem,
        target,
        Default::default(),
        start_deg.to_radians(),
        0.1,
    )
    .unwrap()
}

#[test]
fn a_diverging_rollout_is_skipped_by_the_scan_and_backed_off_from_by_adam() {
    let mut ws = CRADLE_WORKSPACE.lock().unwrap();
    let mut planner = CRADLE_ROLLOUT.lock().unwrap();
    let bad = DIVERGING_DEG.to_radians();
    let mut p = planner_at(DIVERGING_DEG, (&mut ws, &mut planner));
    let e = p.evaluate().unwrap_err();
    assert!(cradle::is_divergence(&e), "{e:?}");
    // No angle known yet: half the learning rate towards 45 degrees.
    let e = p.iterate().unwrap_err();
    assert!(cradle::is_divergence(&e), "{e:?}");
    assert_eq!(p.angle(), bad + 0.05);
    assert!(!p.best().1.is_finite());
    // The scan skips the diverging angle and moves to the other.
    let good = 30f32.to_radians();
    assert_eq!(p.scan(&[bad, good]).unwrap(), 1);
    assert_eq!(p.angle(), good);
    let (at, cost) = p.best();
    assert_eq!(at, good);
    assert!(cost.is_finite());
    // A scan of nothing but the diverging angle leaves the planner where it is.
    assert_eq!(p.scan(&[bad]).unwrap(), 1);
    assert_eq!(p.angle(), good);
    assert_eq!(p.best(), (at, cost));
}

#[test]
fn the_policy_releases_once_it_has_backed_off_from_a_diverging_angle() {
    use propnet_tasks::propnet_core::graph::MAX_STATE;
    use propnet_tasks::tick::{Policy, Reading, ROWS};
    let mut ws = CRADLE_WORKSPACE.lock().unwrap();
    let mut planner = CRADLE_ROLLOUT.lock().unwrap();
    let reading = Reading {
        seq: 0,
        rows: [[0.0; MAX_STATE]; ROWS],
        n: cradle::N,
    };
    // Release at the first tick: no usable rollout, so it keeps holding.
    let mut pol = cradle::CradlePolicy::new(planner_at(DIVERGING_DEG, (&mut ws, &mut planner)), 0);
    assert!(pol.act(0, &reading).is_err());
    drop(pol);
    // One planning tick (which fails and backs off), then the release at the angle reached.
    let mut pol = cradle::CradlePolicy::new(planner_at(DIVERGING_DEG, (&mut ws, &mut planner)), 1);
    assert!(pol.act(0, &reading).is_err());
    let cmd = pol.act(1, &reading).unwrap();
    assert!(cmd.release);
    assert_eq!(
        cmd.hold_deg,
        (DIVERGING_DEG.to_radians() + 0.05).to_degrees()
    );
}
