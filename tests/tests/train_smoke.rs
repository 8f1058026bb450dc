//! CI smoke test of the training loop: a tiny PropNet on a small generated cradle dataset
//! (no external data) trains, its loss falls, it exports a loadable blob, and `--resume`
//! continues from the checkpoint.

use propnet_train::dataset::{generate_cradle, write_safetensors};
use propnet_train::scene::{RopeGraph, Scene};
use propnet_train::train::{train, Arch, Loss, Size, TrainConfig};

/// A scratch directory, removed when dropped (also when a test fails), holding one dataset.
struct Scratch(std::path::PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}

impl std::ops::Deref for Scratch {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

/// A fresh scratch directory `<tmp>/<name>-<pid>` with `tensors` written to `file` in it:
/// the directory and the dataset's path.
fn scratch(
    name: &str,
    file: &str,
    tensors: Vec<propnet_train::dataset::OutTensor>,
) -> (Scratch, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let data = dir.join(file);
    write_safetensors(&data, &tensors).unwrap();
    (Scratch(dir), data)
}

/// A tiny PropNet run on `data` (the fields the tests below change are set by each).
fn tiny(scene: Scene, data: &std::path::Path) -> TrainConfig {
    TrainConfig {
        scene,
        model: Arch::Propnet,
        steps: 2,
        size: Size::Tiny,
        data: vec![data.to_path_buf()],
        valid: None,
        valid_frac: 0.2,
        valid_rollouts: 2,
        epochs: 3,
        iters: 60,
        batch: 8,
        lr: 3e-3,
        patience: 3,
        stop_patience: 100,
        noise: 0.0,
        focus: 0.25,
        event_dv: 50.0,
        loss: Loss::L1,
        seed: 3,
        unroll: 2,
        init: None,
        forward_weight: 1.0,
        metric_weight: 0.0,
        metric_log: false,
        pair_group: 1,
        roller_hidden: Vec::new(),
        roller_identity: false,
        rope_graph: RopeGraph::Full,
        average: 0.0,
    }
}

#[test]
fn tiny_training_run_learns_and_resumes() {
    let (dir, data) = scratch(
        "propnet-smoke",
        "cradle.safetensors",
        generate_cradle(10, 5, false).unwrap(),
    );
    let out = dir.join("tiny.pnb");
    let cfg = tiny(Scene::Cradle, &data);
    let st = train(cfg.clone(), &out, false, false).unwrap();
    assert_eq!(st.epoch, 3);
    let (first, last) = (st.history[0].1, st.history[2].1);
    assert!(
        last < first * 0.9,
        "training loss did not fall: {first} -> {last}"
    );
    let blob = propnet_train::blobio::AlignedBlob::read(&out).unwrap();
    blob.model().expect("exported blob loads");
    let st2 = train(TrainConfig { epochs: 4, ..cfg }, &out, true, false).unwrap();
    assert_eq!(st2.epoch, 4, "resume continues from epoch 3");
    assert_eq!(st2.history.len(), 4);
}

/// The box latent model: a tiny encoder/decoder/roller on a few generated box rollouts
/// trains (its loss falls), exports a blob the core encodes, decodes and rolls with, and
/// resumes.
#[test]
fn tiny_box_latent_training_learns_and_resumes() {
    use propnet_train::dataset::generate_box;
    let (dir, data) = scratch(
        "propnet-smoke-box",
        "box.safetensors",
        generate_box(4, 11, 1, 0, false).unwrap(),
    );
    let out = dir.join("tiny-box.pnb");
    let cfg = TrainConfig {
        valid_frac: 0.25,
        valid_rollouts: 1,
        iters: 40,
        batch: 4,
        focus: 0.0,
        unroll: 1,
        ..tiny(Scene::Box, &data)
    };
    let st = train(cfg.clone(), &out, false, false).unwrap();
    assert_eq!(st.epoch, 3);
    let (first, last) = (st.history[0].1, st.history[2].1);
    assert!(
        last < first * 0.9,
        "training loss did not fall: {first} -> {last}"
    );
    let blob = propnet_train::blobio::AlignedBlob::read(&out).unwrap();
    let model = blob.model().expect("exported blob loads");
    assert_eq!(model.kind(), propnet_core::ModelKind::PartialObs);
    assert_eq!(model.spec().history, 5);
    let st2 = train(TrainConfig { epochs: 4, ..cfg }, &out, true, false).unwrap();
    assert_eq!(st2.epoch, 4, "resume continues from epoch 3");
}

/// A scratch directory with 6 generated box rollouts of `seed`, a one-step box config on
/// them, and `base.pnb` trained by it (the init of the roller fine-tunings below).
fn box_base(name: &str, seed: u64) -> (Scratch, TrainConfig, std::path::PathBuf) {
    use propnet_train::dataset::generate_box;
    let (dir, data) = scratch(
        name,
        "box.safetensors",
        generate_box(6, seed, 1, 0, false).unwrap(),
    );
    let base = dir.join("base.pnb");
    let cfg = TrainConfig {
        valid_frac: 0.2,
        valid_rollouts: 1,
        epochs: 1,
        iters: 20,
        batch: 4,
        focus: 0.0,
        unroll: 1,
        ..tiny(Scene::Box, &data)
    };
    train(cfg.clone(), &base, false, false).unwrap();
    (dir, cfg, base)
}

/// Asserts that the blobs `a` and `b` encode a two-box pile to the same latent, bit for bit,
/// and returns their rollers' predictions from a window of that latent.
fn same_encoder_rolls(a: &std::path::Path, b: &std::path::Path) -> (Vec<f32>, Vec<f32>) {
    use propnet_core::Engine;
    use propnet_train::run::{boxed_workspace, BOX_F};
    use propnet_train::scene::{BOX_N, BOX_R};
    let (a, b) = (
        propnet_train::blobio::AlignedBlob::read(a).unwrap(),
        propnet_train::blobio::AlignedBlob::read(b).unwrap(),
    );
    let pile = [
        [400.0, 25.0, 0.0, 0.0, 0.0, 0.0],
        [430.0, 25.0, 0.1, 1.0, 0.0, 0.0],
    ];
    let g = propnet_tasks::boxes::graph(&pile).unwrap();
    let (mut wa, mut wb) = (
        boxed_workspace::<BOX_N, BOX_R, BOX_F>(),
        boxed_workspace::<BOX_N, BOX_R, BOX_F>(),
    );
    let (mut ea, mut eb) = (
        Engine::new(a.model().unwrap(), &mut wa).unwrap(),
        Engine::new(b.model().unwrap(), &mut wb).unwrap(),
    );
    let za = ea.encode(&g).unwrap().latent.to_vec();
    let zb = eb.encode(&g).unwrap().latent.to_vec();
    assert_eq!(za, zb, "the encoder changed");
    let hist: Vec<f32> = (0..5).flat_map(|_| za.iter().copied()).collect();
    let acts: Vec<f32> = (0..5)
        .flat_map(|k| [480.0 - 5.0 * k as f32, -250.0])
        .collect();
    (
        ea.roll(&hist, &acts).unwrap().to_vec(),
        eb.roll(&hist, &acts).unwrap().to_vec(),
    )
}

/// The roller fine-tuning (`--unroll k` on a box model with `--init`): its open-loop loss
/// falls, the encoder is the init's to the bit (the same latents), and the roller is not.
#[test]
fn box_roller_fine_tuning_trains_only_the_roller() {
    let (dir, cfg, base) = box_base("propnet-smoke-roller", 13);
    let tuned = dir.join("tuned.pnb");
    let st = train(
        TrainConfig {
            epochs: 3,
            iters: 40,
            batch: 8,
            unroll: 12,
            init: Some(base.clone()),
            ..cfg
        },
        &tuned,
        false,
        false,
    )
    .unwrap();
    let (first, last) = (st.history[0].1, st.history[2].1);
    assert!(
        last < first * 0.9,
        "open-loop loss did not fall: {first} -> {last}"
    );
    let (ra, rb) = same_encoder_rolls(&base, &tuned);
    assert_ne!(ra, rb, "the roller did not change");
}

/// A roller of another shape (`--roller-hidden` with `--init` and `--unroll`): the init
/// blob's encoder to the bit, the new roller's layers, an open-loop loss that falls; without
/// `--unroll` such an init is refused.
#[test]
fn box_roller_of_another_shape_keeps_the_init_encoder() {
    let (dir, cfg, base) = box_base("propnet-smoke-roller-shape", 17);
    let wide = TrainConfig {
        epochs: 3,
        iters: 40,
        batch: 8,
        unroll: 8,
        init: Some(base.clone()),
        roller_hidden: vec![12, 10],
        ..cfg.clone()
    };
    let refused = train(
        TrainConfig {
            unroll: 1,
            ..wide.clone()
        },
        &dir.join("refused.pnb"),
        false,
        false,
    );
    assert!(
        refused.is_err(),
        "a one-step run changed the roller's shape"
    );
    let tuned = dir.join("tuned.pnb");
    let st = train(wide, &tuned, false, false).unwrap();
    let (first, last) = (st.history[0].1, st.history[2].1);
    assert!(
        last < first * 0.9,
        "open-loop loss did not fall: {first} -> {last}"
    );
    let widths = |p: &std::path::Path| {
        let blob = propnet_train::blobio::AlignedBlob::read(p).unwrap();
        let m = blob.model().unwrap();
        let (start, n) = m.spec().mlp_range(10);
        let w = m.spec().layers[start..start + n]
            .iter()
            .map(|l| (l.n_in, l.n_out))
            .collect::<Vec<_>>();
        (w, m.spec().latent_width() as u16)
    };
    let (wa, z) = widths(&base);
    let n_in = wa[0].0;
    assert_eq!(widths(&tuned).0, [(n_in, 12), (12, 10), (10, z)]);
    let (_, rb) = same_encoder_rolls(&base, &tuned);
    assert_eq!(
        rb.len(),
        usize::from(z),
        "the roller's output is not a latent"
    );
    // Without --roller-hidden, fine-tuning keeps the init blob's roller (its shape too);
    // --roller-identity asks for a fresh roller, so it is refused there.
    let again = TrainConfig {
        epochs: 1,
        iters: 10,
        batch: 8,
        unroll: 8,
        init: Some(tuned.clone()),
        ..cfg
    };
    assert!(train(
        TrainConfig {
            roller_identity: true,
            ..again.clone()
        },
        &dir.join("refused2.pnb"),
        false,
        false
    )
    .is_err());
    let kept = dir.join("kept.pnb");
    train(again, &kept, false, false).unwrap();
    assert_eq!(widths(&kept).0, [(n_in, 12), (12, 10), (10, z)]);
}

/// Grouped box rollouts share their pile and push it each its own way.
#[test]
fn grouped_box_rollouts_share_the_pile_and_not_the_pushes() {
    use propnet_tasks::BoxParams;
    use propnet_train::dataset::box_rollout;
    let p = BoxParams::default();
    let (s0, a0, _) = box_rollout(p, 21, 4, 30, 4, 0);
    let (s1, a1, _) = box_rollout(p, 21, 5, 30, 4, 0);
    let (s2, _, _) = box_rollout(p, 21, 8, 30, 4, 0);
    let first = 6 * p.boxes;
    assert_eq!(s0[..first], s1[..first], "one group, one pile");
    assert_ne!(s0[..first], s2[..first], "another group, another pile");
    assert_ne!(a0, a1, "the pushes differ");
    // Ungrouped rollouts are the stream of `box_train`'s generator: pile and pushes.
    assert_eq!(
        box_rollout(p, 21, 4, 30, 1, 0),
        box_rollout(p, 21, 4, 30, 0, 0)
    );
    assert_ne!(box_rollout(p, 21, 4, 30, 1, 0).0, s0);
}

/// Box rollouts with held velocities keep each velocity over segments of 1 to 2N steps,
/// within the scene's range, on the pile the rollout has without them.
#[test]
fn held_box_pushes_are_piecewise_constant() {
    use propnet_tasks::BoxParams;
    use propnet_train::dataset::box_rollout;
    let p = BoxParams::default();
    let (steps, hold) = (100, 5);
    let (s, a, _) = box_rollout(p, 21, 4, steps, 1, hold);
    let (s_free, a_free, _) = box_rollout(p, 21, 4, steps, 1, 0);
    let first = 6 * p.boxes;
    assert_eq!(s[..first], s_free[..first], "the same pile");
    assert_ne!(a, a_free, "other pushes");
    let v: Vec<f32> = a.chunks(2).map(|r| r[1]).collect();
    assert_eq!(v[0], 0.0);
    assert!(v[1..].iter().all(|x| (p.xdot[0]..=p.xdot[1]).contains(x)));
    // Runs of one velocity (the last one may be cut by the rollout's end).
    let mut runs = vec![1usize];
    for k in 2..steps {
        if v[k] == v[k - 1] {
            *runs.last_mut().unwrap() += 1;
        } else {
            runs.push(1);
        }
    }
    assert!(runs.len() > 1 && runs.len() < steps / 2, "{runs:?}");
    assert!(runs.iter().all(|&r| r <= 2 * hold), "{runs:?}");
}

/// `--resume` continues a run exactly: two epochs, then two more resumed from the
/// checkpoint, end with the weights of four epochs run straight (Adam's moments and the
/// sample stream are restored, not started afresh).
#[test]
fn a_resumed_run_ends_where_an_uninterrupted_one_does() {
    let (dir, data) = scratch(
        "propnet-resume",
        "cradle.safetensors",
        generate_cradle(8, 7, false).unwrap(),
    );
    let cfg = TrainConfig {
        valid_frac: 0.25,
        valid_rollouts: 1,
        epochs: 4,
        iters: 30,
        batch: 4,
        patience: 1,
        noise: 0.01,
        seed: 5,
        unroll: 1,
        ..tiny(Scene::Cradle, &data)
    };
    let weights = |out: &std::path::Path| {
        let ckpt = propnet_train::train::ckpt_dir(out).join("last.pnb");
        let blob = propnet_train::blobio::AlignedBlob::read(&ckpt).unwrap();
        propnet_core::blob::parse(blob.bytes())
            .unwrap()
            .weights
            .to_vec()
    };
    let straight = dir.join("straight.pnb");
    let st = train(cfg.clone(), &straight, false, false).unwrap();
    let resumed = dir.join("resumed.pnb");
    train(
        TrainConfig {
            epochs: 2,
            ..cfg.clone()
        },
        &resumed,
        false,
        false,
    )
    .unwrap();
    let st2 = train(cfg, &resumed, true, false).unwrap();
    assert_eq!(st2.epoch, 4);
    let (a, b) = (weights(&straight), weights(&resumed));
    assert_eq!(a.len(), b.len());
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max);
    assert!(
        worst <= 1e-6,
        "resumed weights differ from the uninterrupted run's by {worst}"
    );
    assert_eq!(st.lr, st2.lr, "the learning-rate schedule resumes too");
}

