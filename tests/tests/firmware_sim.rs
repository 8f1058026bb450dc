//! The firmware-shaped rope and box controllers under every fault the simulator injects: each has
//! its defined outcome, and no command is ever non-finite.

use propnet_core::ModelKind;
use propnet_firmware_sim::firmware::{run, Budget, Faults, Report};
use propnet_firmware_sim::leak_aligned;
use propnet_tasks::rope::{episode, MpcSettings, EPISODE};
use propnet_train::blobio::encode;
use propnet_train::scene::Scene;
use propnet_train::synth::{random_weights, small_spec};

/// A small random rope PropNet in simulated flash.
fn flash() -> &'static [u8] {
    let spec = small_spec(ModelKind::PropNet, Scene::Rope, 2).unwrap();
    let blob = encode(&spec, &random_weights(&spec, 4)).unwrap();
    leak_aligned(blob.bytes())
}

fn go(f: &Faults) -> Report {
    let ep = episode(15, 2019, 0);
    let settings = MpcSettings {
        iters: 2,
        ..Default::default()
    };
    let r = run(
        flash(),
        &ep,
        settings,
        f,
        Budget::Cycles(u64::MAX / 4),
        None,
    )
    .unwrap();
    assert!(
        !r.emitted_non_finite,
        "{f:?}: a non-finite command was emitted"
    );
    assert!(r.metric.is_finite());
    assert_eq!(r.counts.iter().sum::<usize>(), EPISODE);
    r
}

#[test]
fn corrupted_blob_is_refused_at_boot() {
    let f = Faults {
        corrupt_blob: true,
        ..Faults::none()
    };
    let ep = episode(15, 2019, 0);
    let err = run(
        flash(),
        &ep,
        MpcSettings::default(),
        &f,
        Budget::Cycles(1),
        None,
    )
    .unwrap_err();
    assert!(
        format!("{err}").contains("corrupt") || format!("{err}").contains("CRC"),
        "{err}"
    );
}

#[test]
fn ideal_loop_plans_every_tick() {
    let r = go(&Faults::none());
    assert_eq!(r.counts[0], EPISODE, "{r:?}");
    assert_eq!(r.saturated, 0);
}

#[test]
fn every_fault_has_its_outcome() {
    // Dropped: every reading lost -> safe action every tick.
    let r = go(&Faults {
        drop: 1.0,
        ..Faults::none()
    });
    assert_eq!(r.counts[1], EPISODE, "dropped: {r:?}");
    // Latency of one tick: the first tick has no reading yet.
    let r = go(&Faults {
        latency: 1,
        ..Faults::none()
    });
    assert_eq!(
        (r.counts[0], r.counts[1]),
        (EPISODE - 1, 1),
        "latency: {r:?}"
    );
    // Stale: readings repeated -> flagged whenever the sequence number does not advance.
    let r = go(&Faults {
        latency: 1,
        stale: 1.0,
        ..Faults::none()
    });
    assert!(r.counts[2] > EPISODE / 3, "stale: {r:?}");
    // NaN/Inf readings -> safe action, flagged.
    let r = go(&Faults {
        non_finite: 1.0,
        ..Faults::none()
    });
    assert_eq!(r.counts[3], EPISODE, "non-finite: {r:?}");
    // Overruns on the scheduled ticks.
    let r = go(&Faults {
        overrun_ticks: vec![3, 17, 30],
        ..Faults::none()
    });
    assert_eq!(r.counts[5], 3, "overrun: {r:?}");
    assert_eq!(r.counts[0], EPISODE - 3);
    // A tiny actuator range saturates.
    let r = go(&Faults {
        actuator_max: 1e-3,
        ..Faults::none()
    });
    assert!(r.saturated > 0, "saturation: {r:?}");
    // Noise and quantisation: still planned every tick, finite.
    let r = go(&Faults {
        noise: 2.0,
        quant: 0.5,
        ..Faults::none()
    });
    assert_eq!(r.counts[0], EPISODE, "noise: {r:?}");
    // Everything at once.
    go(&Faults::typical());
}

