//! `propnet check-reference`: the core against the authors' own outputs on their ten
//! validation rollouts.

use crate::error::{HostError, Result};
use crate::run::{self, median, position_mse, Drive};
use crate::scene::{self, RopeGraph, Scene, BOX_N, BOX_R, CRADLE_N, CRADLE_R, ROPE_N, ROPE_R};
use crate::tensors::TensorFile;
use propnet_core::Model;
use std::path::Path;

/// The largest difference seen in one comparison, and where.
#[derive(Debug, Clone, Copy, Default)]
pub struct Worst {
    /// Max absolute difference.
    pub max_abs_diff: f32,
    /// Time step.
    pub t: usize,
    /// Object (or latent row).
    pub object: usize,
    /// Our value there.
    pub ours: f32,
    /// The reference value there.
    pub theirs: f32,
}

impl Worst {
    fn update(&mut self, t: usize, object: usize, ours: f32, theirs: f32) {
        let d = (ours - theirs).abs();
        if d > self.max_abs_diff || d.is_nan() {
            *self = Worst {
                max_abs_diff: if d.is_nan() { f32::INFINITY } else { d },
                t,
                object,
                ours,
                theirs,
            };
        }
    }

    fn merge(&mut self, o: &Worst) {
        if o.max_abs_diff > self.max_abs_diff {
            *self = *o;
        }
    }
}

/// Results on one validation rollout.
#[derive(Debug, Clone)]
pub struct RolloutReport {
    /// Rollout index (file `<scene>_valid_<index>`).
    pub index: usize,
    /// Max |one-step output - reference| over every compared output.
    pub onestep: Worst,
    /// Box only: encoder, latent, decoder, roller separately.
    pub parts: Vec<(&'static str, Worst)>,
    /// Rollout position MSE against `states_gt` (dynamics scenes).
    pub rollout_mse: Option<f64>,
    /// One-step outputs beyond [`PARITY_TOL`], with the model's own sensitivity there.
    pub flagged: Vec<Flagged>,
}

/// The one-step parity tolerance of the issue: max |ours - authors'| <= 1e-4.
pub const PARITY_TOL: f32 = 1e-4;

/// A time step whose one-step difference exceeds [`PARITY_TOL`], and how sensitive the
/// network is there: the largest output change when every raw input state is moved by one
/// f32 ulp (the precision the reference states are stored at), over 8 random sign patterns.
#[derive(Debug, Clone, Copy)]
pub struct Flagged {
    /// Time step.
    pub t: usize,
    /// Max |ours - reference| at that step.
    pub diff: f32,
    /// Max output change under 1-ulp input perturbations.
    pub sensitivity: f32,
}

/// The whole check.
#[derive(Debug, Clone)]
pub struct Report {
    /// The scene.
    pub scene: Scene,
    /// Per rollout.
    pub rollouts: Vec<RolloutReport>,
}

impl Report {
    /// Max one-step difference over all rollouts.
    pub fn onestep_max_abs_diff(&self) -> f32 {
        self.rollouts
            .iter()
            .map(|r| r.onestep.max_abs_diff)
            .fold(0.0, f32::max)
    }

    /// Mean rollout MSE (dynamics scenes).
    pub fn rollout_mse_mean(&self) -> Option<f64> {
        let v: Vec<f64> = self.rollouts.iter().filter_map(|r| r.rollout_mse).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    }

    /// Median rollout MSE (dynamics scenes).
    pub fn rollout_mse_median(&self) -> Option<f64> {
        let v: Vec<f64> = self.rollouts.iter().filter_map(|r| r.rollout_mse).collect();
        (!v.is_empty()).then(|| median(&v))
    }

    /// The worst one-step difference with its location.
    pub fn worst(&self) -> Option<(usize, Worst)> {
        self.rollouts
            .iter()
            .map(|r| (r.index, r.onestep))
            .max_by(|a, b| a.1.max_abs_diff.total_cmp(&b.1.max_abs_diff))
    }

    /// The human-readable table.
    pub fn table(&self) -> String {
        let mut s = String::new();
        s.push_str(&format!(
            "check-reference {} ({} rollouts)\n",
            self.scene.name(),
            self.rollouts.len()
        ));
        for r in &self.rollouts {
            s.push_str(&format!(
                "  rollout {:2}: onestep max|diff| {:.3e}",
                r.index, r.onestep.max_abs_diff
            ));
            for (name, w) in &r.parts {
                s.push_str(&format!("  {name} {:.3e}", w.max_abs_diff));
            }
            if let Some(m) = r.rollout_mse {
                s.push_str(&format!("  rollout MSE {m:.4}"));
            }
            s.push('\n');
            for f in &r.flagged {
                s.push_str(&format!(
                    "    t {}: |diff| {:.3e} > {PARITY_TOL:e}; a 1-ulp change of the input states moves the output by {:.3e}\n",
                    f.t, f.diff, f.sensitivity
                ));
            }
        }
        s.push_str(&format!(
            "  overall: onestep max|diff| {:.3e}",
            self.onestep_max_abs_diff()
        ));
        if let (Some(m), Some(md)) = (self.rollout_mse_mean(), self.rollout_mse_median()) {
            s.push_str(&format!("  rollout MSE mean {m:.4} median {md:.4}"));
        }
        if let Some((i, w)) = self.worst() {
            s.push_str(&format!(
                "\n  worst: rollout {i} t {} object {}: ours {} reference {}",
                w.t, w.object, w.ours, w.theirs
            ));
        }
        s.push('\n');
        s
    }

