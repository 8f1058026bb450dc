//! Minimum-of-batches timing of one forward step (robust to a noisy machine), for quick
//! kernel comparisons: `cargo run --release -p propnet-tests --example steptime` times the
//! published sizes with random weights; `... --example steptime -- BLOB...` times each blob
//! on its scene's graph (cradle; rope of 15 masses, full graph).

use propnet_core::{Engine, ModelKind};
use propnet_train::blobio::encode;
use propnet_train::run::{self, boxed_workspace};
use propnet_train::scene::{self, Scene, CRADLE_N, CRADLE_R, ROPE_N, ROPE_R};
use propnet_train::synth::{core_dims, published_spec, random_weights, unit_norm};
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
        (
            min_time(
                || {
                    black_box(e.predict(black_box(&g)).unwrap()[0]);
                },
                50,
            ),
            model.multiply_adds(10, 18),
        )
    } else {
        let g = scene::rope_graph(15, scene::RopeGraph::Full).unwrap();
        let mut ws = boxed_workspace::<ROPE_N, ROPE_R, { run::ROPE_F }>();
        let mut e = Engine::new(model.clone(), &mut ws).unwrap();
        (
            min_time(
                || {
                    black_box(e.predict(black_box(&g)).unwrap()[0]);
                },
                5,
            ),
            model.multiply_adds(17, 309),
        )
    }
}

fn main() {
    let blobs: Vec<String> = std::env::args().skip(1).collect();
    let mut json = serde_json::Map::new();
    for path in &blobs {
        let blob = propnet_train::blobio::AlignedBlob::read(path.as_ref()).expect("blob");
        let model = blob.model().expect("model");
        let scene = propnet_train::eval::scene_of(&model).expect("a dynamics scene");
        let (t, macs) = time_model(&model, scene);
        println!(
            "{path}: {:.1} us/step, {macs} multiply-adds, {:.2} G multiply-adds/s",
            t * 1e6,
            macs as f64 / t / 1e9
        );
        json.insert(
            path.clone(),
            serde_json::json!({
                "us_per_step_min": t * 1e6,
                "multiply_adds": macs,
                "g_multiply_adds_per_s": macs as f64 / t / 1e9,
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
