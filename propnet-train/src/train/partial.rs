//! Training of the partial-observation latent model (box pushing) with burn: the encoder
//! PropNet module on the visible boxes, the latent as the sum of its per-box outputs, the
//! decoder module back to the normalised states, and the roller predicting the next latent
//! from a window of `H` latents and actions. Loss: `L_encode + λ L_forward / spread` (L1 or
//! L2), where `L_encode` is the decoder's error on the visible boxes' normalised states and
//! `L_forward` the roller's error on a latent from the `H` frames before it (encoded from the
//! true states), as in the paper; dividing by the target latents' spread (mean |z - mean z|)
//! makes the roller's term blind to the latents' scale, so the encoder cannot lower it by
//! shrinking them. With `metric_weight` μ > 0 the loss adds `μ L_metric` (`metric_loss`):
//! the latent distance of two frames tied to the Chamfer distance of their visible boxes.
//! With `unroll` > 1 and an init blob, only the roller is trained, on open-loop predictions
//! from the frozen encoder's latents (`RollerTune`), as the planner rolls it out.
//! Checkpoints, resume, the curve and the config as for the dynamics models.

use super::model::{mlp_forward, propnet_module, Batch, Net};
use super::{ckpt_dir, Arch, Loss, Size, TrainConfig, TrainState};
use crate::blobio::AlignedBlob;
use crate::error::{HostError, Result};
use crate::tensors::TensorFile;
use burn::tensor::{Device, IndexingUpdateOp, Int, Tensor, TensorData};
use propnet_core::blob::{Norm, Stat};
use propnet_core::ModelSpec;
use propnet_tasks::Rng;
use std::path::Path;

/// MLP index of the encoder module (the blob's layer table).
const ENCODER: usize = 0;
/// MLP index of the decoder module.
const DECODER: usize = 5;
/// MLP index of the roller.
const ROLLER: usize = 10;
/// Roller history (the published model's).
pub const HISTORY: usize = 5;
/// Latent width (the published model's).
pub const LATENT: u16 = 100;

/// Box rollouts in the `box_train` layout: states `(B, T, n, 6)`, pusher actions
/// `(B, T, 2)` = `[x, xdot]`, visibility `(B, T, n)`.
#[derive(Debug, Clone)]
pub struct BoxRollouts {
    /// Rollouts.
    pub b: usize,
    /// Steps per rollout.
    pub t: usize,
    /// Boxes.
    pub n: usize,
    /// States.
    pub states: Vec<f32>,
    /// Actions.
    pub actions: Vec<f32>,
    /// Visibility (0 or 1).
    pub visible: Vec<f32>,
}

impl BoxRollouts {
    /// Loads a box dataset (`states`, `actions`, `visible`).
    pub fn load(path: &Path) -> Result<Self> {
        let f = TensorFile::read(path)?;
        let s = f.get_rank("states", 4)?;
        let (b, t, n) = (s.shape[0], s.shape[1], s.shape[2]);
        let a = f.get("actions")?;
        let v = f.get_rank("visible", 3)?;
        let bad = |what: String| HostError::Tensors {
            path: f.path.clone(),
            what,
        };
        if s.shape[3] != 6 {
            return Err(bad(format!("states {:?}: not 6 features", s.shape)));
        }
        if a.data.len() != b * t * 2 {
            return Err(bad(format!("actions {:?}: not (B, T, 1, 2)", a.shape)));
        }
        if v.shape != [b, t, n] {
            return Err(bad(format!("visible {:?}: not (B, T, n)", v.shape)));
        }
        if t <= HISTORY + TARGETS {
            return Err(bad(format!(
                "{t} steps: need more than {} (the roller's history and targets)",
                HISTORY + TARGETS
            )));
        }
        Ok(Self {
            b,
            t,
            n,
            states: s.data.clone(),
            actions: a.data.clone(),
            visible: v.data.clone(),
        })
    }

    /// Loads `FILE`, `FILE:FROM` or `FILE:FROM:COUNT` (rollouts `FROM..FROM + COUNT`, to
    /// the end without a count), as the dynamics datasets; a range past the end is an error.
    pub fn load_range(spec: &Path) -> Result<Self> {
        super::data::load_ranged(spec, Self::load, |d| d.b, Self::slice)
    }

    /// Rollouts `from..from + count`, or `None` if the range leaves the dataset (or is empty).
    pub fn slice(&self, from: usize, count: usize) -> Option<Self> {
        let end = from.checked_add(count)?;
        if count == 0 || end > self.b {
            return None;
        }
        let (per_s, per_a, per_v) = (self.t * self.n * 6, self.t * 2, self.t * self.n);
        Some(Self {
            b: count,
            t: self.t,
            n: self.n,
            states: self.states[from * per_s..end * per_s].to_vec(),
            actions: self.actions[from * per_a..end * per_a].to_vec(),
            visible: self.visible[from * per_v..end * per_v].to_vec(),
        })
    }

    /// Appends `o` (same steps and boxes).
    pub fn extend(&mut self, o: BoxRollouts) -> Result<()> {
        if (o.t, o.n) != (self.t, self.n) {
            return Err(HostError::Input(
                "box datasets of different shapes cannot be combined".into(),
            ));
        }
        self.b += o.b;
        self.states.extend(o.states);
        self.actions.extend(o.actions);
        self.visible.extend(o.visible);
        Ok(())
    }

    /// The visible boxes of rollout `r` at step `t`, in box order.
    pub fn visible_at(&self, r: usize, t: usize) -> Vec<usize> {
        let o = (r * self.t + t) * self.n;
        (0..self.n)
            .filter(|&i| self.visible[o + i] != 0.0)
            .collect()
    }

    /// The states of the visible boxes of rollout `r` at step `t`, in box order.
    pub fn visible_states(&self, r: usize, t: usize) -> Vec<[f32; 6]> {
        self.visible_at(r, t)
            .iter()
            .map(|&i| {
                let mut b = [0f32; 6];
                b.copy_from_slice(self.state(r, t, i));
                b
            })
            .collect()
    }