/// `--resume` where there is no checkpoint (a wrong `--out`, or a checkpoint directory
/// copied under another name) is refused before anything is written, instead of starting a
/// fresh run in its place.
#[test]
fn resume_without_a_checkpoint_is_an_error() {
    let (dir, data) = scratch(
        "propnet-noresume",
        "cradle.safetensors",
        generate_cradle(4, 9, false).unwrap(),
    );
    let out = dir.join("never-trained.pnb");
    let err = train(tiny(Scene::Cradle, &data), &out, true, false)
        .expect_err("--resume without a checkpoint must fail");
    let msg = err.to_string();
    assert!(msg.contains("no checkpoint"), "unexpected error: {msg}");
    assert!(!out.exists(), "no blob is written");
    assert!(
        !propnet_train::train::ckpt_dir(&out).exists(),
        "no checkpoint directory is made"
    );
}

/// A rope model records the graph it was trained on; fine-tuning it on another graph is
/// refused (`--init`), on the same graph accepted. `eval` reports each rollout's MSE.
#[test]
fn a_trained_rope_blob_records_its_graph() {
    use propnet_core::blob::Relations;
    use propnet_train::dataset::generate_rope;
    let (dir, data) = scratch(
        "propnet-graph",
        "rope.safetensors",
        generate_rope(3, 9, 15, None, false).unwrap(),
    );
    let cfg = TrainConfig {
        valid_frac: 0.34,
        valid_rollouts: 1,
        epochs: 1,
        iters: 4,
        batch: 2,
        focus: 0.0,
        unroll: 1,
        rope_graph: RopeGraph::Chain,
        ..tiny(Scene::Rope, &data)
    };
    let chain = dir.join("chain.pnb");
    train(cfg.clone(), &chain, false, false).unwrap();
    let blob = propnet_train::blobio::AlignedBlob::read(&chain).unwrap();
    assert_eq!(blob.model().unwrap().spec().relations, Relations::Chain);
    // `propnet eval --json` gives each rollout's MSE, and the mean and median of those.
    let report =
        propnet_train::eval::eval(&blob.model().unwrap(), &data, 0, None, None, false).unwrap();
    let json = report.json();
    let each: Vec<f64> = json["mse"]
        .as_array()
        .expect("`mse` lists each rollout's MSE")
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(each.len(), 3);
    assert_eq!(json["rollouts"], 3);
    assert_eq!(
        json["mse_mean"].as_f64().unwrap(),
        each.iter().sum::<f64>() / 3.0
    );
    let mut sorted = each.clone();
    sorted.sort_by(f64::total_cmp);
    assert_eq!(json["mse_median"].as_f64().unwrap(), sorted[1]);
    let refused = train(
        TrainConfig {
            init: Some(chain.clone()),
            rope_graph: RopeGraph::Full,
            average: 0.0,
            ..cfg.clone()
        },
        &dir.join("full.pnb"),
        false,
        false,
    )
    .expect_err("a chain model fine-tuned on the full graph is refused");
    assert!(
        refused.to_string().contains("--rope-graph chain"),
        "{refused}"
    );
    train(
        TrainConfig {
            init: Some(chain.clone()),
            ..cfg
        },
        &dir.join("chain2.pnb"),
        false,
        false,
    )
    .unwrap();
}

