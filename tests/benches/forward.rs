//! One forward step of the published-size PropNet (random weights; the cost does not
//! depend on their values) on the cradle (10 objects, 18 relations) and rope (17 objects,
//! 309 relations) graphs, single thread.
//!
//! `cargo bench -p propnet-tests --bench forward`, and with
//! `RUSTFLAGS="-C target-cpu=native"` for the native build.

use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use propnet_core::{Engine, ModelKind};
use propnet_train::blobio::encode;
use propnet_train::run::{self, boxed_workspace};
use propnet_train::scene::{self, Scene, CRADLE_N, CRADLE_R, ROPE_N, ROPE_R};
use propnet_train::synth::{core_dims, published_spec, random_weights, unit_norm, Rng};

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("forward");
    for scene in [Scene::Cradle, Scene::Rope] {
        let spec =
            published_spec(ModelKind::PropNet, scene, 3, unit_norm(core_dims(scene))).unwrap();
        let blob = encode(&spec, &random_weights(&spec, 3)).unwrap();
        let model = blob.model().unwrap();
        let mut rng = Rng::new(5);
        match scene {
            Scene::Cradle => {
                let mut g = scene::cradle_graph().unwrap();
                for i in 0..g.n_objects() {
                    let s: Vec<f32> = (0..4).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
                    g.set_state(i, &s).unwrap();
                }
                let macs = model.multiply_adds(g.n_objects(), g.n_relations());
                let mut ws = boxed_workspace::<CRADLE_N, CRADLE_R, { run::CRADLE_F }>();
                let mut e = Engine::new(model.clone(), &mut ws).unwrap();
                group.throughput(Throughput::Elements(macs as u64));
                group.bench_function("cradle_propnet_L3", |b| {
                    b.iter(|| black_box(e.predict(black_box(&g)).unwrap()[0]))
                });
            }
            _ => {
                let mut g = scene::rope_graph(15, scene::RopeGraph::Full).unwrap();
                for i in 0..g.n_objects() {
                    let s: Vec<f32> = (0..4).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
                    g.set_state(i, &s).unwrap();
                }
                let macs = model.multiply_adds(g.n_objects(), g.n_relations());
                let mut ws = boxed_workspace::<ROPE_N, ROPE_R, { run::ROPE_F }>();
                let mut e = Engine::new(model.clone(), &mut ws).unwrap();
                group.throughput(Throughput::Elements(macs as u64));
                group.bench_function("rope_propnet_L3", |b| {
                    b.iter(|| black_box(e.predict(black_box(&g)).unwrap()[0]))
                });
            }
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
