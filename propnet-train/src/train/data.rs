//! Training data of the dynamics scenes: rollouts in memory, normalisation statistics,
//! the train/validation split and batches of graphs.

use super::model::Batch;
use crate::error::{HostError, Result};
use crate::scene::{self, Scene};
use crate::tensors::TensorFile;
use burn::tensor::{Device, Int, Tensor, TensorData};
use propnet_core::blob::{Norm, Stat};
use propnet_tasks::Rng;
use std::path::Path;

/// Rollouts of one dynamics scene: `states (B, T, n, 4)`, attributes `(B, n, A)`,
/// actions `(B, T, n, 2)` (rope) or none.
#[derive(Debug, Clone)]
pub struct Rollouts {
    /// The scene.
    pub scene: Scene,
    /// Rollouts.
    pub b: usize,
    /// Steps per rollout.
    pub t: usize,
    /// Objects.
    pub n: usize,
    /// States.
    pub states: Vec<f32>,
    /// Attributes per rollout.
    pub attrs: Vec<f32>,
    /// Actions per step, or empty.
    pub actions: Vec<f32>,
}

impl Rollouts {
    /// Loads a dataset in the reference layout (also the compact `cradle_train_extra`).
    pub fn load(path: &Path, scene: Scene) -> Result<Self> {
        let f = TensorFile::read(path)?;
        let dims = scene.dims();
        if scene == Scene::Cradle && f.get("ball_positions").is_ok() {
            return Self::from_compact_cradle(&f);
        }
        let s = f.get_rank("states", 4)?;
        let (b, t, n) = (s.shape[0], s.shape[1], s.shape[2]);
        if s.shape[3] != dims.state {
            return Err(HostError::Tensors {
                path: f.path.clone(),
                what: format!("states {:?}: not 4 features", s.shape),
            });
        }
        let a = f.get("attrs")?;
        let attrs = match a.shape.as_slice() {
            [nn, k] if *nn == n && *k == dims.attr => {
                (0..b).flat_map(|_| a.data.iter().copied()).collect()
            }
            [bb, nn, k] if *bb == b && *nn == n && *k == dims.attr => a.data.clone(),
            _ => {
                return Err(HostError::Tensors {
                    path: f.path.clone(),
                    what: format!("attrs {:?} do not fit", a.shape),
                })
            }
        };
        let actions = if dims.action > 0 {
            f.get_rank("actions", 4)?.data.clone()
        } else {
            Vec::new()
        };
        Ok(Self {
            scene,
            b,
            t,
            n,
            states: s.data.clone(),
            attrs,
            actions,
        })
    }

    /// The compact cradle layout (`ball_positions (B, T, 5, 2)`) in the reference layout.
    pub(crate) fn from_compact_cradle(f: &TensorFile) -> Result<Self> {
        let bp = f.get_rank("ball_positions", 4)?;
        let (b, t, nb) = (bp.shape[0], bp.shape[1], bp.shape[2]);
        let c = propnet_tasks::Cradle::new(
            propnet_tasks::CradleParams {
                balls: nb,
                ..Default::default()
            },
            0.0,
        );
        let mut states = Vec::with_capacity(b * t * 2 * nb * 4);
        for i in 0..b {
            states.extend(c.to_states(&bp.data[i * t * nb * 2..(i + 1) * t * nb * 2], t));
        }
        let attrs = (0..b)
            .flat_map(|_| {
                (0..2 * nb).flat_map(move |k| if k < nb { [1.0, 0.0] } else { [0.0, 1.0] })
            })
            .collect();
        Ok(Self {
            scene: Scene::Cradle,
            b,
            t,
            n: 2 * nb,
            states,
            attrs,
            actions: Vec::new(),
        })
    }

    /// Loads `FILE`, `FILE:FROM` or `FILE:FROM:COUNT` (the rollouts `FROM..FROM + COUNT` of
    /// the dataset, to its end without a count), so that a split of a dataset can be trained
    /// on while the rest stays held out. A range past the dataset's end is an error.
    pub fn load_range(spec: &Path, scene: Scene) -> Result<Self> {
        load_ranged(spec, |p| Self::load(p, scene), |d| d.b, Self::slice)
    }