    /// The JSON summary (`onestep_max_abs_diff`, `rollout_mse_mean`, ...).
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "scene": self.scene.name(),
            "rollouts": self.rollouts.len(),
            "onestep_max_abs_diff": self.onestep_max_abs_diff(),
            "rollout_mse_mean": self.rollout_mse_mean(),
            "rollout_mse_median": self.rollout_mse_median(),
            "per_rollout": self.rollouts.iter().map(|r| serde_json::json!({
                "index": r.index,
                "onestep_max_abs_diff": r.onestep.max_abs_diff,
                "rollout_mse": r.rollout_mse,
                "flagged": r.flagged.iter().map(|f| serde_json::json!({"t": f.t, "diff": f.diff, "sensitivity": f.sensitivity})).collect::<Vec<_>>(),
                "parts": r.parts.iter().map(|(n, w)| (n.to_string(), w.max_abs_diff)).collect::<std::collections::BTreeMap<_, _>>(),
            })).collect::<Vec<_>>(),
        })
    }
}

/// Validation files present in `dir` for `scene`, in index order.
pub fn valid_files(dir: &Path, scene: Scene) -> Result<Vec<(usize, std::path::PathBuf)>> {
    let mut v = Vec::new();
    for i in 0..100 {
        let p = dir.join(format!("{}_valid_{i}.safetensors", scene.name()));
        if p.exists() {
            v.push((i, p));
        }
    }
    if v.is_empty() {
        return Err(HostError::Input(format!(
            "no {}_valid_*.safetensors in {}",
            scene.name(),
            dir.display()
        )));
    }
    Ok(v)
}

