//! Minimum-of-batches timing of one forward step (robust to a noisy machine), for quick
//! kernel comparisons: `cargo run --release -p propnet-tests --example steptime`.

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

fn main() {
    for scene in [Scene::Cradle, Scene::Rope] {
        let spec =
            published_spec(ModelKind::PropNet, scene, 3, unit_norm(core_dims(scene))).unwrap();
        let blob = encode(&spec, &random_weights(&spec, 3)).unwrap();
        let model = blob.model().unwrap();
        let (t, macs) = if scene == Scene::Cradle {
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
        };
        println!(
            "{}: {:.1} us/step, {:.2} G multiply-adds/s",
            scene.name(),
            t * 1e6,
            macs as f64 / t / 1e9
        );
    }
}