/// `propnet select` scores each blob by the mean over all its sets' rollouts together,
/// agrees with `eval` on each set, ranks the blobs by that score, and checks the sets'
/// ranges and the blobs before it scores anything.
#[test]
fn select_pools_the_sets_and_checks_them_first() {
    use propnet_core::ModelKind;
    use propnet_train::blobio::{encode, write_atomic, AlignedBlob};
    use propnet_train::dataset::generate_rope;
    use propnet_train::scene::Scene;
    use propnet_train::select::{select, EvalSet};
    use propnet_train::synth::{random_weights, small_spec};
    let (dir, data) = scratch(
        "propnet-select",
        "rope.safetensors",
        generate_rope(3, 11, 15, None, false).unwrap(),
    );
    let spec = small_spec(ModelKind::PropNet, Scene::Rope, 2).unwrap();
    let blobs: Vec<_> = [1u64, 2]
        .iter()
        .map(|&seed| {
            let p = dir.join(format!("rand{seed}.pnb"));
            let b = encode(&spec, &random_weights(&spec, seed)).unwrap();
            write_atomic(&p, b.bytes()).unwrap();
            p
        })
        .collect();
    let sets: Vec<EvalSet> = [
        format!("{}:0:2", data.display()),
        format!("{}:2", data.display()),
    ]
    .iter()
    .map(|s| s.parse().unwrap())
    .collect();
    let mut seen = Vec::new();
    let sel = select(&blobs, &sets, None, None, false, |c| {
        seen.push(c.blob.clone());
        Ok(())
    })
    .unwrap();
    assert_eq!(
        seen, blobs,
        "each candidate is reported as it is scored, in order"
    );
    for c in &sel.candidates {
        let m = AlignedBlob::read(&c.blob).unwrap();
        let all =
            propnet_train::eval::eval(&m.model().unwrap(), &data, 0, None, None, false).unwrap();
        assert_eq!(c.sets[0].rollouts, 2);
        assert_eq!(c.sets[1].rollouts, 1);
        assert_eq!(c.sets[1].mean, all.mse[2], "set 1 is rollout 2 alone");
        let pooled = all.mse.iter().sum::<f64>() / 3.0;
        assert!(
            (c.pooled() - pooled).abs() <= 1e-9 * pooled.abs().max(1.0),
            "pooled {} is not the mean over the 3 rollouts, {pooled}",
            c.pooled()
        );
    }
    let ranked = sel.ranked();
    assert!(ranked[0].pooled() <= ranked[1].pooled());
    assert_eq!(
        sel.winner().map(|c| c.blob.clone()),
        Some(ranked[0].blob.clone())
    );
    let beat = ranked[0].pooled();
    let sel = propnet_train::select::Selection {
        beat: Some(beat),
        ..sel
    };
    assert!(
        sel.winner().is_none(),
        "a tie with the incumbent does not replace it"
    );
    // A range past the file's end, a missing blob and a missing file are refused before
    // any candidate is scored.
    let past: EvalSet = format!("{}:2:2", data.display()).parse().unwrap();
    let huge: EvalSet = format!("{}:1:{}", data.display(), usize::MAX)
        .parse()
        .unwrap();
    let mut missing = blobs.clone();
    missing.push(dir.join("nothere.pnb"));
    let no_file: EvalSet = format!("{}", dir.join("nothere.safetensors").display())
        .parse()
        .unwrap();
    let cradle = dir.join("cradle.pnb");
    let spec = small_spec(ModelKind::PropNet, Scene::Cradle, 2).unwrap();
    write_atomic(
        &cradle,
        encode(&spec, &random_weights(&spec, 3)).unwrap().bytes(),
    )
    .unwrap();
    let mut mixed = blobs.clone();
    mixed.push(cradle);
    for (b, s, want) in [
        (&blobs, vec![past], "holds 3 rollouts"),
        (&blobs, vec![huge], "holds 3 rollouts"),
        (&mixed, sets.clone(), "a cradle model among rope models"),
        (&missing, sets.clone(), "nothere.pnb"),
        (&blobs, vec![no_file], "nothere.safetensors"),
    ] {
        let mut called = false;
        let err = select(b, &s, None, None, false, |_| {
            called = true;
            Ok(())
        })
        .expect_err("refused");
        assert!(err.to_string().contains(want), "unexpected error: {err}");
        assert!(!called, "nothing is scored before the inputs are checked");
    }
}

