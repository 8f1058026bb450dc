//! The firmware-shaped rope controller under every fault the simulator injects: each has
//! its defined outcome, and no command is ever non-finite.

use propnet_core::ModelKind;
use propnet_firmware_sim::firmware::{run, Faults, Report};
use propnet_firmware_sim::leak_aligned;
use propnet_firmware_sim::rope::{episode, MpcSettings, EPISODE};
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
    let r = run(flash(), &ep, settings, f, u64::MAX / 4).unwrap();
    assert!(
        !r.emitted_non_finite,
        "{f:?}: a non-finite command was emitted"
    );
    assert!(r.goal_mse.is_finite());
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
    let err = run(flash(), &ep, MpcSettings::default(), &f, 1).unwrap_err();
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