    /// State of box `i` at step `t` of rollout `r`.
    pub fn state(&self, r: usize, t: usize, i: usize) -> &[f32] {
        let o = ((r * self.t + t) * self.n + i) * 6;
        &self.states[o..o + 6]
    }

    /// Action at step `t` of rollout `r`.
    pub fn action(&self, r: usize, t: usize) -> &[f32] {
        let o = (r * self.t + t) * 2;
        &self.actions[o..o + 2]
    }

    /// Mean and std of the visible boxes' states and of the actions over `rollouts`.
    pub fn norm(&self, rollouts: &[usize]) -> Result<Norm> {
        let mut s = [[0f64; 3]; 8];
        for &r in rollouts {
            for t in 0..self.t {
                for i in self.visible_at(r, t) {
                    for (k, v) in self.state(r, t, i).iter().enumerate() {
                        s[k][0] += *v as f64;
                        s[k][1] += (*v as f64) * (*v as f64);
                        s[k][2] += 1.0;
                    }
                }
                for (k, v) in self.action(r, t).iter().enumerate() {
                    s[6 + k][0] += *v as f64;
                    s[6 + k][1] += (*v as f64) * (*v as f64);
                    s[6 + k][2] += 1.0;
                }
            }
        }
        let stat = |a: [f64; 3]| {
            let c = a[2].max(1.0);
            let mean = a[0] / c;
            let std = (a[1] / c - mean * mean).max(0.0).sqrt();
            Stat {
                mean: mean as f32,
                std: if std > 0.0 { std as f32 } else { 1.0 },
            }
        };
        let mut norm = Norm {
            attr: Default::default(),
            state: Default::default(),
            action: Default::default(),
        };
        for a in &s[..6] {
            norm.state
                .push(stat(*a))
                .map_err(|_| HostError::Input("state statistics".into()))?;
        }
        for a in &s[6..] {
            norm.action
                .push(stat(*a))
                .map_err(|_| HostError::Input("action statistics".into()))?;
        }
        Ok(norm)
    }
}

/// The spec of a latent model for `cfg` (`propnet`: encoder L = `cfg.steps`; `in`: L = 1).
pub fn partial_spec(cfg: &TrainConfig, norm: Norm) -> Result<ModelSpec> {
    let shape = cfg.size.propnet_shape();
    let (latent, hidden): (u16, u16) = match cfg.size {
        Size::Published => (LATENT, 100),
        Size::Medium => (64, 64),
        Size::Compact => (32, 32),
        Size::Mcu | Size::Tiny => (8, 8),
    };
    let steps = match cfg.model {
        Arch::Propnet => cfg.steps,
        Arch::In => 1,
        Arch::Vanilla => {
            return Err(HostError::Input(
                "box: the latent model's encoder is in or propnet".into(),
            ))
        }
    };
    let one = [hidden];
    let roller: &[u16] = if cfg.roller_hidden.is_empty() {
        &one
    } else {
        &cfg.roller_hidden
    };
    Ok(ModelSpec::partial_obs(
        crate::synth::core_dims(crate::scene::Scene::Box),
        norm,
        steps,
        1,
        HISTORY as u8,
        latent,
        &shape,
        &shape,
        roller,
    )?)
}

/// Sets the roller's weights `w` (its layers of `spec`, in blob order: each layer's
/// `(n_in, n_out)` weights row-major by input, then its bias) so that it starts as the
/// identity on the newest latent of its window: the first `Z` units of the first hidden
/// layer take `z_t`, the next `Z` take `-z_t` (ReLU keeps each one's positive part), every
/// later hidden layer passes its first `2 Z` units on, and the output layer is their
/// difference, `relu(z) - relu(-z) = z`; the other units keep their random input weights and
/// have zero output weights.
fn identity_roller(spec: &ModelSpec, w: &mut [f32]) -> Result<()> {
    let (first, n) = spec.mlp_range(ROLLER);
    let layers = &spec.layers[first..first + n];
    let z = spec.latent_width();
    let newest = (spec.history as usize).saturating_sub(1) * z;
    if layers.len() < 2
        || layers[..layers.len() - 1]
            .iter()
            .any(|l| (l.n_out as usize) < 2 * z)
    {
        return Err(HostError::Input(format!(
            "--roller-identity: every hidden width must be at least 2 × the latent's {z}"
        )));
    }
    let mut off = 0;
    for (i, l) in layers.iter().enumerate() {
        let (ni, no) = (l.n_in as usize, l.n_out as usize);
        let (wl, rest) = w[off..].split_at_mut(ni * no);
        let bias = &mut rest[..no];
        off += ni * no + no;
        let last = i + 1 == layers.len();
        for k in 0..ni {
            let row = &mut wl[k * no..(k + 1) * no];
            if last {
                // Output: the first Z units minus the next Z; the other units' weights 0.
                row.iter_mut().for_each(|v| *v = 0.0);
                if k < z {
                    row[k] = 1.0;
                } else if k < 2 * z {
                    row[k - z] = -1.0;
                }
            } else {
                // The first 2 Z units' input weights: ±z_t (first layer) or a pass-through.
                for (u, v) in row.iter_mut().enumerate().take(2 * z) {
                    *v = match (i, u < z) {
                        (0, true) => f32::from(u8::from(k == newest + u)),
                        (0, false) => -f32::from(u8::from(k == newest + u - z)),
                        _ => f32::from(u8::from(k == u)),
                    };
                }
            }
        }
        let units = if last { no } else { 2 * z };
        bias[..units].iter_mut().for_each(|v| *v = 0.0);
    }
    Ok(())
}