/// Runs the check for `scene` on every validation file of `dir`. Rope: the relations of
/// `graph`, by default the layout the blob records (refused if the blob records another).
pub fn check(
    model: &Model<'_>,
    scene: Scene,
    dir: &Path,
    graph: Option<RopeGraph>,
    progress: bool,
) -> Result<Report> {
    let graph = scene::rope_graph_for(model, scene, graph)?;
    let files = valid_files(dir, scene)?;
    let bar = crate::progress::bar(files.len() as u64, "rollouts", progress);
    let mut rollouts = Vec::new();
    for (index, path) in files {
        let f = TensorFile::read(&path)?;
        let r = match scene {
            Scene::Cradle => check_dynamics::<CRADLE_N, CRADLE_R, { run::CRADLE_F }>(
                model, scene, &f, index, graph,
            )?,
            Scene::Rope => {
                check_dynamics::<ROPE_N, ROPE_R, { run::ROPE_F }>(model, scene, &f, index, graph)?
            }
            Scene::Box => check_box(model, &f, index)?,
        };
        rollouts.push(r);
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(Report { scene, rollouts })
}

fn check_dynamics<const N: usize, const R: usize, const F: usize>(
    model: &Model<'_>,
    scene: Scene,
    f: &TensorFile,
    index: usize,
    graph: RopeGraph,
) -> Result<RolloutReport> {
    let states = f.get_rank("states_gt", 3)?;
    let (t_len, n, s) = (states.shape[0], states.shape[1], states.shape[2]);
    let attrs = f.get_rank("attrs", 3)?;
    let recv = f.get_rank("receivers", 1)?;
    let send = f.get_rank("senders", 1)?;
    let ra = f.get_rank("relation_attrs", 2)?;
    let reference = f.get_rank("onestep_pred_norm_vel", 3)?;
    let empty = crate::tensors::Tensor {
        shape: vec![0],
        data: vec![],
    };
    let actions = if scene == Scene::Rope {
        f.get_rank("actions", 3)?
    } else {
        &empty
    };
    let dims = scene.dims();
    let mut rels = Vec::new();
    for k in 0..recv.data.len() {
        let (r, s) = (recv.data[k] as usize, send.data[k] as usize);
        let a = &ra.data[k * dims.rel_attr..(k + 1) * dims.rel_attr];
        // The rope's relation type is its one-hot's hot index; the masses are all objects
        // but the 2 cylinders.
        let kind = a.iter().position(|&v| v == 1.0).unwrap_or(0);
        if scene != Scene::Rope || graph.keeps(r, s, kind, n.saturating_sub(2)) {
            rels.push((r, s, a));
        }
    }
    let mut g = scene::graph_with::<N, R>(dims, n, &rels)?;
    let drive = Drive {
        attrs: &attrs.data,
        attr_per_step: true,
        actions: &actions.data,
    };
    run::with_engine::<N, R, F, _>(model.clone(), |engine| {
        let mut worst = Worst::default();
        let mut flagged = Vec::new();
        let out_w = reference.shape[2];
        for t in 0..reference.shape[0] {
            let st = &states.data[t * n * s..(t + 1) * n * s];
            for i in 0..n {
                g.set_state(i, &st[i * s..(i + 1) * s])?;
            }
            run::apply_drive(&mut g, &drive, t)?;
            let out = engine.predict(&g)?.to_vec();
            let want = &reference.data[t * n * out_w..(t + 1) * n * out_w];
            let mut step = Worst::default();
            for (k, (o, w)) in out.iter().zip(want).enumerate() {
                step.update(t, k / out_w, *o, *w);
            }
            if step.max_abs_diff > PARITY_TOL {
                let mut rng = crate::synth::Rng::new(t as u64);
                let mut sensitivity = 0f32;
                for _ in 0..8 {
                    for i in 0..n {
                        let v: Vec<f32> = st[i * s..(i + 1) * s]
                            .iter()
                            .map(|&x| {
                                if rng.next_u64() & 1 == 0 {
                                    next_up(x)
                                } else {
                                    next_down(x)
                                }
                            })
                            .collect();
                        g.set_state(i, &v)?;
                    }
                    let p = engine.predict(&g)?;
                    for (a, b) in p.iter().zip(&out) {
                        sensitivity = sensitivity.max((a - b).abs());
                    }
                }
                flagged.push(Flagged {
                    t,
                    diff: step.max_abs_diff,
                    sensitivity,
                });
            }
            worst.merge(&step);
        }
        let traj = run::rollout(engine, &mut g, &states.data[..n * s], &drive, t_len)?;
        let mse = position_mse(&traj, &states.data, s, 2);
        Ok(RolloutReport {
            index,
            onestep: worst,
            parts: vec![],
            rollout_mse: Some(mse),
            flagged,
        })
    })
}

fn check_box(model: &Model<'_>, f: &TensorFile, index: usize) -> Result<RolloutReport> {
    let states = f.get_rank("states_raw", 3)?;
    let visible = f.get_rank("visible", 2)?;
    let actions = f.get_rank("actions_raw", 2)?;
    let enc_ref = f.get_rank("encode", 3)?;
    let lat_ref = f.get_rank("latent", 2)?;
    let dec_ref = f.get_rank("decode_norm", 3)?;
    let roll_ref = f.get_rank("roller_pred_from_prev5", 2)?;
    let (t_len, nb, s) = (states.shape[0], states.shape[1], states.shape[2]);
    let z = lat_ref.shape[1];
    let hist = model.spec().history as usize;
    let a = actions.shape[1];
    let mut w_enc = Worst::default();
    let mut w_lat = Worst::default();
    let mut w_dec = Worst::default();
    let mut w_roll = Worst::default();
    let mut ws = run::boxed_workspace::<BOX_N, BOX_R, { run::BOX_F }>();
    let mut engine = propnet_core::Engine::new(model.clone(), &mut ws)?;
    for t in 0..t_len {
        let vis: Vec<usize> = (0..nb)
            .filter(|&i| visible.data[t * nb + i] != 0.0)
            .collect();
        let mut g = scene::box_graph(vis.len())?;
        for (j, &i) in vis.iter().enumerate() {
            g.set_state(j, &states.data[(t * nb + i) * s..(t * nb + i + 1) * s])?;
        }
        let d = engine.decode(&g)?;
        for (j, &i) in vis.iter().enumerate() {
            for c in 0..z {
                w_enc.update(
                    t,
                    i,
                    d.per_object[j * z + c],
                    enc_ref.data[(t * nb + i) * z + c],
                );
            }
            for c in 0..s {
                w_dec.update(
                    t,
                    i,
                    d.decoded[j * s + c],
                    dec_ref.data[(t * nb + i) * s + c],
                );
            }
        }
        for c in 0..z {
            w_lat.update(t, c, d.latent[c], lat_ref.data[t * z + c]);
        }
    }
    for t in hist..t_len {
        let lat = &lat_ref.data[(t - hist) * z..t * z];
        let act = &actions.data[(t - hist) * a..t * a];
        let out = engine.roll(lat, act)?;
        for (c, (o, r)) in out
            .iter()
            .zip(&roll_ref.data[t * z..(t + 1) * z])
            .enumerate()
        {
            w_roll.update(t, c, *o, *r);
        }
    }
    let mut all = Worst::default();
    for w in [&w_enc, &w_lat, &w_dec, &w_roll] {
        all.merge(w);
    }
    Ok(RolloutReport {
        index,
        onestep: all,
        parts: vec![
            ("encode", w_enc),
            ("latent", w_lat),
            ("decode", w_dec),
            ("roller", w_roll),
        ],
        rollout_mse: None,
        flagged: Vec::new(),
    })
}

/// The next f32 above `x` (one ulp up).
fn next_up(x: f32) -> f32 {
    x.next_up()
}

/// The next f32 below `x` (one ulp down).
fn next_down(x: f32) -> f32 {
    x.next_down()
}