    /// Rollouts `from..from + count`, or `None` if the range leaves the dataset (or is empty).
    pub fn slice(&self, from: usize, count: usize) -> Option<Self> {
        let end = from.checked_add(count)?;
        if count == 0 || end > self.b {
            return None;
        }
        let per_s = self.t * self.n * 4;
        let per_a = self.n * self.scene.dims().attr;
        let per_u = if self.actions.is_empty() {
            0
        } else {
            self.t * self.n * 2
        };
        Some(Self {
            scene: self.scene,
            b: count,
            t: self.t,
            n: self.n,
            states: self.states[from * per_s..end * per_s].to_vec(),
            attrs: self.attrs[from * per_a..end * per_a].to_vec(),
            actions: self.actions[from * per_u..end * per_u].to_vec(),
        })
    }

    /// Appends the rollouts of `o` (same scene and shape).
    pub fn extend(&mut self, o: Rollouts) -> Result<()> {
        if (o.scene, o.t, o.n) != (self.scene, self.t, self.n) {
            return Err(HostError::Input(
                "datasets of different shapes cannot be combined".into(),
            ));
        }
        self.b += o.b;
        self.states.extend(o.states);
        self.attrs.extend(o.attrs);
        self.actions.extend(o.actions);
        Ok(())
    }

    /// State of object `i` at step `t` of rollout `r`.
    pub fn state(&self, r: usize, t: usize, i: usize) -> &[f32] {
        let o = ((r * self.t + t) * self.n + i) * 4;
        &self.states[o..o + 4]
    }

    /// Attributes of rollout `r`, `(n, A)`.
    pub fn attrs_of(&self, r: usize) -> &[f32] {
        let a = self.scene.dims().attr;
        &self.attrs[r * self.n * a..(r + 1) * self.n * a]
    }

    /// Actions of rollout `r`, `(T, n, 2)`, or empty.
    pub fn actions_of(&self, r: usize) -> &[f32] {
        if self.actions.is_empty() {
            return &[];
        }
        let per = self.t * self.n * 2;
        &self.actions[r * per..(r + 1) * per]
    }