/// Layers of `spec` before the roller's (the encoder's and the decoder's), and the floats
/// of their weights (each layer `(n_in + 1) n_out`, in blob order).
fn before_roller(spec: &ModelSpec) -> (usize, usize) {
    let (layers, _) = spec.mlp_range(ROLLER);
    let floats = spec.layers[..layers.min(spec.layers.len())]
        .iter()
        .map(|l| (l.n_in as usize + 1) * l.n_out as usize)
        .sum();
    (layers, floats)
}

/// The latent model's curves.
const BOX_CURVE: super::CurveLabels = super::CurveLabels {
    train: "training loss L_encode + λ L_forward / spread",
    valid: "validation L_encode + λ L_forward / spread",
    extra: "validation L_forward / latent spread",
};

/// Roller targets per sample: a sample is a window of `HISTORY + TARGETS` consecutive
/// frames, whose last `TARGETS` frames are each predicted from the `HISTORY` before them
/// and decoded (the encoder's work is shared by the overlapping windows).
pub const TARGETS: usize = 5;

/// Frames of a sample window.
const WINDOW: usize = HISTORY + TARGETS;

/// One batch: every sample's `WINDOW` frames `t - WINDOW + 1 ..= t` as graphs of their
/// visible boxes.
struct Frames {
    /// The frames' graphs, stacked.
    batch: Batch,
    /// Graph of every object `(objects)`.
    graph_of: Tensor<1, Int>,
    /// Objects of the decoded frames (the last `TARGETS` of each window) `(decoded objects)`.
    dec_rows: Tensor<1, Int>,
    /// Relations among the decoded frames' objects, re-indexed into `dec_rows` (its `x` is
    /// unused: the decoder's input is the encodings).
    dec_batch: Batch,
    /// Normalised actions `(samples, WINDOW * 2)`.
    actions: Tensor<2>,
    /// Samples.
    samples: usize,
    /// The metric loss's frame pairs, when it is on.
    pairs: Option<FramePairs>,
}

/// The metric loss's frame pairs `(a, b)` (frame index `sample * WINDOW + f`) and the
/// Chamfer distance of their visible boxes.
type FramePairs = (Tensor<1, Int>, Tensor<1, Int>, Tensor<1>);

/// Which frame pairs of a batch the metric loss compares.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Pairs {
    /// None (no metric loss).
    Off,
    /// Every pair.
    All,
    /// Pairs within each pair of sample windows (`2k`, `2k + 1`): one pile, as the planner
    /// compares piles (with grouped rollouts, one pile pushed two ways).
    SamePile,
}

/// Every pair of frames of `samples` (with [`Pairs::SamePile`], those within each pair of
/// windows) whose views are both non-empty, and the Chamfer distance between their visible
/// boxes (scene units).
fn frame_pairs(
    data: &BoxRollouts,
    samples: &[(usize, usize)],
    pairs: Pairs,
) -> (Vec<i64>, Vec<i64>, Vec<f32>) {
    let views: Vec<Vec<[f32; 6]>> = samples
        .iter()
        .flat_map(|&(r, t)| (0..WINDOW).map(move |f| (r, t + 1 - WINDOW + f)))
        .map(|(r, step)| data.visible_states(r, step))
        .collect();
    let (mut ia, mut ib, mut c) = (Vec::new(), Vec::new(), Vec::new());
    for a in 0..views.len() {
        for b in a + 1..views.len() {
            if pairs == Pairs::SamePile && a / (2 * WINDOW) != b / (2 * WINDOW) {
                continue;
            }
            let d = propnet_tasks::boxes::chamfer(&views[a], &views[b]);
            if d.is_finite() {
                ia.push(a as i64);
                ib.push(b as i64);
                c.push(d as f32);
            }
        }
    }
    (ia, ib, c)
}

/// The first step a sample window can end at.
const FIRST_END: usize = WINDOW - 1;

fn make_frames(
    data: &BoxRollouts,
    norm: &Norm,
    samples: &[(usize, usize)],
    metric: Pairs,
    device: &Device,
) -> Frames {
    let (mut x, mut gid, mut recv, mut send) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut dec_rows, mut drecv, mut dsend) = (Vec::new(), Vec::new(), Vec::new());
    let mut acts = Vec::new();
    let mut n = 0usize;
    let mut n_dec = 0usize;
    for (s, &(r, t)) in samples.iter().enumerate() {
        for f in 0..WINDOW {
            let step = t + 1 - WINDOW + f;
            let vis = data.visible_at(r, step);
            let base = n;
            let decoded = f >= HISTORY;
            for &i in &vis {
                for (v, st) in data.state(r, step, i).iter().zip(&norm.state) {
                    x.push((v - st.mean) / st.std);
                }
                gid.push((s * WINDOW + f) as i64);
                if decoded {
                    dec_rows.push(n as i64);
                }
                n += 1;
            }
            let m = vis.len();
            for i in 0..m {
                for j in 0..m {
                    recv.push((base + i) as i64);
                    send.push((base + j) as i64);
                    if decoded {
                        drecv.push((n_dec + i) as i64);
                        dsend.push((n_dec + j) as i64);
                    }
                }
            }
            if decoded {
                n_dec += m;
            }
            for (v, st) in data.action(r, step).iter().zip(&norm.action) {
                acts.push((v - st.mean) / st.std);
            }
        }
    }
    let ints = |v: Vec<i64>| {
        let l = v.len();
        Tensor::<1, Int>::from_data(TensorData::new(v, [l]), device)
    };
    let nr = recv.len();
    let ndr = drecv.len();
    let batch = Batch {
        x: Tensor::from_data(TensorData::new(x, [n, 6]), device),
        rel_attr: Tensor::zeros([nr, 1], device),
        recv: ints(recv),
        send: ints(send),
        n,
    };
    let dec_batch = Batch {
        x: Tensor::zeros([1, 1], device),
        rel_attr: Tensor::zeros([ndr, 1], device),
        recv: ints(drecv),
        send: ints(dsend),
        n: n_dec,
    };
    let actions = Tensor::from_data(TensorData::new(acts, [samples.len(), WINDOW * 2]), device);
    let pairs = (metric != Pairs::Off).then(|| {
        let (ia, ib, c) = frame_pairs(data, samples, metric);
        let nc = c.len();
        (
            ints(ia),
            ints(ib),
            Tensor::<1>::from_data(TensorData::new(c, [nc]), device),
        )
    });
    Frames {
        batch,
        graph_of: ints(gid),
        dec_rows: ints(dec_rows),
        dec_batch,
        actions,
        samples: samples.len(),
        pairs,
    }
}

