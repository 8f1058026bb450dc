//! Parity with the published PropNet checkpoints: the core, loaded from blobs made by
//! `import-authors`, against the authors' own outputs on their ten validation rollouts.

use propnet_tests::require_reference;
use propnet_train::blobio::AlignedBlob;
use propnet_train::import::import_authors;
use propnet_train::reference::{check, Report, PARITY_TOL};
use propnet_train::scene::Scene;

fn run(scene: Scene) -> Option<Report> {
    let root = require_reference(&format!("reference parity ({})", scene.name()))?;
    let a = root.join("authors");
    let n = scene.name();
    let blob = import_authors(
        scene,
        &a.join(format!("{n}_weights.safetensors")),
        &a.join(format!("{n}_stat.safetensors")),
    )
    .expect("import");
    // Round-trip through bytes as a file would.
    let blob = AlignedBlob::from_bytes(blob.bytes());
    let model = blob.model().expect("blob loads");
    let report = check(&model, scene, &a, None, false).expect("check runs");
    eprint!("{}", report.table());
    assert_eq!(
        report.rollouts.len(),
        10,
        "expected ten validation rollouts"
    );
    Some(report)
}

/// Every flagged step (|diff| > 1e-4) must be one where the network itself moves by more
/// than the difference under a 1-ulp change of its input states, and stay below 1e-3.
fn assert_parity(report: &Report) {
    for r in &report.rollouts {
        let w = r.onestep;
        if w.max_abs_diff <= PARITY_TOL {
            continue;
        }
        for f in &r.flagged {
            assert!(
                f.diff <= f.sensitivity && f.diff <= 1e-3,
                "rollout {} t {}: |diff| {:e} > {PARITY_TOL:e} at a well-conditioned input (1-ulp sensitivity {:e}); \
                 worst at object {}: ours {} reference {}",
                r.index, f.t, f.diff, f.sensitivity, w.object, w.ours, w.theirs
            );
        }
        eprintln!(
            "!! rollout {}: max |diff| {:e} exceeds {PARITY_TOL:e} only at ill-conditioned steps {:?}",
            r.index,
            w.max_abs_diff,
            r.flagged.iter().map(|f| (f.t, f.diff, f.sensitivity)).collect::<Vec<_>>()
        );
    }
}

fn assert_mse(report: &Report, authors: f64) {
    let m = report
        .rollout_mse_mean()
        .expect("dynamics scene has rollout MSE");
    assert!(
        (m - authors).abs() <= 0.1 * authors,
        "rollout MSE mean {m} not within 10% of the authors' {authors}"
    );
}

#[test]
fn cradle_matches_published_checkpoint() {
    let Some(r) = run(Scene::Cradle) else { return };
    assert!(
        r.onestep_max_abs_diff() <= PARITY_TOL,
        "cradle one-step max |diff| {:e} > {PARITY_TOL:e}: {:?}",
        r.onestep_max_abs_diff(),
        r.worst()
    );
    assert_mse(&r, 2.61);
}

#[test]
fn rope_matches_published_checkpoint() {
    let Some(r) = run(Scene::Rope) else { return };
    assert_parity(&r);
    assert_mse(&r, 58.6);
}

#[test]
fn box_matches_published_checkpoint() {
    let Some(r) = run(Scene::Box) else { return };
    for rr in &r.rollouts {
        assert_eq!(rr.parts.len(), 4);
        for (name, w) in &rr.parts {
            assert!(
                w.max_abs_diff <= PARITY_TOL,
                "box rollout {} {name}: max |diff| {:e} at t {} row {}: ours {} reference {}",
                rr.index,
                w.max_abs_diff,
                w.t,
                w.object,
                w.ours,
                w.theirs
            );
        }
    }
}
