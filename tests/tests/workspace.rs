//! Workspace sizes at the published capacities: printed (run with `--nocapture`), and
//! checked to fit the published models.

use propnet_core::{Engine, ModelKind, Workspace};
use propnet_train::blobio::encode;
use propnet_train::run::{self, boxed_workspace};
use propnet_train::scene::{Scene, BOX_N, BOX_R, CRADLE_N, CRADLE_R, ROPE_N, ROPE_R};
use propnet_train::synth::{core_dims, published_spec, random_weights, unit_norm};

#[test]
fn published_models_fit_their_workspaces() {
    let rows = [
        (ModelKind::PropNet, Scene::Cradle, CRADLE_N, CRADLE_R),
        (ModelKind::PropNet, Scene::Rope, 17, 309),
        (ModelKind::PropNet, Scene::Rope, ROPE_N, ROPE_R),
        (ModelKind::PartialObs, Scene::Box, BOX_N, BOX_R),
    ];
    println!("| model | objects | relations | arena needed (bytes) | multiply-adds/step |");
    for (kind, scene, n, r) in rows {
        let spec = published_spec(kind, scene, 3, unit_norm(core_dims(scene))).unwrap();
        let blob = encode(&spec, &random_weights(&spec, 1)).unwrap();
        let m = blob.model().unwrap();
        let have = match scene {
            Scene::Cradle => run::CRADLE_F,
            Scene::Rope => run::ROPE_F,
            Scene::Box => run::BOX_F,
        };
        assert!(
            m.arena_floats(n, r) <= have,
            "{} needs {} floats, the host workspace has {have}",
            scene.name(),
            m.arena_floats(n, r)
        );
        println!(
            "| {} {:?} | {n} | {r} | {} | {} |",
            scene.name(),
            kind,
            m.arena_bytes(n, r),
            m.multiply_adds(n, r)
        );
    }
    println!(
        "workspace types: cradle Workspace<{CRADLE_N}, {CRADLE_R}, {}> = {} bytes; rope Workspace<{ROPE_N}, {ROPE_R}, {}> = {} bytes; box Workspace<{BOX_N}, {BOX_R}, {}> = {} bytes",
        run::CRADLE_F,
        run::CradleWorkspace::BYTES,
        run::ROPE_F,
        run::RopeWorkspace::BYTES,
        run::BOX_F,
        run::BoxWorkspace::BYTES
    );
    // Binding succeeds at the capacities the host uses, and a too-small one is refused
    // with the numbers.
    let spec = published_spec(
        ModelKind::PropNet,
        Scene::Cradle,
        3,
        unit_norm(core_dims(Scene::Cradle)),
    )
    .unwrap();
    let blob = encode(&spec, &random_weights(&spec, 1)).unwrap();
    let m = blob.model().unwrap();
    let mut ws = boxed_workspace::<CRADLE_N, CRADLE_R, { run::CRADLE_F }>();
    assert!(Engine::new(m.clone(), &mut ws).is_ok());
    let mut small = Box::new(Workspace::<CRADLE_N, CRADLE_R, 1000>::new());
    let err = Engine::new(m.clone(), &mut small).err().expect("too small");
    assert_eq!(
        err,
        propnet_core::Error::WorkspaceTooSmall {
            need_bytes: m.arena_bytes(CRADLE_N, CRADLE_R),
            have_bytes: 4000
        }
    );
    println!("too small: {err}");
}

/// Every run checkpoint in `runs/` (committed so that another machine can resume it) names
/// files that are there and load: a commit that drops an epoch's files while keeping the
/// `state.json` that names them fails here.
#[test]
fn committed_run_checkpoints_can_be_resumed() {
    let runs = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../runs");
    let Ok(entries) = std::fs::read_dir(&runs) else {
        return;
    };
    let mut checked = 0;
    for run in entries.flatten() {
        let Ok(files) = std::fs::read_dir(run.path()) else {
            continue;
        };
        for ckpt in files.flatten() {
            let dir = ckpt.path();
            if dir.extension().is_some_and(|e| e == "ckpt") && dir.join("state.json").is_file() {
                let st = propnet_train::train::check_checkpoint(&dir)
                    .unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
                println!("{}: epoch {}", dir.display(), st.epoch);
                checked += 1;
            }
        }
    }
    println!("{checked} run checkpoints checked");
}

/// The check above refuses a checkpoint whose `state.json` names files that are gone, and
/// accepts it once they are there.
#[test]
fn a_checkpoint_missing_its_files_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let st = propnet_train::train::TrainState {
        epoch: 3,
        weights_file: Some("last-e3.pnb".into()),
        optim_file: Some("optim-e3.bpk".into()),
        ..Default::default()
    };
    std::fs::write(
        dir.path().join("state.json"),
        serde_json::to_string(&st).unwrap(),
    )
    .unwrap();
    let err = propnet_train::train::check_checkpoint(dir.path()).unwrap_err();
    assert!(err.to_string().contains("last-e3.pnb"), "{err}");
    let spec = propnet_train::synth::published_spec(
        propnet_core::ModelKind::PropNet,
        Scene::Cradle,
        1,
        propnet_train::synth::unit_norm(core_dims(Scene::Cradle)),
    )
    .unwrap();
    let blob = encode(&spec, &random_weights(&spec, 1)).unwrap();
    std::fs::write(dir.path().join("last-e3.pnb"), blob.bytes()).unwrap();
    let err = propnet_train::train::check_checkpoint(dir.path()).unwrap_err();
    assert!(err.to_string().contains("optim-e3.bpk"), "{err}");
    std::fs::write(dir.path().join("optim-e3.bpk"), b"adam").unwrap();
    assert_eq!(
        propnet_train::train::check_checkpoint(dir.path())
            .unwrap()
            .epoch,
        3
    );
}