/// Floor of the relative distances under the logarithm of [`metric_loss`]: 1 % of the
/// batch's mean distance.
const METRIC_LOG_FLOOR: f32 = 0.01;

/// The metric loss of a batch: over its frame pairs, the mean of
/// `(d_z / mean d_z - C / mean C)²`, `d_z` the L2 distance of the two latents and `C` the
/// Chamfer distance of their visible boxes: relative latent distances made those of the
/// piles, whatever the latents' scale. With `log`, the mean of
/// `(ln(d_z / mean d_z + ε) - ln(C / mean C + ε))²` ([`METRIC_LOG_FLOOR`] ε): each pair's
/// ratio counts, so the near pairs (the candidates a planner chooses among) weigh as much as
/// the far ones. Zero without pairs.
fn metric_loss(latents: Tensor<2>, pairs: &Option<FramePairs>, log: bool) -> Tensor<1> {
    let device = latents.device();
    match pairs {
        Some((ia, ib, c)) if c.dims()[0] > 0 => {
            let za = latents.clone().select(0, ia.clone());
            let zb = latents.select(0, ib.clone());
            let d = (za - zb)
                .powi_scalar(2)
                .sum_dim(1)
                .add_scalar(1e-12)
                .sqrt()
                .flatten::<1>(0, 1);
            let dn = d.clone() / d.mean().add_scalar(1e-12);
            let cn = c.clone() / c.clone().mean().add_scalar(1e-12);
            if log {
                let ld = dn.add_scalar(METRIC_LOG_FLOOR).log();
                let lc = cn.add_scalar(METRIC_LOG_FLOOR).log();
                (ld - lc).powi_scalar(2).mean()
            } else {
                (dn - cn).powi_scalar(2).mean()
            }
        }
        _ => Tensor::zeros([1], &device),
    }
}

/// The mean error of `d` under `loss`.
fn reduce(d: Tensor<2>, loss: Loss) -> Tensor<1> {
    match loss {
        Loss::L1 => d.abs().mean(),
        Loss::L2 => d.powi_scalar(2).mean(),
    }
}

/// The network of a selected blob's weights on `device` (validation).
fn eval_net(spec: &ModelSpec, selected: &AlignedBlob, device: &Device) -> Result<Net> {
    let w = propnet_core::blob::parse(selected.bytes())?.weights;
    Ok(Net::from_weights(spec, w, device))
}

/// The losses of a batch: `(L_encode, L_forward, latent spread, L_metric)`. `L_forward` is
/// the roller's mean error on the target latents; the spread is their mean |z - mean z|
/// (the training objective uses `L_forward / spread`, which shrinking the latents cannot
/// lower); `L_metric` is [`metric_loss`] (zero when the frames hold no pairs).
fn losses(
    net: &Net,
    spec: &ModelSpec,
    fr: &Frames,
    loss: Loss,
    metric_log: bool,
) -> (Tensor<1>, Tensor<1>, Tensor<1>, Tensor<1>) {
    let b = &fr.batch;
    let enc = propnet_module(net, spec, ENCODER, spec.steps as usize, b.x.clone(), b);
    let z = enc.dims()[1];
    let ns = fr.samples;
    let frames = Tensor::<2>::zeros([ns * WINDOW, z], &enc.device()).select_assign(
        0,
        fr.graph_of.clone(),
        enc.clone(),
        IndexingUpdateOp::Add,
    );
    let metric = metric_loss(frames.clone(), &fr.pairs, metric_log);
    let lat = frames.reshape([ns, WINDOW * z]);
    // Every target frame j of every window: [z_{j-H}..z_{j-1}, a_{j-H}..a_{j-1}] -> z_j.
    let mut inputs = Vec::new();
    let mut targets = Vec::new();
    for j in HISTORY..WINDOW {
        let hist = lat.clone().slice([0..ns, (j - HISTORY) * z..j * z]);
        let acts = fr.actions.clone().slice([0..ns, (j - HISTORY) * 2..j * 2]);
        inputs.push(Tensor::cat(vec![hist, acts], 1));
        targets.push(lat.clone().slice([0..ns, j * z..(j + 1) * z]));
    }
    let pred = mlp_forward(net, spec, ROLLER, Tensor::cat(inputs, 0));
    let target = Tensor::cat(targets, 0);
    let dec_x = b.x.clone().select(0, fr.dec_rows.clone());
    let dec_in = enc.select(0, fr.dec_rows.clone());
    let dec = propnet_module(
        net,
        spec,
        DECODER,
        spec.decoder_steps as usize,
        dec_in,
        &fr.dec_batch,
    );
    let spread = {
        let m = target.clone().mean_dim(0);
        (target.clone() - m).abs().mean()
    };
    (
        reduce(dec - dec_x, loss),
        reduce(pred - target, loss),
        spread,
        metric,
    )
}