/// A fine-tuning's weight average starts at the initial weights: after one epoch it is
/// `β init + (1 - β) w`, not the epoch's weights `w`.
#[test]
fn a_fine_tunings_weight_average_starts_at_the_initial_weights() {
    let (dir, data) = scratch(
        "propnet-smoke-avg",
        "cradle.safetensors",
        generate_cradle(6, 5, false).unwrap(),
    );
    let weights = |p: &std::path::Path| {
        let b = propnet_train::blobio::AlignedBlob::read(p).unwrap();
        propnet_core::blob::parse(b.bytes())
            .unwrap()
            .weights
            .to_vec()
    };
    let init = dir.join("init.pnb");
    let base = TrainConfig {
        epochs: 1,
        iters: 20,
        unroll: 1,
        ..tiny(Scene::Cradle, &data)
    };
    train(base.clone(), &init, false, false).unwrap();
    let out = dir.join("tuned.pnb");
    let beta = 0.75;
    let cfg = TrainConfig {
        init: Some(init.clone()),
        average: beta,
        seed: 4,
        ..base
    };
    train(cfg, &out, false, false).unwrap();
    let ckpt = dir.join("tuned.pnb.ckpt");
    let (w0, w1, avg) = (
        weights(&init),
        weights(&ckpt.join("last-e1.pnb")),
        weights(&ckpt.join("avg-e1.pnb")),
    );
    assert_ne!(w0, w1, "the epoch trained");
    let want: Vec<f32> = w0
        .iter()
        .zip(&w1)
        .map(|(&a, &w)| (beta * a as f64 + (1.0 - beta) * w as f64) as f32)
        .collect();
    assert_eq!(avg, want);
}
