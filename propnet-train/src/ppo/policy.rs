//! The actor-critic: a Gaussian policy and a value function, two tanh MLPs over the
//! normalised observation. Acting runs on plain `f32` slices ([`Policy`]); the PPO update
//! runs the same layers in burn ([`Net`]), built from and read back into a [`Policy`].

use super::Task;
use crate::train::model::param;
use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};
use propnet_tasks::Rng;
use serde::{Deserialize, Serialize};

/// A multilayer perceptron: `sizes[0]` inputs, tanh after every layer but the last.
/// `weights` holds, per layer, `W` (`[in, out]`, row-major) then `b` (`[out]`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Mlp {
    /// Widths, input first.
    pub sizes: Vec<usize>,
    /// Weights in layer order.
    pub weights: Vec<f32>,
}

impl Mlp {
    /// Fresh layers, U(-1/sqrt(in), 1/sqrt(in)) for weights and biases; the last layer's
    /// weights scaled by `last_gain` (a small gain keeps the first policy near its mean).
    pub fn init(sizes: &[usize], last_gain: f32, rng: &mut Rng) -> Self {
        let mut weights = Vec::new();
        let layers = sizes.len().saturating_sub(1);
        for (k, w) in sizes.windows(2).enumerate() {
            let bound = 1.0 / (w[0] as f32).sqrt();
            let gain = if k + 1 == layers { last_gain } else { 1.0 };
            for _ in 0..w[0] * w[1] {
                weights.push(rng.uniform_f32(-bound, bound) * gain);
            }
            for _ in 0..w[1] {
                weights.push(rng.uniform_f32(-bound, bound) * gain);
            }
        }
        Self {
            sizes: sizes.to_vec(),
            weights,
        }
    }

    /// Weights a layout of `sizes` needs.
    pub fn weight_count(sizes: &[usize]) -> usize {
        sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    /// `y = f(x)`; `x` has `sizes[0]` values (checked at load by [`Policy::check`]).
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut h = x.to_vec();
        let mut off = 0;
        let layers = self.sizes.len().saturating_sub(1);
        for (k, w) in self.sizes.windows(2).enumerate() {
            let (i, o) = (w[0], w[1]);
            let (wm, b) = self.weights[off..off + i * o + o].split_at(i * o);
            let mut y = b.to_vec();
            for (xi, row) in h.iter().zip(wm.chunks_exact(o)) {
                for (yj, wij) in y.iter_mut().zip(row) {
                    *yj += xi * wij;
                }
            }
            if k + 1 < layers {
                y.iter_mut().for_each(|v| *v = v.tanh());
            }
            off += i * o + o;
            h = y;
        }
        h
    }
}

/// Running mean and variance of the observations (Chan et al.'s parallel update), applied
/// as `clamp((x - mean) / sqrt(var + 1e-8), -10, 10)`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Normaliser {
    /// Observations seen.
    pub count: f64,
    /// Mean per feature.
    pub mean: Vec<f64>,
    /// Variance per feature.
    pub var: Vec<f64>,
}

impl Normaliser {
    /// No observations yet: the identity.
    pub fn new(dim: usize) -> Self {
        Self {
            count: 0.0,
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
        }
    }

    /// Merges a batch of observations.
    pub fn update(&mut self, batch: &[Vec<f32>]) {
        let n = batch.len() as f64;
        if n == 0.0 {
            return;
        }
        for (j, (m, v)) in self.mean.iter_mut().zip(self.var.iter_mut()).enumerate() {
            let bm = batch.iter().map(|x| x[j] as f64).sum::<f64>() / n;
            let bv = batch
                .iter()
                .map(|x| (x[j] as f64 - bm).powi(2))
                .sum::<f64>()
                / n;
            let total = self.count + n;
            let d = bm - *m;
            let m2 = *v * self.count + bv * n + d * d * self.count * n / total;
            *m += d * n / total;
            *v = m2 / total;
        }
        self.count += n;
    }

    /// The normalised observation.
    pub fn apply(&self, x: &[f32]) -> Vec<f32> {
        x.iter()
            .zip(self.mean.iter().zip(&self.var))
            .map(|(&v, (m, s))| ((v as f64 - m) / (s + 1e-8).sqrt()).clamp(-10.0, 10.0) as f32)
            .collect()
    }
}

/// The actor-critic of a task: the policy's mean `actor(norm(obs))`, a state-independent
/// standard deviation `exp(log_std)`, and the value `critic(norm(obs))`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Policy {
    /// The task whose observations and actions it takes.
    pub task: Task,
    /// The mean action.
    pub actor: Mlp,
    /// The value.
    pub critic: Mlp,
    /// Log standard deviation per action component.
    pub log_std: Vec<f32>,
    /// The observation normaliser.
    pub norm: Normaliser,
}