/// Trains the latent model per `cfg` (scene `box`), writing the best blob (by the validation
/// loss `L_encode + λ L_forward / spread`) to `out` and checkpoints to `<out>.ckpt/`.
pub fn train_partial(
    cfg: TrainConfig,
    out: &Path,
    resume: bool,
    progress: bool,
) -> Result<TrainState> {
    if cfg.unroll > 1 && cfg.init.is_none() {
        return Err(HostError::Input(
            "box --unroll: the roller is fine-tuned on the latents of an --init model's encoder"
                .into(),
        ));
    }
    let dir = ckpt_dir(out);
    let mut data = BoxRollouts::load_range(
        cfg.data
            .first()
            .ok_or_else(|| HostError::Input("no --data".into()))?,
    )?;
    for p in &cfg.data[1..] {
        data.extend(BoxRollouts::load_range(p)?)?;
    }
    let valid_file = cfg
        .valid
        .as_ref()
        .map(|v| BoxRollouts::load_range(v))
        .transpose()?;
    let (train_idx, valid_idx) = super::split(data.b, valid_file.as_ref().map(|v| v.b), &cfg);
    let valid_data = valid_file.unwrap_or_else(|| data.clone());
    if train_idx.is_empty() || valid_idx.is_empty() {
        return Err(HostError::Input(
            "box training needs training and validation rollouts".into(),
        ));
    }
    let norm = data.norm(&train_idx)?;
    let spec = partial_spec(&cfg, norm)?;
    // Fine-tuning keeps the initial blob's normalisation (its weights were trained for it).
    let init_blob = cfg
        .init
        .as_ref()
        .map(|p| AlignedBlob::read(p))
        .transpose()?;
    let init = match (&cfg.init, &init_blob) {
        (Some(p), Some(blob)) => {
            let s = blob.model()?.spec().clone();
            let w = propnet_core::blob::parse(blob.bytes())?.weights.to_vec();
            let (n, floats) = before_roller(&s);
            let same_modules = s.kind == spec.kind
                && s.dims == spec.dims
                && s.mlps.get(..ROLLER) == spec.mlps.get(..ROLLER)
                && s.layers[..n] == spec.layers[..n.min(spec.layers.len())];
            let keep = s.layers == spec.layers || cfg.roller_hidden.is_empty();
            if same_modules && keep && cfg.roller_identity {
                return Err(HostError::Input(
                    "--roller-identity: only a roller of another shape (--roller-hidden) starts afresh".into(),
                ));
            }
            if same_modules && keep {
                // The init blob's model, its roller included (whatever its widths).
                Some((s, w))
            } else if same_modules && cfg.unroll > 1 {
                // A roller of another shape: the init blob's encoder and decoder (and its
                // normalisation), a seeded random roller.
                let mut fresh = spec.clone();
                fresh.norm = s.norm.clone();
                fresh.relations = s.relations;
                let mut w2 = w[..floats].to_vec();
                w2.extend_from_slice(&crate::synth::random_weights(&fresh, cfg.seed)[floats..]);
                if cfg.roller_identity {
                    identity_roller(&fresh, &mut w2[floats..])?;
                }
                Some((fresh, w2))
            } else {
                return Err(HostError::Input(format!(
                    "--init {}: its model is not the config's (only the roller may differ, with --unroll > 1)",
                    p.display()
                )));
            }
        }
        _ => None,
    };
    let spec = init.as_ref().map_or(spec, |(s, _)| s.clone());
    let device = Device::flex().autodiff();
    // A copy of the initial weights only where they start an average.
    let init_weights = init
        .as_ref()
        .filter(|_| cfg.average > 0.0 && !resume)
        .map(|(_, w)| w.clone());
    let fresh = || match init {
        Some((_, w)) => w,
        None => crate::synth::random_weights(&spec, cfg.seed),
    };
    let (net, state, optim) = super::start_run(&dir, &cfg, &spec, resume, fresh, &device)?;
    let plain = Device::flex();
    let average = super::start_average(&dir, &cfg, &state, resume, init_weights)?;
    let run = super::epochs::Run {
        cfg: &cfg,
        dir: &dir,
        out,
        spec: &spec,
        labels: if cfg.unroll > 1 {
            &ROLLER_CURVE
        } else {
            &BOX_CURVE
        },
        progress,
    };
    if let (true, Some(blob)) = (cfg.unroll > 1, &init_blob) {
        // The encoder is the init blob's, frozen: every frame is encoded once, as the
        // core's engine encodes at planning time.
        let model = blob.model()?;
        let train = Latents::encode(&model, &data, &train_idx, progress)?;
        let valid = Latents::encode(&model, &valid_data, &valid_idx, progress)?;
        let mut vrng = Rng::new(cfg.seed ^ 0x5011);
        let valid_windows = (0..VALID_WINDOWS)
            .map(|_| valid.window(cfg.unroll, &mut vrng))
            .collect::<Result<Vec<_>>>()?;
        let mut trainee = RollerTune {
            cfg: &cfg,
            spec: &spec,
            train,
            valid,
            valid_windows,
            device: &device,
            plain: &plain,
        };
        return super::epochs::run_epochs(run, net, state, optim, average, &mut trainee);
    }
    // Fixed validation samples (the selection criterion's).
    let mut vrng = Rng::new(cfg.seed ^ 0x7A11);
    let metric = cfg.metric_weight > 0.0;
    let valid_batches: Vec<Vec<(usize, usize)>> = (0..16)
        .map(|_| {
            draw_samples(
                &valid_data,
                &valid_idx,
                cfg.batch.max(8),
                metric,
                1,
                &mut vrng,
            )
        })
        .collect();
    let mut trainee = Latent {
        cfg: &cfg,
        spec: &spec,
        data: &data,
        train_idx: &train_idx,
        device: &device,
        lambda: cfg.forward_weight,
        valid_data: &valid_data,
        valid_batches: &valid_batches,
        plain: &plain,
    };
    super::epochs::run_epochs(run, net, state, optim, average, &mut trainee)
}