    /// Per-feature mean and std over the given rollouts (every step and object), the
    /// authors' statistics; a zero std becomes 1.
    pub fn norm(&self, rollouts: &[usize]) -> Norm {
        let d = self.scene.dims();
        let stat = |vals: &mut dyn Iterator<Item = f32>| {
            let (mut s, mut s2, mut c) = (0f64, 0f64, 0f64);
            for v in vals {
                s += v as f64;
                s2 += (v as f64) * (v as f64);
                c += 1.0;
            }
            let mean = s / c.max(1.0);
            let var = (s2 / c.max(1.0) - mean * mean).max(0.0);
            let std = var.sqrt();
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
        for k in 0..d.attr {
            let mut it = rollouts
                .iter()
                .flat_map(|&r| self.attrs_of(r).chunks_exact(d.attr).map(move |a| a[k]));
            let _ = norm.attr.push(stat(&mut it));
        }
        for k in 0..d.state {
            let mut it = rollouts.iter().flat_map(|&r| {
                (0..self.t * self.n).map(move |j| self.states[(r * self.t * self.n + j) * 4 + k])
            });
            let _ = norm.state.push(stat(&mut it));
        }
        for k in 0..d.action {
            let mut it = rollouts
                .iter()
                .flat_map(|&r| self.actions_of(r).chunks_exact(2).map(move |a| a[k]));
            let _ = norm.action.push(stat(&mut it));
        }
        norm
    }

    /// The scene's relations `(receiver, sender, attributes)` for this object count (`graph`
    /// chooses the rope's; the cradle has one graph).
    pub fn relations(&self, graph: scene::RopeGraph) -> Result<Vec<(usize, usize, Vec<f32>)>> {
        Ok(match self.scene {
            Scene::Cradle => scene::cradle_relations()
                .map(|(r, s)| (r, s, vec![0.0]))
                .collect(),
            Scene::Rope => scene::rope_relations_list(self.n - 2, graph)
                .map(|(r, s, t)| {
                    let mut a = vec![0.0; 3];
                    a[t] = 1.0;
                    (r, s, a)
                })
                .collect(),
            Scene::Box => return Err(HostError::Input("box is not a dynamics scene".into())),
        })
    }
}

/// One training sample: rollout and step (predict `t + 1` from `t`).
pub type Sample = (usize, usize);

/// At most this many one-step validation samples per epoch.
pub const VALID_SAMPLES: usize = 4096;

/// The one-step validation samples: every (rollout, step) pair of the rollouts `valid_idx`
/// (steps `0..t - 1`), or every `stride`-th pair in order where there are more than
/// [`VALID_SAMPLES`]. They do not depend on the seed, so the validation loss of two runs on
/// one split compares.
pub fn valid_samples(valid_idx: &[usize], t: usize) -> Vec<Sample> {
    let steps = t.saturating_sub(1);
    let total = valid_idx.len() * steps;
    let stride = total.div_ceil(VALID_SAMPLES).max(1);
    (0..total)
        .step_by(stride)
        .map(|k| (valid_idx[k / steps], k % steps))
        .collect()
}

/// Builds a batch of graphs for `samples`; `noise` is the std of Gaussian noise added to
/// the normalised input states (0 for none). Returns the batch and the normalised target
/// velocities `(objects, 2)`.
pub fn make_batch(
    data: &Rollouts,
    rels: &[(usize, usize, Vec<f32>)],
    norm: &Norm,
    samples: &[Sample],
    noise: f32,
    rng: &mut Rng,
    device: &Device,
) -> (Batch, Tensor<2>) {
    let d = data.scene.dims();
    let width = d.attr + d.state + d.action;
    let n = data.n;
    let mut x = Vec::with_capacity(samples.len() * n * width);
    let mut y = Vec::with_capacity(samples.len() * n * 2);
    let (mut recv, mut send, mut ra) = (Vec::new(), Vec::new(), Vec::new());
    for (g, &(r, t)) in samples.iter().enumerate() {
        let attrs = data.attrs_of(r);
        let acts = data.actions_of(r);
        for i in 0..n {
            for k in 0..d.attr {
                let s = norm.attr[k];
                x.push((attrs[i * d.attr + k] - s.mean) / s.std);
            }
            let st = data.state(r, t, i);
            for (sv, s) in st.iter().zip(&norm.state) {
                let mut v = (sv - s.mean) / s.std;
                if noise > 0.0 {
                    v += noise * rng.normal() as f32;
                }
                x.push(v);
            }
            for k in 0..d.action {
                let s = norm.action[k];
                x.push((acts[(t * n + i) * 2 + k] - s.mean) / s.std);
            }
            let nx = data.state(r, t + 1, i);
            for k in 0..2 {
                let s = norm.state[2 + k];
                y.push((nx[2 + k] - s.mean) / s.std);
            }
        }
        for (rv, sd, a) in rels {
            recv.push((g * n + rv) as i64);
            send.push((g * n + sd) as i64);
            ra.extend_from_slice(a);
        }
    }
    let rows = samples.len() * n;
    let nr = recv.len();
    let batch = Batch {
        x: Tensor::from_data(TensorData::new(x, [rows, width]), device),
        rel_attr: Tensor::from_data(TensorData::new(ra, [nr, d.rel_attr]), device),
        recv: Tensor::<1, Int>::from_data(TensorData::new(recv, [nr]), device),
        send: Tensor::<1, Int>::from_data(TensorData::new(send, [nr]), device),
        n: rows,
    };
    (
        batch,
        Tensor::from_data(TensorData::new(y, [rows, 2]), device),
    )
}

/// Loads `FILE`, `FILE:FROM` or `FILE:FROM:COUNT` (`spec`) with `load`, then keeps the
/// rollouts `FROM..FROM + COUNT` (to the end without a count) with `slice`; `rollouts` counts
/// a loaded set's rollouts. A range past the end is an error.
pub(crate) fn load_ranged<T>(
    spec: &Path,
    load: impl FnOnce(&Path) -> Result<T>,
    rollouts: impl Fn(&T) -> usize,
    slice: impl Fn(&T, usize, usize) -> Option<T>,
) -> Result<T> {
    let text = spec.to_string_lossy();
    let set: crate::select::EvalSet = text
        .parse()
        .map_err(|e: String| HostError::Input(format!("--data {e}")))?;
    let all = load(&set.path)?;
    if set.from == 0 && set.count.is_none() {
        return Ok(all);
    }
    let b = rollouts(&all);
    let count = set.count.unwrap_or(b.saturating_sub(set.from));
    slice(&all, set.from, count).ok_or_else(|| {
        HostError::Input(format!("{text}: {} holds {b} rollouts", set.path.display()))
    })
}