/// Hidden widths of the actor and of the critic.
pub const HIDDEN: [usize; 2] = [64, 64];

impl Policy {
    /// A fresh policy for `task` (standard deviation 0.5 in action units).
    pub fn new(task: Task, seed: u64) -> Self {
        let (o, a) = (task.obs_dim(), task.act_dim());
        let mut rng = Rng::for_rollout(seed, u64::MAX);
        let actor = Mlp::init(&[o, HIDDEN[0], HIDDEN[1], a], 0.01, &mut rng);
        let critic = Mlp::init(&[o, HIDDEN[0], HIDDEN[1], 1], 1.0, &mut rng);
        Self {
            task,
            actor,
            critic,
            log_std: vec![0.5f32.ln(); a],
            norm: Normaliser::new(o),
        }
    }

    /// Checks the layout against the task, so that acting never indexes out of range.
    pub fn check(&self) -> Result<(), String> {
        let (o, a) = (self.task.obs_dim(), self.task.act_dim());
        let ok = |m: &Mlp, out: usize| {
            m.sizes.len() >= 2
                && m.sizes.first() == Some(&o)
                && m.sizes.last() == Some(&out)
                && m.weights.len() == Mlp::weight_count(&m.sizes)
        };
        if !ok(&self.actor, a) || !ok(&self.critic, 1) {
            return Err(format!(
                "policy layers do not fit the {} task ({o} observations, {a} actions)",
                self.task
            ));
        }
        if self.log_std.len() != a || self.norm.mean.len() != o || self.norm.var.len() != o {
            return Err("policy's log_std or normaliser has the wrong length".into());
        }
        Ok(())
    }

    /// The mean action and the value of a raw observation.
    pub fn mean_value(&self, obs: &[f32]) -> (Vec<f32>, f32) {
        let x = self.norm.apply(obs);
        let v = self.critic.forward(&x).first().copied().unwrap_or(0.0);
        (self.actor.forward(&x), v)
    }

    /// A sampled action, its log-probability and the value.
    pub fn sample(&self, obs: &[f32], rng: &mut Rng) -> (Vec<f32>, f32, f32) {
        let (mean, v) = self.mean_value(obs);
        let mut logp = 0.0f32;
        let a = mean
            .iter()
            .zip(&self.log_std)
            .map(|(m, ls)| {
                let e = rng.normal() as f32;
                logp += -0.5 * e * e - ls - 0.5 * (2.0 * core::f32::consts::PI).ln();
                m + ls.exp() * e
            })
            .collect();
        (a, logp, v)
    }
}

/// The burn side of a [`Policy`] (the normaliser stays outside: the update takes
/// normalised observations).
#[derive(Module, Debug)]
pub struct Net {
    /// The actor's layers (`weight` `[in, out]`).
    pub actor: Vec<Linear>,
    /// The critic's layers.
    pub critic: Vec<Linear>,
    /// Log standard deviation.
    pub log_std: Param<Tensor<1>>,
}

fn layers(m: &Mlp, id0: u64, device: &Device) -> Vec<Linear> {
    let mut off = 0;
    m.sizes
        .windows(2)
        .enumerate()
        .map(|(k, w)| {
            let (i, o) = (w[0], w[1]);
            let wt = TensorData::new(m.weights[off..off + i * o].to_vec(), [i, o]);
            let bt = TensorData::new(m.weights[off + i * o..off + i * o + o].to_vec(), [o]);
            off += i * o + o;
            Linear {
                weight: param(id0 + 2 * k as u64, Tensor::from_data(wt, device)),
                bias: Some(param(id0 + 2 * k as u64 + 1, Tensor::from_data(bt, device))),
            }
        })
        .collect()
}

fn read_layers(ls: &[Linear]) -> Vec<f32> {
    let mut out = Vec::new();
    for l in ls {
        out.extend(l.weight.val().into_data().iter::<f32>());
        if let Some(b) = &l.bias {
            out.extend(b.val().into_data().iter::<f32>());
        }
    }
    out
}

/// `layers` applied to `x` `[batch, in]`, tanh between them: `[batch, out]`.
fn mlp_forward(layers: &[Linear], x: Tensor<2>) -> Tensor<2> {
    let n = layers.len();
    layers.iter().enumerate().fold(x, |h, (k, l)| {
        let y = l.forward(h);
        if k + 1 < n {
            y.tanh()
        } else {
            y
        }
    })
}