/// `n` sample windows `(rollout, last step)` from `rollouts`; with `paired`, every second
/// window is from the rollout of the one before it (so the metric loss sees frames of one
/// pile at distant steps), or, with groups of `group` > 1 rollouts sharing a pile, from
/// another rollout of its group at the same step (one pile pushed two ways, as the planner
/// compares them); otherwise each from any rollout.
fn draw_samples(
    data: &BoxRollouts,
    rollouts: &[usize],
    n: usize,
    paired: bool,
    group: usize,
    rng: &mut Rng,
) -> Vec<(usize, usize)> {
    let mut out: Vec<(usize, usize)> = Vec::with_capacity(n);
    for k in 0..n {
        let prev = out.last().copied().filter(|_| paired && k % 2 == 1);
        if let (Some((r, t)), true) = (prev, group > 1) {
            let other = (r % group + 1 + rng.next_u64() as usize % (group - 1)) % group;
            let r2 = r - r % group + other;
            out.push((if rollouts.contains(&r2) { r2 } else { r }, t));
            continue;
        }
        // Rollout, then step (the order of the draws is part of a run's sample stream).
        let r = match prev {
            Some((r, _)) => r,
            None => rollouts[rng.next_u64() as usize % rollouts.len()],
        };
        out.push((
            r,
            FIRST_END + rng.next_u64() as usize % (data.t - FIRST_END),
        ));
    }
    out
}

/// The latent model's part in the epoch loop: `L_encode + λ L_forward / spread` on sampled
/// windows, validated on fixed validation windows (criterion and plateau alike).
struct Latent<'a> {
    cfg: &'a TrainConfig,
    spec: &'a ModelSpec,
    data: &'a BoxRollouts,
    train_idx: &'a [usize],
    device: &'a Device,
    lambda: f32,
    valid_data: &'a BoxRollouts,
    valid_batches: &'a [Vec<(usize, usize)>],
    plain: &'a Device,
}

impl super::epochs::Trainee for Latent<'_> {
    const UNIT: &'static str = "samples";
    const CRITERION: &'static str = "validation";

    fn batch_loss(&mut self, net: &Net, rng: &mut Rng) -> Result<Tensor<1>> {
        let metric = self.cfg.metric_weight > 0.0;
        let samples = draw_samples(
            self.data,
            self.train_idx,
            self.cfg.batch,
            metric,
            self.cfg.pair_group,
            rng,
        );
        // Grouped rollouts: the metric compares one pile pushed two ways, not other piles.
        let pairs = match (metric, self.cfg.pair_group > 1) {
            (false, _) => Pairs::Off,
            (true, false) => Pairs::All,
            (true, true) => Pairs::SamePile,
        };
        let fr = make_frames(self.data, &self.spec.norm, &samples, pairs, self.device);
        let (le, lf, spread, lm) = losses(net, self.spec, &fr, self.cfg.loss, self.cfg.metric_log);
        let loss = le + (lf / spread.add_scalar(1e-12)).mul_scalar(self.lambda);
        Ok(if metric {
            loss + lm.mul_scalar(self.cfg.metric_weight)
        } else {
            loss
        })
    }

    fn validate(
        &mut self,
        _raw: &[f32],
        selected: &AlignedBlob,
        _rng: &mut Rng,
    ) -> Result<super::epochs::Validation> {
        let eval_net = eval_net(self.spec, selected, self.plain)?;
        let (mut ve, mut vf, mut vs, mut vm) = (0.0, 0.0, 0.0, 0.0);
        let k = self.valid_batches.len() as f64;
        let metric = self.cfg.metric_weight > 0.0;
        for vb in self.valid_batches {
            let pairs = if metric { Pairs::All } else { Pairs::Off };
            let fr = make_frames(self.valid_data, &self.spec.norm, vb, pairs, self.plain);
            let (le, lf, sp, lm) = losses(
                &eval_net,
                self.spec,
                &fr,
                self.cfg.loss,
                self.cfg.metric_log,
            );
            ve += le.into_scalar::<f32>() as f64 / k;
            vf += lf.into_scalar::<f32>() as f64 / k;
            vs += sp.into_scalar::<f32>() as f64 / k;
            vm += lm.into_scalar::<f32>() as f64 / k;
        }
        let val = ve + self.lambda as f64 * vf / vs.max(1e-12) + self.cfg.metric_weight as f64 * vm;
        let val = if val.is_finite() { val } else { 1e30 };
        let rel = vf / vs.max(1e-12);
        // The validation loss is both the selection criterion and the plateau signal.
        Ok(super::epochs::Validation {
            select: val,
            plateau: val,
            column: rel,
            describe: Box::new(move |best| {
                format!(
                    "valid L_encode {ve:.5}  L_forward {vf:.5} ({rel:.3} of the latents' spread {vs:.5})  L_metric {vm:.5}  best {best:.5}"
                )
            }),
        })
    }
}

/// The roller fine-tuning's curves.
const ROLLER_CURVE: super::CurveLabels = super::CurveLabels {
    train: "training open-loop L_forward / spread",
    valid: "validation open-loop L_forward / spread",
    extra: "validation open-loop L_forward / spread, last prediction",
};

/// Fixed validation windows of the roller fine-tuning.
const VALID_WINDOWS: usize = 256;

/// Every frame's latent under a fixed encoder and every step's normalised action, for the
/// rollouts the roller is fine-tuned or validated on.
struct Latents {
    /// Rollouts.
    b: usize,
    /// Steps per rollout.
    t: usize,
    /// Latent width.
    z: usize,
    /// Latents `(b, t, z)`.
    latent: Vec<f32>,
    /// Normalised actions `(b, t, 2)`.
    action: Vec<f32>,
    /// Mean |z - mean z| over every latent (what the roller's error is relative to).
    spread: f32,
}