#[test]
fn the_microcontroller_rope_configuration_runs_under_faults_and_a_wrong_horizon_is_refused() {
    // The shipped chain-graph model in its MCU configuration: horizon 3, one iteration.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/rope-mcu.pnb");
    let blob =
        propnet_train::blobio::AlignedBlob::read(&path).expect("models/rope-mcu.pnb is shipped");
    let blob = leak_aligned(blob.bytes());
    let ep = episode(15, 2019, 1);
    for f in [Faults::none(), Faults::typical()] {
        let r = run(
            blob,
            &ep,
            MpcSettings::mcu(),
            &f,
            Budget::Cycles(u64::MAX / 4),
            None,
        )
        .unwrap();
        assert!(!r.emitted_non_finite, "{f:?}");
        assert!(r.metric.is_finite(), "{f:?}: {r:?}");
        assert_eq!(r.counts.iter().sum::<usize>(), EPISODE);
    }
    // Without faults the MCU loop plans every tick and ends nearer the goal than it started.
    let r = run(
        blob,
        &ep,
        MpcSettings::mcu(),
        &Faults::none(),
        Budget::Cycles(u64::MAX / 4),
        None,
    )
    .unwrap();
    assert_eq!(r.counts[0], EPISODE, "{r:?}");
    let start = propnet_tasks::rope::goal_mse(&ep.init.pos, &ep.goal);
    assert!(r.metric < start, "final {} vs start {start}", r.metric);
    // A horizon no static planner has is refused, as is a settings/planner mismatch.
    let bad = MpcSettings {
        horizon: 7,
        ..MpcSettings::mcu()
    };
    let err = run(
        blob,
        &ep,
        bad,
        &Faults::none(),
        Budget::Cycles(u64::MAX / 4),
        None,
    )
    .unwrap_err();
    assert!(format!("{err}").contains("horizon"), "{err}");
}

/// A small random latent model with the box loop's latent width and history, in flash.
fn box_flash() -> &'static [u8] {
    box_flash_seeded(5)
}

/// [`box_flash`] with weights of `seed`.
fn box_flash_seeded(seed: u64) -> &'static [u8] {
    use propnet_core::blob::PropNetShape;
    let base = small_spec(ModelKind::PartialObs, Scene::Box, 2).unwrap();
    let shape = PropNetShape {
        obj_enc: &[12],
        rel_enc: &[12],
        effect: 12,
        predictor: &[12],
    };
    let spec = propnet_core::ModelSpec::partial_obs(
        base.dims,
        base.norm.clone(),
        2,
        1,
        boxes::H as u8,
        boxes::Z as u16,
        &shape,
        &shape,
        &[16],
    )
    .unwrap();
    let blob = encode(&spec, &random_weights(&spec, seed)).unwrap();
    leak_aligned(blob.bytes())
}

use propnet_firmware_sim::firmware::run_box;
use propnet_tasks::boxes;

fn go_box(f: &Faults) -> Report {
    let ep = boxes::episode(2019, 0);
    let settings = boxes::MpcSettings {
        iters: 2,
        ..Default::default()
    };
    let r = run_box(box_flash(), &ep, &settings, f, Budget::Cycles(u64::MAX / 4)).unwrap();
    assert!(
        !r.emitted_non_finite,
        "{f:?}: a non-finite command was emitted"
    );
    assert!(r.metric.is_finite(), "{f:?}: Chamfer {}", r.metric);
    assert_eq!(r.counts.iter().sum::<usize>(), boxes::EPISODE - 1);
    r
}

/// The box loop: a corrupted blob is refused at boot, and every fault has its outcome
/// (safe action = pusher stopped, flagged), never a non-finite command.
#[test]
fn box_loop_faults_have_their_outcomes() {
    let ticks = boxes::EPISODE - 1;
    let ep = boxes::episode(2019, 0);
    let f = Faults {
        corrupt_blob: true,
        ..Faults::none()
    };
    assert!(run_box(
        box_flash(),
        &ep,
        &boxes::MpcSettings::default(),
        &f,
        Budget::Cycles(1)
    )
    .is_err());
    let r = go_box(&Faults::none());
    assert_eq!(r.counts[0], ticks, "ideal: {r:?}");
    let r = go_box(&Faults {
        drop: 1.0,
        ..Faults::none()
    });
    assert_eq!(r.counts[1], ticks, "dropped: {r:?}");
    // The pusher never moved: the pile is where holding still leaves it.
    let hold = boxes::run_episode(&ep, &mut boxes::Constant(0.0)).unwrap();
    assert!(
        (r.metric - hold.chamfer).abs() < 1e-6,
        "{} vs {}",
        r.metric,
        hold.chamfer
    );
    let r = go_box(&Faults {
        non_finite: 1.0,
        ..Faults::none()
    });
    assert_eq!(r.counts[3], ticks, "non-finite: {r:?}");
    let r = go_box(&Faults {
        latency: 1,
        stale: 1.0,
        ..Faults::none()
    });
    assert!(r.counts[2] > ticks / 3, "stale: {r:?}");
    let r = go_box(&Faults {
        overrun_ticks: vec![6, 20],
        ..Faults::none()
    });
    assert_eq!(r.counts[5], 2, "overrun: {r:?}");
    let r = go_box(&Faults {
        actuator_max: 1.0,
        ..Faults::none()
    });
    assert!(r.saturated > 0, "saturation: {r:?}");
    go_box(&Faults::typical_box());
}

