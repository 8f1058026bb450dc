//! Redraws a training curve from a checkpoint: `curve DIR.ckpt` writes `DIR.ckpt/curve.png`.
fn main() {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).expect("usage: curve CKPT_DIR"));
    let s = std::fs::read_to_string(dir.join("state.json")).expect("state.json");
    let st: propnet_train::train::TrainState = serde_json::from_str(&s).expect("state");
    propnet_train::train::curve(
        &dir.join("curve.png"),
        &st,
        &propnet_train::train::DYNAMICS_CURVE,
    )
    .expect("plot");
}