impl Net {
    /// The layers of `p` on `device`, with parameter ids fixed by position (actor from 0,
    /// critic from 1000, log_std 2000), so a resumed Adam state finds its parameters.
    pub fn from_policy(p: &Policy, device: &Device) -> Self {
        let ls = TensorData::new(p.log_std.clone(), [p.log_std.len()]);
        Self {
            actor: layers(&p.actor, 0, device),
            critic: layers(&p.critic, 1000, device),
            log_std: param(2000, Tensor::from_data(ls, device)),
        }
    }

    /// `base` with this net's weights.
    pub fn to_policy(&self, base: &Policy) -> Policy {
        Policy {
            actor: Mlp {
                sizes: base.actor.sizes.clone(),
                weights: read_layers(&self.actor),
            },
            critic: Mlp {
                sizes: base.critic.sizes.clone(),
                weights: read_layers(&self.critic),
            },
            log_std: self.log_std.val().into_data().iter::<f32>().collect(),
            ..base.clone()
        }
    }

    /// The policy's mean `[batch, act]` and the value `[batch]` of normalised observations
    /// `x` `[batch, obs]`.
    pub fn forward(&self, x: Tensor<2>) -> (Tensor<2>, Tensor<1>) {
        let mean = mlp_forward(&self.actor, x.clone());
        let v = mlp_forward(&self.critic, x).flatten(0, 1);
        (mean, v)
    }

    /// Log-probabilities `[batch]` of actions `a` `[batch, act]` under means `mean`.
    pub fn log_prob(&self, mean: Tensor<2>, a: Tensor<2>) -> Tensor<1> {
        let ls = self.log_std.val().unsqueeze::<2>();
        let z = (a - mean) / ls.clone().exp();
        let per = z.square() * (-0.5) - ls - 0.5 * (2.0 * core::f32::consts::PI).ln();
        per.sum_dim(1).flatten(0, 1)
    }

    /// The policy's entropy (a scalar: its log_std summed, plus the Gaussian constant).
    pub fn entropy(&self) -> Tensor<1> {
        let c = 0.5 * (1.0 + (2.0 * core::f32::consts::PI).ln());
        (self.log_std.val() + c).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plain forward and the burn forward of one policy agree, and the weights survive
    /// the trip through burn unchanged.
    #[test]
    fn the_burn_net_computes_the_policy() {
        let mut p = Policy::new(Task::Rope, 3);
        p.actor = Mlp::init(&p.actor.sizes, 1.0, &mut Rng::new(9));
        let dev = Device::flex();
        let net = Net::from_policy(&p, &dev);
        assert_eq!(net.to_policy(&p), p);
        let mut rng = Rng::new(4);
        let x: Vec<f32> = (0..p.task.obs_dim())
            .map(|_| rng.uniform_f32(-2.0, 2.0))
            .collect();
        let t = Tensor::<2>::from_data(TensorData::new(x.clone(), [1, x.len()]), &dev);
        let (mean, v) = net.forward(t);
        let mean: Vec<f32> = mean.into_data().iter::<f32>().collect();
        let v: Vec<f32> = v.into_data().iter::<f32>().collect();
        let want = p.actor.forward(&x);
        assert_eq!(mean.len(), want.len());
        for (a, b) in mean.iter().zip(&want) {
            assert!((a - b).abs() < 1e-4, "{a} vs {b}");
        }
        assert!((v[0] - p.critic.forward(&x)[0]).abs() < 1e-4);
    }

    /// The normaliser's merged statistics are those of all the observations at once.
    #[test]
    fn the_normaliser_merges_batches_exactly() {
        let a: Vec<Vec<f32>> = (0..7).map(|i| vec![i as f32, (i * i) as f32]).collect();
        let mut n = Normaliser::new(2);
        n.update(&a[..3]);
        n.update(&a[3..]);
        let mut m = Normaliser::new(2);
        m.update(&a);
        for j in 0..2 {
            assert!((n.mean[j] - m.mean[j]).abs() < 1e-9);
            assert!((n.var[j] - m.var[j]).abs() < 1e-9);
        }
        assert!((m.mean[0] - 3.0).abs() < 1e-12 && (m.var[0] - 4.0).abs() < 1e-12);
    }

    /// A policy whose layers do not fit its task is refused.
    #[test]
    fn a_policy_that_does_not_fit_its_task_is_refused() {
        let mut p = Policy::new(Task::Rope, 1);
        assert!(p.check().is_ok());
        p.actor.weights.pop();
        assert!(p.check().is_err());
        let mut q = Policy::new(Task::BoxOurs, 1);
        q.task = Task::Rope;
        assert!(q.check().is_err());
    }
}