impl Latents {
    /// Encodes rollouts `idx` of `data` with `model`'s encoder (the core's engine, as at
    /// planning time); the actions normalised by the model's statistics.
    fn encode(
        model: &propnet_core::Model<'_>,
        data: &BoxRollouts,
        idx: &[usize],
        progress: bool,
    ) -> Result<Self> {
        let z = model.spec().latent_width();
        let norm = &model.spec().norm;
        let bar = crate::progress::bar(idx.len() as u64, "encoding frames", progress);
        let per = crate::dataset::parallel_map(idx.len(), &bar, |k| -> Result<Vec<f32>> {
            let r = idx[k];
            let mut ws = crate::run::boxed_workspace::<
                { crate::scene::BOX_N },
                { crate::scene::BOX_R },
                { crate::run::BOX_F },
            >();
            let mut engine = propnet_core::Engine::new(model.clone(), &mut ws)?;
            let mut out = Vec::with_capacity(data.t * z);
            for t in 0..data.t {
                let g = propnet_tasks::boxes::graph(&data.visible_states(r, t))?;
                out.extend_from_slice(engine.encode(&g)?.latent);
            }
            Ok(out)
        });
        bar.finish_and_clear();
        let mut latent = Vec::with_capacity(idx.len() * data.t * z);
        for l in per {
            latent.extend(l?);
        }
        let mut action = Vec::with_capacity(idx.len() * data.t * 2);
        for &r in idx {
            for t in 0..data.t {
                for (v, st) in data.action(r, t).iter().zip(&norm.action) {
                    action.push((v - st.mean) / st.std);
                }
            }
        }
        let frames = (latent.len() / z.max(1)).max(1);
        let mut mean = vec![0f64; z];
        for row in latent.chunks_exact(z) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += *v as f64 / frames as f64;
            }
        }
        let dev: f64 = latent
            .chunks_exact(z)
            .flat_map(|row| row.iter().zip(&mean).map(|(v, m)| (*v as f64 - m).abs()))
            .sum();
        Ok(Self {
            b: idx.len(),
            t: data.t,
            z,
            latent,
            action,
            spread: (dev / (frames * z) as f64) as f32,
        })
    }

    /// A random window for `k` open-loop predictions: (rollout, last observed step `t0`),
    /// `t0` in `HISTORY - 1 ..= t - 1 - k`.
    fn window(&self, k: usize, rng: &mut Rng) -> Result<(usize, usize)> {
        if self.b == 0 || self.t < HISTORY + k {
            return Err(HostError::Input(format!(
                "--unroll {k}: rollouts of {} steps leave no window of {HISTORY} observed frames and {k} predictions",
                self.t
            )));
        }
        let starts = self.t - HISTORY - k + 1;
        Ok((
            rng.next_u64() as usize % self.b,
            HISTORY - 1 + rng.next_u64() as usize % starts,
        ))
    }

    /// Tensors of `windows` for `k` predictions: the observed latents `(n, HISTORY * z)`,
    /// the actions `(n, (HISTORY + k - 1) * 2)` from the window's first, the targets
    /// `(n, k * z)`.
    fn tensors(
        &self,
        windows: &[(usize, usize)],
        k: usize,
        device: &Device,
    ) -> (Tensor<2>, Tensor<2>, Tensor<2>) {
        let (z, n) = (self.z, windows.len());
        let na = HISTORY + k - 1;
        let (mut hist, mut acts, mut target) = (Vec::new(), Vec::new(), Vec::new());
        for &(r, t0) in windows {
            let first = t0 + 1 - HISTORY;
            let row = |t: usize| (r * self.t + t) * z;
            hist.extend_from_slice(&self.latent[row(first)..row(t0 + 1)]);
            target.extend_from_slice(&self.latent[row(t0 + 1)..row(t0 + 1 + k)]);
            let a = (r * self.t + first) * 2;
            acts.extend_from_slice(&self.action[a..a + na * 2]);
        }
        let t2 = |v: Vec<f32>, w: usize| Tensor::<2>::from_data(TensorData::new(v, [n, w]), device);
        (t2(hist, HISTORY * z), t2(acts, na * 2), t2(target, k * z))
    }
}

/// The roller's `k` open-loop predictions from each window (each prediction fed back as the
/// newest latent, the recorded actions), and their errors: `(mean over the predictions,
/// the last one's)`, each the mean error (`loss`) divided by `spread`.
fn open_loop(
    net: &Net,
    spec: &ModelSpec,
    (hist, acts, target): (Tensor<2>, Tensor<2>, Tensor<2>),
    k: usize,
    z: usize,
    spread: f32,
    loss: Loss,
) -> (Tensor<1>, Tensor<1>) {
    let n = hist.dims()[0];
    let mut window = hist;
    let mut total = Tensor::<1>::zeros([1], &window.device());
    let mut last = total.clone();
    for j in 0..k {
        // [z_{t-H+1..=t}, a_{t-H+1..=t}] -> z_{t+1}, as the one-step loss and the planner.
        let a = acts.clone().slice([0..n, j * 2..(j + HISTORY) * 2]);
        let pred = mlp_forward(net, spec, ROLLER, Tensor::cat(vec![window.clone(), a], 1));
        let err = reduce(
            pred.clone() - target.clone().slice([0..n, j * z..(j + 1) * z]),
            loss,
        );
        total = total + err.clone();
        last = err;
        window = Tensor::cat(vec![window.slice([0..n, z..HISTORY * z]), pred], 1);
    }
    let s = 1.0 / spread.max(1e-12);
    (total.mul_scalar(s / k as f32), last.mul_scalar(s))
}

/// The roller fine-tuning (`--unroll k` > 1 with `--init`): the encoder and decoder are the
/// init blob's (their weights get no gradient), every frame's latent is encoded once, and
/// the roller is trained on `k` open-loop predictions from `HISTORY` observed latents (the
/// recorded actions), the loss the mean over the predictions of their error relative to the
/// latents' spread; the planner rolls it out that way to the episode's end. Validated (and
/// selected) on fixed windows of the validation rollouts.
struct RollerTune<'a> {
    cfg: &'a TrainConfig,
    spec: &'a ModelSpec,
    train: Latents,
    valid: Latents,
    valid_windows: Vec<(usize, usize)>,
    device: &'a Device,
    plain: &'a Device,
}

