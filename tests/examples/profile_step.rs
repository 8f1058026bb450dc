//! Runs `STEPS` forward steps of a cradle blob, for instruction profiles:
//! `valgrind --tool=callgrind target/release/examples/profile_step BLOB STEPS`.
use propnet_train::run::{boxed_workspace, CRADLE_F};
use propnet_train::scene::{self, CRADLE_N, CRADLE_R};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let blob = propnet_train::blobio::AlignedBlob::read(a[1].as_ref()).expect("blob");
    let steps: usize = a[2].parse().expect("steps");
    let model = blob.model().expect("model");
    let mut ws = boxed_workspace::<CRADLE_N, CRADLE_R, CRADLE_F>();
    let mut e = propnet_core::Engine::new(model, &mut ws).expect("engine");
    let mut g = scene::cradle_graph().expect("graph");
    for k in 0..10 {
        let x = -100.0 + 50.0 * (k % 5) as f32;
        let (y, attr) = if k < 5 {
            (-125.0, [1.0, 0.0])
        } else {
            (125.0, [0.0, 1.0])
        };
        g.set_state(k, &[x, y, 0.0, 0.0]).unwrap();
        g.set_attr(k, &attr).unwrap();
    }
    g.set_state(0, &[-252.30104, -73.25336, 0.0, 0.0]).unwrap();
    for _ in 0..steps {
        e.step(&mut g).expect("step");
    }
    println!("{:?}", g.state(4));
}
