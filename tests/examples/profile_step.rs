//! Runs `STEPS` forward steps of a cradle blob, for instruction profiles:
//! `valgrind --tool=callgrind target/release/examples/profile_step BLOB STEPS`.
use propnet_train::run::{boxed_workspace, CRADLE_F};
use propnet_train::scene::{CRADLE_N, CRADLE_R};

/// The firmware's fixed inputs (the cradle with the left ball raised).
#[path = "../../propnet-firmware-sim/firmware/src/scenario.rs"]
#[allow(dead_code)]
mod scenario;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let blob = propnet_train::blobio::AlignedBlob::read(a[1].as_ref()).expect("blob");
    let steps: usize = a[2].parse().expect("steps");
    let model = blob.model().expect("model");
    let mut ws = boxed_workspace::<CRADLE_N, CRADLE_R, CRADLE_F>();
    let mut e = propnet_core::Engine::new(model, &mut ws).expect("engine");
    let mut g = scenario::cradle().expect("graph");
    for _ in 0..steps {
        e.step(&mut g).expect("step");
    }
    println!("{:?}", g.state(4));
}