impl super::epochs::Trainee for RollerTune<'_> {
    const UNIT: &'static str = "windows";
    const CRITERION: &'static str = "validation open-loop error";

    fn batch_loss(&mut self, net: &Net, rng: &mut Rng) -> Result<Tensor<1>> {
        let k = self.cfg.unroll;
        let windows = (0..self.cfg.batch)
            .map(|_| self.train.window(k, rng))
            .collect::<Result<Vec<_>>>()?;
        let t = self.train.tensors(&windows, k, self.device);
        let (mean, _) = open_loop(
            net,
            self.spec,
            t,
            k,
            self.train.z,
            self.train.spread,
            self.cfg.loss,
        );
        Ok(mean)
    }

    fn validate(
        &mut self,
        _raw: &[f32],
        selected: &AlignedBlob,
        _rng: &mut Rng,
    ) -> Result<super::epochs::Validation> {
        let eval_net = eval_net(self.spec, selected, self.plain)?;
        let k = self.cfg.unroll;
        let t = self.valid.tensors(&self.valid_windows, k, self.plain);
        // The training latents' spread: one scale for both curves.
        let (mean, last) = open_loop(
            &eval_net,
            self.spec,
            t,
            k,
            self.valid.z,
            self.train.spread,
            self.cfg.loss,
        );
        let mean = mean.into_scalar::<f32>() as f64;
        let last = last.into_scalar::<f32>() as f64;
        let val = if mean.is_finite() { mean } else { 1e30 };
        Ok(super::epochs::Validation {
            select: val,
            plateau: val,
            column: last,
            describe: Box::new(move |best| {
                format!("valid open-loop error {mean:.5} of the latents' spread (last prediction {last:.5})  best {best:.5}")
            }),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `--roller-identity`: the fresh roller predicts the newest latent of its window, bit
    /// for bit, whatever the other latents and the actions; too narrow a roller is refused.
    #[test]
    fn an_identity_roller_predicts_the_newest_latent() {
        use crate::scene::Scene;
        let dims = crate::synth::core_dims(Scene::Box);
        let shape = propnet_core::blob::PropNetShape {
            obj_enc: &[11, 10],
            rel_enc: &[13, 12],
            effect: 9,
            predictor: &[8],
        };
        let z = 6;
        let spec = |hidden: &[u16]| {
            ModelSpec::partial_obs(
                dims,
                crate::synth::unit_norm(dims),
                2,
                1,
                3,
                z,
                &shape,
                &shape,
                hidden,
            )
            .unwrap()
        };
        let s = spec(&[14, 12]);
        let mut w = crate::synth::random_weights(&s, 9);
        let (_, floats) = before_roller(&s);
        identity_roller(&s, &mut w[floats..]).unwrap();
        let blob = crate::blobio::encode(&s, &w).unwrap();
        let model = blob.model().unwrap();
        let mut ws = crate::run::boxed_workspace::<4, 16, 4096>();
        let mut engine = propnet_core::Engine::new(model, &mut ws).unwrap();
        let z = z as usize;
        let latents: Vec<f32> = (0..3 * z).map(|i| (i as f32 * 0.37 - 2.9) * 1.3).collect();
        let actions: Vec<f32> = (0..6).map(|i| 40.0 * i as f32 - 300.0).collect();
        let out = engine.roll(&latents, &actions).unwrap();
        assert_eq!(out, &latents[2 * z..]);
        let narrow = spec(&[14, 11]);
        let mut w = crate::synth::random_weights(&narrow, 9);
        let (_, floats) = before_roller(&narrow);
        assert!(identity_roller(&narrow, &mut w[floats..]).is_err());
    }

    /// The metric loss of three pairs of 1-d latents whose distances are `d` (three
    /// disjoint pairs, so each distance is free) and whose Chamfer distances are `c`.
    fn loss(d: [f32; 3], c: [f32; 3], log: bool) -> f32 {
        let device = Device::default();
        let z = vec![0.0, d[0], 0.0, d[1], 0.0, d[2]];
        let latents = Tensor::<2>::from_data(TensorData::new(z, [6, 1]), &device);
        let ints = |v: Vec<i64>| Tensor::<1, Int>::from_data(TensorData::new(v, [3]), &device);
        let pairs = Some((
            ints(vec![0, 2, 4]),
            ints(vec![1, 3, 5]),
            Tensor::<1>::from_data(TensorData::new(c.to_vec(), [3]), &device),
        ));
        metric_loss(latents, &pairs, log).into_scalar::<f32>()
    }

    /// Both forms are zero when the latent distances are proportional to the Chamfer ones,
    /// blind to the latents' scale, and positive when a pair is ranked wrongly.
    #[test]
    fn the_metric_loss_ties_relative_latent_distances_to_the_piles() {
        for log in [false, true] {
            assert!(
                loss([1.0, 3.0, 2.0], [2.0, 6.0, 4.0], log) < 1e-6,
                "log {log}"
            );
            let wrong = loss([1.0, 3.0, 2.0], [6.0, 2.0, 4.0], log);
            assert!(wrong > 0.05, "log {log}: {wrong}");
            let scaled = loss([10.0, 30.0, 20.0], [6.0, 2.0, 4.0], log);
            assert!(
                (scaled - wrong).abs() < 1e-5 * wrong,
                "log {log}: {scaled} vs {wrong}"
            );
        }
    }

    /// The log form weighs the near pair's error: the same factor-2 error on the nearest
    /// pair costs it more, relative to the same error on the farthest pair, than it costs the
    /// plain form.
    #[test]
    fn the_log_metric_weighs_near_pairs_as_much_as_far_ones() {
        let c = [1.0, 10.0, 9.0];
        // The nearest pair at twice its distance, or the farthest at twice its.
        let near = |log| loss([2.0, 10.0, 9.0], c, log);
        let far = |log| loss([1.0, 20.0, 9.0], c, log);
        assert!(near(true) / far(true) > 2.0 * near(false) / far(false));
    }
}