/// The cradle loop: planning ticks move the holder, the release comes after the planning
/// budget, a cradle without usable readings is never released, a corrupted blob is refused,
/// and no command is non-finite.
#[test]
fn cradle_loop_faults_have_their_outcomes() {
    use propnet_firmware_sim::firmware::{run_cradle, CradleEpisode};
    let spec = small_spec(ModelKind::PropNet, Scene::Cradle, 2).unwrap();
    let flash = leak_aligned(encode(&spec, &random_weights(&spec, 6)).unwrap().bytes());
    let ep = CradleEpisode {
        target: -50.0,
        start_deg: 45.0,
        lr: 0.1,
        release_after: 3,
        ticks: 8,
    };
    let go = |f: &Faults| {
        let (r, run) =
            run_cradle(flash, &ep, f, Budget::Cycles(u64::MAX / 4), false, None).unwrap();
        assert!(
            !r.emitted_non_finite,
            "{f:?}: a non-finite command was emitted"
        );
        (r, run)
    };
    let (r, run) = go(&Faults::none());
    // Three planning ticks, then the release tick.
    assert_eq!(r.counts[0], 4, "ideal: {r:?}");
    let deg = run.released_deg.expect("released");
    assert!((0.0..=90.0).contains(&deg));
    assert!(r.metric.is_finite() && run.peak.is_finite());
    let (r, run) = go(&Faults {
        drop: 1.0,
        ..Faults::none()
    });
    assert_eq!(r.counts[1], 8, "dropped: {r:?}");
    assert!(run.released_deg.is_none(), "released without readings");
    assert!(r.metric.is_infinite());
    let (r, _) = go(&Faults {
        non_finite: 1.0,
        ..Faults::none()
    });
    assert_eq!(r.counts[3], 8, "non-finite: {r:?}");
    let (r, run) = go(&Faults {
        overrun_ticks: vec![1],
        ..Faults::none()
    });
    assert_eq!(r.counts[5], 1, "overrun: {r:?}");
    assert!(run.released_deg.is_some());
    let (r, _) = go(&Faults {
        actuator_max: 10.0,
        ..Faults::none()
    });
    assert!(r.saturated > 0, "saturation: {r:?}");
    go(&Faults::typical_cradle());
    let f = Faults {
        corrupt_blob: true,
        ..Faults::none()
    };
    assert!(run_cradle(flash, &ep, &f, Budget::Cycles(1), false, None).is_err());
    // The firmware in the loop runs the microcontroller configuration only.
    let fw = std::path::Path::new("no-such.elf");
    assert!(run_cradle(
        flash,
        &ep,
        &Faults::none(),
        Budget::Cycles(1),
        false,
        Some(fw)
    )
    .is_err());
}

#[test]
fn the_fault_pattern_does_not_depend_on_the_model() {
    // Two models push the pile differently, so the camera sees different numbers of boxes
    // (and so draws different amounts of sensor noise); the faults of a seed stay the same.
    let ep = boxes::episode(2019, 0);
    let settings = boxes::MpcSettings {
        iters: 2,
        ..Default::default()
    };
    let f = Faults {
        drop: 0.2,
        stale: 0.2,
        non_finite: 0.2,
        ..Faults::typical_box()
    };
    let a = run_box(
        box_flash_seeded(5),
        &ep,
        &settings,
        &f,
        Budget::Cycles(u64::MAX / 4),
    )
    .unwrap();
    let b = run_box(
        box_flash_seeded(6),
        &ep,
        &settings,
        &f,
        Budget::Cycles(u64::MAX / 4),
    )
    .unwrap();
    assert_ne!(a.metric, b.metric, "the two models should act differently");
    // dropped, stale, NaN/Inf, overrun
    for k in [1, 2, 3, 5] {
        assert_eq!(
            a.counts[k], b.counts[k],
            "counts {:?} vs {:?}",
            a.counts, b.counts
        );
    }
    assert!(
        a.counts[1] + a.counts[2] + a.counts[3] > 0,
        "{:?}",
        a.counts
    );
}
