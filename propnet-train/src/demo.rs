//! `propnet demo`: the end-to-end path without any external data. Loads the shipped cradle
//! model (`models/cradle-propnet.pnb`), shows that a corrupted copy is refused, binds it to
//! a static-size workspace, rolls it out for 1000 steps from a released left ball at 45°
//! against the ground-truth cradle simulator, and reports the rollout MSE, sizes and speed.

use crate::blobio::AlignedBlob;
use crate::error::Result;
use crate::run::{self, position_mse, Drive};
use crate::scene::{self, CRADLE_N, CRADLE_R};
use propnet_core::{Model, Workspace};
use propnet_tasks::{Cradle, CradleParams};
use std::path::Path;
use std::time::Instant;

/// Runs the demo with the blob at `model_path`; returns the printed report.
pub fn demo(model_path: &Path, theta_deg: f64) -> Result<String> {
    let mut s = String::new();
    let blob = AlignedBlob::read(model_path)?;
    let model = blob.model()?;
    s.push_str(&format!(
        "model {}: {} bytes, kind {:?}, L = {}, {} layers\n",
        model_path.display(),
        blob.bytes().len(),
        model.kind(),
        model.spec().steps,
        model.spec().layers.len()
    ));
    let mut bad = blob.bytes().to_vec();
    let mid = bad.len() / 2;
    bad[mid] ^= 0x40;
    let bad = AlignedBlob::from_bytes(&bad);
    match Model::from_blob(bad.bytes()) {
        Err(e) => s.push_str(&format!("corrupted copy refused: {e}\n")),
        Ok(_) => s.push_str("ERROR: corrupted copy accepted\n"),
    }
    let need = model.arena_bytes(CRADLE_N, CRADLE_R);
    s.push_str(&format!(
        "workspace: need {need} bytes at {CRADLE_N} objects / {CRADLE_R} relations; Workspace<{CRADLE_N}, {CRADLE_R}, {}> is {} bytes\n",
        run::CRADLE_F,
        Workspace::<CRADLE_N, CRADLE_R, { run::CRADLE_F }>::BYTES
    ));
    // Ground truth from the scene simulator, in the dataset layout.
    let steps = 1000;
    let mut truth_sim = Cradle::new(CradleParams::default(), theta_deg);
    let balls = truth_sim.rollout(steps);
    let truth = truth_sim.to_states(&balls, steps);
    let n = 2 * truth_sim.params.balls;
    let mut g = scene::cradle_graph()?;
    let attrs: Vec<f32> = (0..n)
        .flat_map(|k| if k < n / 2 { [1.0, 0.0] } else { [0.0, 1.0] })
        .collect();
    let drive = Drive {
        attrs: &attrs,
        attr_per_step: false,
        actions: &[],
    };
    let t0 = Instant::now();
    let traj = run::with_engine::<CRADLE_N, CRADLE_R, { run::CRADLE_F }, _>(model.clone(), |e| {
        run::rollout(e, &mut g, &truth[..n * 4], &drive, steps)
    })?;
    let dt = t0.elapsed();
    let macs = model.multiply_adds(CRADLE_N, CRADLE_R);
    s.push_str(&format!(
        "rollout from {theta_deg} degrees: {steps} steps in {:.1} ms ({:.1} us/step, {macs} multiply-adds/step, {:.2} G multiply-adds/s)\n",
        dt.as_secs_f64() * 1e3,
        dt.as_secs_f64() * 1e6 / (steps - 1) as f64,
        macs as f64 * (steps - 1) as f64 / dt.as_secs_f64() / 1e9
    ));
    let peak = |v: &[f32]| {
        (0..steps)
            .map(|t| v[(t * n + n / 2 - 1) * 4 + 1])
            .fold(f32::MIN, f32::max)
    };
    s.push_str(&format!(
        "position MSE against the ground-truth simulator: {:.4}; right ball's peak height: model {:.1}, ground truth {:.1}\n",
        position_mse(&traj, &truth, 4, 2),
        peak(&traj),
        peak(&truth)
    ));
    Ok(s)
}
