//! Minimum-of-batches timing of one forward step (robust to a noisy machine), for quick
//! kernel comparisons: `cargo run --release -p propnet-tests --example steptime` times the
//! published sizes with random weights; `... --example steptime -- BLOB...` times each blob
//! on its scene's graph (cradle; rope of 15 masses, full graph), and burn's flex backend
//! (the training model, inference only) on the same weights and graph, with the ratio.
//! Run with `RAYON_NUM_THREADS=1` for one thread on both sides.

use burn::tensor::{Device, Int, Tensor, TensorData};
use propnet_core::{Engine, Graph, ModelKind};
use propnet_train::blobio::encode;
use propnet_train::run::{self, boxed_workspace};
use propnet_train::scene::{self, Scene, CRADLE_N, CRADLE_R, ROPE_N, ROPE_R};
use propnet_train::synth::{core_dims, published_spec, random_weights, unit_norm};
use propnet_train::train::model::{forward, Batch, Net};
use std::hint::black_box;
use std::time::Instant;

fn min_time(mut f: impl FnMut(), batch: usize) -> f64 {
    let mut best = f64::MAX;
    for _ in 0..60 {
        let t = Instant::now();
        for _ in 0..batch {
            f();
        }
        best = best.min(t.elapsed().as_secs_f64() / batch as f64);
    }
    best
}

/// Seconds per forward step of `model` on its scene's graph, and its multiply-adds.
fn time_model(model: &propnet_core::Model<'_>, scene: Scene) -> (f64, usize) {
    if scene == Scene::Cradle {
        let g = scene::cradle_graph().unwrap();
        let mut ws = boxed_workspace::<CRADLE_N, CRADLE_R, { run::CRADLE_F }>();
        let mut e = Engine::new(model.clone(), &mut ws).unwrap();
        let macs = model.multiply_adds(g.n_objects(), g.n_relations());
        let t = min_time(|| _ = black_box(e.predict(black_box(&g)).unwrap()[0]), 50);
        (t, macs)
    } else {
        let g = scene::rope_graph(15, scene::RopeGraph::Full).unwrap();
        let mut ws = boxed_workspace::<ROPE_N, ROPE_R, { run::ROPE_F }>();
        let mut e = Engine::new(model.clone(), &mut ws).unwrap();
        let macs = model.multiply_adds(g.n_objects(), g.n_relations());
        let t = min_time(|| _ = black_box(e.predict(black_box(&g)).unwrap()[0]), 5);
        (t, macs)
    }
}

/// `g` as a burn batch of one graph, inputs normalised as the blob says.
fn burn_batch<const N: usize, const R: usize>(
    g: &Graph<N, R>,
    spec: &propnet_core::ModelSpec,
    device: &Device,
) -> Batch {
    let norm = &spec.norm;
    let n = g.n_objects();
    let mut x = Vec::new();
    for i in 0..n {
        let parts = [
            (g.attr(i).unwrap(), &norm.attr[..]),
            (g.state(i).unwrap(), &norm.state[..]),
            (g.action(i).unwrap(), &norm.action[..]),
        ];
        for (v, st) in parts {
            x.extend(v.iter().zip(st.iter()).map(|(v, s)| (v - s.mean) / s.std));
        }
    }
    let width = x.len() / n;
    let r = g.n_relations();
    let (mut recv, mut send, mut ra) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..r {
        let (a, b) = g.relation(k).unwrap();
        recv.push(a as i64);
        send.push(b as i64);
        ra.extend_from_slice(g.relation_attr(k).unwrap());
    }
    let rw = ra.len() / r.max(1);
    Batch {
        x: Tensor::from_data(TensorData::new(x, [n, width]), device),
        rel_attr: Tensor::from_data(TensorData::new(ra, [r, rw]), device),
        recv: Tensor::<1, Int>::from_data(TensorData::new(recv, [r]), device),
        send: Tensor::<1, Int>::from_data(TensorData::new(send, [r]), device),
        n,
    }
}

/// Seconds per forward step of the burn training model (flex backend) with the blob's
/// weights, on the same graph.
fn time_burn(bytes: &[u8], scene: Scene) -> f64 {
    let parsed = propnet_core::blob::parse(bytes).unwrap();
    let spec = &parsed.header.spec;
    let device = Device::flex();
    let net = Net::from_weights(spec, parsed.weights, &device);
    let batch = if scene == Scene::Cradle {
        burn_batch(&scene::cradle_graph().unwrap(), spec, &device)
    } else {
        let g = scene::rope_graph(15, scene::RopeGraph::Full).unwrap();
        burn_batch(&g, spec, &device)
    };
    let run = || {
        let y = forward(&net, spec, &batch).unwrap();
        black_box(y.into_data().try_to_vec::<f32>().unwrap()[0]);
    };
    min_time(run, if scene == Scene::Cradle { 10 } else { 2 })
}

fn main() {
    let blobs: Vec<String> = std::env::args().skip(1).collect();
    let mut json = serde_json::Map::new();
    for path in &blobs {
        let blob = propnet_train::blobio::AlignedBlob::read(path.as_ref()).expect("blob");
        let model = blob.model().expect("model");
        let scene = propnet_train::eval::scene_of(&model).expect("a dynamics scene");
        let (t, macs) = time_model(&model, scene);
        let tb = time_burn(blob.bytes(), scene);
        println!(
            "{path}: {:.1} us/step, {macs} multiply-adds, {:.2} G multiply-adds/s; burn-flex {:.1} us/step, {:.2}x ours",
            t * 1e6,
            macs as f64 / t / 1e9,
            tb * 1e6,
            tb / t
        );
        json.insert(
            path.clone(),
            serde_json::json!({
                "us_per_step_min": t * 1e6,
                "multiply_adds": macs,
                "g_multiply_adds_per_s": macs as f64 / t / 1e9,
                "burn_flex_us_per_step_min": tb * 1e6,
                "burn_flex_over_ours": tb / t,
            }),
        );
    }
    if !blobs.is_empty() {
        // The last line, for `propnet record`.
        println!("{}", serde_json::Value::Object(json));
        return;
    }
    for scene in [Scene::Cradle, Scene::Rope] {
        let spec =
            published_spec(ModelKind::PropNet, scene, 3, unit_norm(core_dims(scene))).unwrap();
        let blob = encode(&spec, &random_weights(&spec, 3)).unwrap();
        let model = blob.model().unwrap();
        let (t, macs) = time_model(&model, scene);
        println!(
            "{}: {:.1} us/step, {:.2} G multiply-adds/s",
            scene.name(),
            t * 1e6,
            macs as f64 / t / 1e9
        );
    }
}
