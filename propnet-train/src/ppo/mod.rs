//! The model-free baseline of the paper's control comparisons (deep RL): an actor-critic
//! trained with PPO (Schulman et al. 2017) on the ground-truth scenes, in burn.
//!
//! Per iteration: whole episodes of the training seed until `steps` environment steps
//! (actions sampled from the Gaussian policy); the observation normaliser takes in the
//! new observations; values, old log-probabilities and generalised advantages (GAE) are
//! computed under it; then `epochs` passes of shuffled minibatches minimise the clipped
//! surrogate plus `value_coef` × the value error minus `entropy_coef` × the entropy, with
//! Adam. Every `valid_every` iterations the mean action is measured on the validation
//! episodes (seed + 1) and the best policy so far is kept (`best.json`); the evaluation
//! episodes of `propnet control` (seed 2019, PD's 2020) are other seeds. Each iteration
//! ends with a checkpoint a kill cannot tear (policy, Adam's state, progress).

pub mod env;
pub mod policy;

pub use env::{DrlBox, DrlRope, Env, Task};
pub use policy::{Net, Policy};

use crate::error::{HostError, Result};
use crate::train::{checked_name, read_json, save_optim, write_json};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use propnet_tasks::Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

/// Settings of a PPO run (saved as `config.json`; a resumed run keeps them, except
/// `iterations`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PpoConfig {
    /// The task.
    pub task: Task,
    /// Seed of the training episodes, of the policy's initial weights and of the sampling;
    /// the validation episodes are of `seed + 1`.
    pub seed: u64,
    /// Iterations to run.
    pub iterations: usize,
    /// Environment steps per iteration (whole episodes: the last one is finished).
    pub steps: usize,
    /// Passes over each iteration's samples.
    pub epochs: usize,
    /// Samples per minibatch.
    pub minibatch: usize,
    /// Adam's learning rate.
    pub lr: f64,
    /// Discount.
    pub gamma: f64,
    /// GAE's λ.
    pub lambda: f64,
    /// The surrogate's clip ε.
    pub clip: f64,
    /// Weight of the value loss.
    pub value_coef: f64,
    /// Weight of the entropy bonus.
    pub entropy_coef: f64,
    /// Gradient clipping (norm per parameter tensor).
    pub max_grad_norm: f32,
    /// Validate every this many iterations (and after the last).
    pub valid_every: usize,
    /// Validation episodes.
    pub valid_episodes: usize,
}

impl PpoConfig {
    /// The defaults for `task`.
    pub fn new(task: Task) -> Self {
        Self {
            task,
            seed: 5000,
            iterations: 200,
            steps: 4096,
            epochs: 10,
            minibatch: 256,
            lr: 3e-4,
            gamma: 1.0,
            lambda: 0.95,
            clip: 0.2,
            value_coef: 0.5,
            entropy_coef: 0.0,
            max_grad_norm: 0.5,
            valid_every: 5,
            valid_episodes: 20,
        }
    }
}

/// One iteration's record.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct PpoPoint {
    /// Iterations done.
    pub iteration: usize,
    /// Environment steps so far.
    pub env_steps: usize,
    /// Wall time so far (s).
    pub seconds: f64,
    /// Mean final metric of the iteration's training episodes (sampled actions).
    pub train_mean: f64,
    /// Their median.
    pub train_median: f64,
    /// Mean final metric of the mean action on the validation episodes, when measured.
    pub valid: Option<f64>,
    /// Mean clipped-surrogate loss.
    pub policy_loss: f64,
    /// Mean value loss.
    pub value_loss: f64,
    /// The policy's entropy.
    pub entropy: f64,
}

/// Progress of a run (`state.json`, the checkpoint's commit point).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct PpoState {
    /// Iterations done.
    pub iteration: usize,
    /// Environment steps so far.
    pub env_steps: usize,
    /// Training episodes drawn so far (the next one's index).
    pub episodes: u64,
    /// Wall time so far (s).
    pub seconds: f64,
    /// Lowest validation metric so far.
    pub best_valid: Option<f64>,
    /// Per iteration.
    pub history: Vec<PpoPoint>,
    /// The checkpoint's policy (`policy-i<iteration>.json`).
    pub policy_file: Option<String>,
    /// The checkpoint's Adam state (`optim-i<iteration>.bpk`).
    pub optim_file: Option<String>,
}

/// One iteration's samples.
#[derive(Default)]
struct Batch {
    obs: Vec<Vec<f32>>,
    act: Vec<Vec<f32>>,
    reward: Vec<f32>,
    done: Vec<bool>,
    metrics: Vec<f64>,
}

/// Runs whole episodes from `*next` on with sampled actions until `steps` samples.
fn collect(p: &Policy, cfg: &PpoConfig, next: &mut u64, rng: &mut Rng) -> Batch {
    let mut env = cfg.task.env();
    let mut b = Batch::default();
    while b.obs.len() < cfg.steps {
        let mut o = env.reset(cfg.seed, *next);
        *next += 1;
        loop {
            let (a, _, _) = p.sample(&o, rng);
            let (o2, r, done) = env.step(&a);
            b.obs.push(o);
            b.act.push(a);
            b.reward.push(r);
            b.done.push(done);
            o = o2;
            if done {
                break;
            }
        }
        b.metrics.push(env.metric());
    }
    b
}

/// The mean final metric of `p`'s mean action over the episodes `0..n` of `seed`.
pub fn evaluate(p: &Policy, seed: u64, n: usize) -> f64 {
    let mut env = p.task.env();
    let mut total = 0.0;
    for i in 0..n as u64 {
        let mut o = env.reset(seed, i);
        loop {
            let (a, _) = p.mean_value(&o);
            let (o2, _, done) = env.step(&a);
            o = o2;
            if done {
                break;
            }
        }
        total += env.metric();
    }
    total / n.max(1) as f64
}

/// Generalised advantages and returns of episodes laid end to end (`done` ends each).
fn gae(
    reward: &[f32],
    value: &[f32],
    done: &[bool],
    gamma: f64,
    lambda: f64,
) -> (Vec<f32>, Vec<f32>) {
    let n = reward.len();
    let mut adv = vec![0f32; n];
    let mut next_adv = 0.0f64;
    let mut next_v = 0.0f64;
    for t in (0..n).rev() {
        if done[t] {
            next_adv = 0.0;
            next_v = 0.0;
        }
        let delta = reward[t] as f64 + gamma * next_v - value[t] as f64;
        next_adv = delta + gamma * lambda * next_adv;
        adv[t] = next_adv as f32;
        next_v = value[t] as f64;
    }
    let ret = adv.iter().zip(value).map(|(a, v)| a + v).collect();
    (adv, ret)
}

fn tensor2(rows: &[&Vec<f32>], width: usize, device: &Device) -> Tensor<2> {
    let flat: Vec<f32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
    Tensor::from_data(TensorData::new(flat, [rows.len(), width]), device)
}

fn tensor1(v: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = v.len();
    Tensor::from_data(TensorData::new(v, [n]), device)
}

fn values(t: Tensor<1>) -> Vec<f32> {
    t.into_data().iter::<f32>().collect()
}

/// Trains per `cfg` in `dir` (created), or with `resume` continues the run there (its
/// saved config wins, except for `iterations`). Returns the progress.
pub fn train(cfg: PpoConfig, dir: &Path, resume: bool, progress: bool) -> Result<PpoState> {
    std::fs::create_dir_all(dir).map_err(HostError::io_at(dir))?;
    let state_path = dir.join("state.json");
    if resume && !state_path.exists() {
        return Err(HostError::Input(format!(
            "--resume: no PPO checkpoint in {} (no state.json)",
            dir.display()
        )));
    }
    let cfg = if resume {
        PpoConfig {
            iterations: cfg.iterations,
            ..read_json::<PpoConfig>(&dir.join("config.json"))?
        }
    } else {
        cfg
    };
    write_json(&dir.join("config.json"), &cfg)?;
    let device = Device::flex().autodiff();
    let adam = AdamConfig::new().with_grad_clipping(Some(
        burn::grad_clipping::GradientClippingConfig::Norm(cfg.max_grad_norm),
    ));
    let (mut policy, mut state, mut optim) = if resume {
        let st: PpoState = read_json(&state_path)?;
        let (Some(pf), Some(of)) = (&st.policy_file, &st.optim_file) else {
            return Err(HostError::Input("state.json names no checkpoint".into()));
        };
        let p: Policy = read_json(&dir.join(checked_name(pf)?))?;
        p.check().map_err(HostError::Input)?;
        let o = adam
            .init()
            .load(dir.join(checked_name(of)?))
            .map_err(|e| HostError::Input(format!("optimizer state: {e:?}")))?;
        (p, st, o)
    } else {
        (
            Policy::new(cfg.task, cfg.seed),
            PpoState::default(),
            adam.init(),
        )
    };
    let (od, ad) = (cfg.task.obs_dim(), cfg.task.act_dim());
    let mut net = Net::from_policy(&policy, &device);
    for it in state.iteration..cfg.iterations {
        let t0 = Instant::now();
        let mut rng = Rng::for_rollout(cfg.seed ^ 0x5050_5050, it as u64);
        let mut next = state.episodes;
        let b = collect(&policy, &cfg, &mut next, &mut rng);
        policy.norm.update(&b.obs);
        let xs: Vec<Vec<f32>> = b.obs.iter().map(|o| policy.norm.apply(o)).collect();
        // Old log-probabilities and values under the updated normaliser, in chunks.
        let (mut logp_old, mut value) = (Vec::new(), Vec::new());
        let all: Vec<usize> = (0..xs.len()).collect();
        for c in all.chunks(1024) {
            let x = tensor2(&c.iter().map(|&i| &xs[i]).collect::<Vec<_>>(), od, &device);
            let a = tensor2(
                &c.iter().map(|&i| &b.act[i]).collect::<Vec<_>>(),
                ad,
                &device,
            );
            let (mean, v) = net.forward(x);
            logp_old.extend(values(net.log_prob(mean, a).detach()));
            value.extend(values(v.detach()));
        }
        let (adv, ret) = gae(&b.reward, &value, &b.done, cfg.gamma, cfg.lambda);
        let (mut pl, mut vl, mut steps) = (0.0, 0.0, 0usize);
        let mut order: Vec<usize> = all.clone();
        let bar = crate::progress::bar(
            cfg.epochs as u64,
            &format!("iteration {}", it + 1),
            progress,
        );
        for _ in 0..cfg.epochs {
            for i in (1..order.len()).rev() {
                order.swap(i, rng.below(i + 1));
            }
            for mb in order.chunks(cfg.minibatch.max(2)) {
                let x = tensor2(&mb.iter().map(|&i| &xs[i]).collect::<Vec<_>>(), od, &device);
                let a = tensor2(
                    &mb.iter().map(|&i| &b.act[i]).collect::<Vec<_>>(),
                    ad,
                    &device,
                );
                let mut madv: Vec<f32> = mb.iter().map(|&i| adv[i]).collect();
                let n = madv.len() as f32;
                let mu = madv.iter().sum::<f32>() / n;
                let sd = (madv.iter().map(|v| (v - mu) * (v - mu)).sum::<f32>() / n).sqrt();
                madv.iter_mut().for_each(|v| *v = (*v - mu) / (sd + 1e-8));
                let madv = tensor1(madv, &device);
                let old = tensor1(mb.iter().map(|&i| logp_old[i]).collect(), &device);
                let r = tensor1(mb.iter().map(|&i| ret[i]).collect(), &device);
                let (mean, v) = net.forward(x);
                let ratio = (net.log_prob(mean, a) - old).exp();
                let c = cfg.clip as f32;
                let surr =
                    (ratio.clone() * madv.clone()).min_pair(ratio.clamp(1.0 - c, 1.0 + c) * madv);
                let policy_loss = surr.mean().neg();
                let value_loss = (v - r).square().mean();
                let loss = policy_loss.clone() + value_loss.clone() * cfg.value_coef as f32
                    - net.entropy() * cfg.entropy_coef as f32;
                pl += policy_loss.into_scalar::<f32>() as f64;
                vl += value_loss.into_scalar::<f32>() as f64;
                steps += 1;
                let grads = GradientsParams::from_grads(loss.backward(), &net);
                net = optim.step(cfg.lr, net, grads);
            }
            bar.inc(1);
        }
        bar.finish_and_clear();
        policy = net.to_policy(&policy);
        state.iteration = it + 1;
        state.env_steps += b.obs.len();
        state.episodes = next;
        state.seconds += t0.elapsed().as_secs_f64();
        let k = b.metrics.len().max(1) as f64;
        let valid = ((it + 1) % cfg.valid_every.max(1) == 0 || it + 1 == cfg.iterations)
            .then(|| evaluate(&policy, cfg.seed + 1, cfg.valid_episodes));
        let point = PpoPoint {
            iteration: it + 1,
            env_steps: state.env_steps,
            seconds: state.seconds,
            train_mean: b.metrics.iter().sum::<f64>() / k,
            train_median: crate::run::median(&b.metrics),
            valid,
            policy_loss: pl / steps.max(1) as f64,
            value_loss: vl / steps.max(1) as f64,
            entropy: values(net.entropy()).first().copied().unwrap_or(0.0) as f64,
        };
        if let Some(v) = valid {
            if state.best_valid.is_none_or(|b| v < b) {
                state.best_valid = Some(v);
                write_json(&dir.join("best.json"), &policy)?;
            }
        }
        eprintln!(
            "iteration {:4}: {} env steps, training episodes {:.2} mean {:.2} median{}  losses policy {:.4} value {:.4}  entropy {:.3}  {:.0} steps/s",
            point.iteration,
            point.env_steps,
            point.train_mean,
            point.train_median,
            valid.map_or(String::new(), |v| format!(", validation {v:.2}")),
            point.policy_loss,
            point.value_loss,
            point.entropy,
            b.obs.len() as f64 / t0.elapsed().as_secs_f64(),
        );
        state.history.push(point);
        save(dir, &policy, &optim, &mut state)?;
    }
    Ok(state)
}

/// Writes the checkpoint of `state.iteration`: the policy and Adam's state to new files,
/// then `state.json` naming them (the commit point), then removes the previous ones.
fn save(
    dir: &Path,
    policy: &Policy,
    optim: &burn::optim::ModuleOptimizer,
    state: &mut PpoState,
) -> Result<()> {
    let pf = format!("policy-i{}.json", state.iteration);
    let of = format!("optim-i{}.bpk", state.iteration);
    write_json(&dir.join(&pf), policy)?;
    save_optim(dir, optim, &of, || ())?;
    state.policy_file = Some(pf.clone());
    state.optim_file = Some(of.clone());
    write_json(&dir.join("state.json"), state)?;
    for e in std::fs::read_dir(dir)
        .map_err(HostError::io_at(dir))?
        .flatten()
    {
        let name = e.file_name().to_string_lossy().to_string();
        let stale = (name.starts_with("policy-i") && name != pf)
            || (name.starts_with("optim-i") && name != of)
            || (name.starts_with('.') && name.ends_with(".tmp"));
        if stale {
            let _ = std::fs::remove_file(e.path());
        }
    }
    let _ = curve(&dir.join("curve.png"), &state.history, policy.task);
    Ok(())
}

/// The learning curve: the training episodes' mean and median final metric and the
/// validation metric against environment steps.
pub fn curve(path: &Path, history: &[PpoPoint], task: Task) -> Result<()> {
    use crate::plot::{xy_plot, Series};
    use plotters::style::RGBColor;
    let pts = |f: &dyn Fn(&PpoPoint) -> Option<f64>| -> Vec<(f64, f64)> {
        history
            .iter()
            .filter_map(|p| f(p).map(|y| (p.env_steps as f64, y)))
            .collect()
    };
    let mean = pts(&|p| Some(p.train_mean));
    let median = pts(&|p| Some(p.train_median));
    let valid = pts(&|p| p.valid);
    let metric = match task {
        Task::Rope | Task::RopeAuthors => "final goal MSE",
        Task::BoxOurs | Task::BoxAuthors => "final Chamfer distance",
    };
    xy_plot(
        path,
        &format!("PPO on the {task}"),
        "environment steps",
        metric,
        &[
            Series {
                label: "training episodes, mean (sampled actions)",
                points: &mean,
                dots: false,
                color: RGBColor(30, 90, 200),
            },
            Series {
                label: "training episodes, median",
                points: &median,
                dots: false,
                color: RGBColor(40, 160, 60),
            },
            Series {
                label: "validation episodes, mean action",
                points: &valid,
                dots: true,
                color: RGBColor(220, 50, 50),
            },
        ],
        false,
    )
}

/// A run's learning curve from its `state.json`: a table (every `every`-th iteration, the
/// validated ones among them, and the last), the PNG at `png`, and the JSON of the budget
/// and the final figures.
pub fn report(
    dir: &Path,
    cfg: &PpoConfig,
    every: usize,
    png: &Path,
) -> Result<(String, serde_json::Value)> {
    let st: PpoState = read_json(&dir.join("state.json"))?;
    curve(png, &st.history, cfg.task)?;
    let mut s = format!(
        "PPO on the {}: {} iterations of {} environment steps ({} in all, {:.0} s on one core),          {} epochs of minibatches of {}, lr {}, γ {}, λ {}, clip {}, value {} entropy {};          validation: the mean action on {} episodes of seed {} every {} iterations\n\n",
        cfg.task,
        st.iteration,
        cfg.steps,
        st.env_steps,
        st.seconds,
        cfg.epochs,
        cfg.minibatch,
        cfg.lr,
        cfg.gamma,
        cfg.lambda,
        cfg.clip,
        cfg.value_coef,
        cfg.entropy_coef,
        cfg.valid_episodes,
        cfg.seed + 1,
        cfg.valid_every,
    );
    s.push_str("| iteration | environment steps | seconds | training episodes mean | median | validation mean |\n|---|---|---|---|---|---|\n");
    let n = st.history.len();
    for (k, p) in st.history.iter().enumerate() {
        if k == 0 || k + 1 == n || (p.iteration % every.max(1) == 0 && p.valid.is_some()) {
            s.push_str(&format!(
                "| {} | {} | {:.0} | {:.2} | {:.2} | {} |\n",
                p.iteration,
                p.env_steps,
                p.seconds,
                p.train_mean,
                p.train_median,
                p.valid.map_or("".into(), |v| format!("{v:.2}"))
            ));
        }
    }
    s.push_str(&format!(
        "\nbest validation {:.2}; {}: the learning curve\n",
        st.best_valid.unwrap_or(f64::NAN),
        png.display()
    ));
    let last = st.history.last().cloned().unwrap_or_default();
    let js = serde_json::json!({
        "task": cfg.task.to_string(),
        "iterations": st.iteration,
        "env_steps": st.env_steps,
        "seconds": st.seconds,
        "best_valid": st.best_valid,
        "last_train_mean": last.train_mean,
        "last_train_median": last.train_median,
    });
    Ok((s, js))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny(task: Task) -> PpoConfig {
        PpoConfig {
            iterations: 2,
            steps: 60,
            epochs: 2,
            minibatch: 32,
            valid_every: 1,
            valid_episodes: 1,
            ..PpoConfig::new(task)
        }
    }

    /// A run stopped after one iteration and resumed gives the bits of the uninterrupted
    /// run; the update moves the policy; the checkpoint keeps only the latest files.
    #[test]
    fn a_resumed_run_continues_where_it_stopped() {
        let a = tempfile::tempdir().unwrap();
        let b = tempfile::tempdir().unwrap();
        let whole = train(tiny(Task::Rope), a.path(), false, false).unwrap();
        let first = train(
            PpoConfig {
                iterations: 1,
                ..tiny(Task::Rope)
            },
            b.path(),
            false,
            false,
        )
        .unwrap();
        assert_eq!(first.iteration, 1);
        let resumed = train(tiny(Task::Rope), b.path(), true, false).unwrap();
        assert_eq!(resumed.iteration, 2);
        assert_eq!(resumed.env_steps, whole.env_steps);
        let read = |d: &Path| -> Policy { read_json(&d.join("policy-i2.json")).unwrap() };
        let (pa, pb) = (read(a.path()), read(b.path()));
        let diff = |x: &[f32], y: &[f32]| {
            x.iter()
                .zip(y)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max)
        };
        assert!(pa.norm == pb.norm, "normaliser differs");
        assert!(
            pa.log_std == pb.log_std,
            "log_std {:?} {:?}",
            pa.log_std,
            pb.log_std
        );
        assert!(
            pa.actor == pb.actor,
            "actor differs by {}",
            diff(&pa.actor.weights, &pb.actor.weights)
        );
        assert!(
            pa.critic == pb.critic,
            "critic differs by {}",
            diff(&pa.critic.weights, &pb.critic.weights)
        );
        assert_ne!(pa.actor, Policy::new(Task::Rope, 5000).actor);
        let files: Vec<String> = std::fs::read_dir(b.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .filter(|n| n.starts_with("policy-i") || n.starts_with("optim-i"))
            .collect();
        assert_eq!(files.len(), 2, "{files:?}");
        assert!(train(
            tiny(Task::Rope),
            tempfile::tempdir().unwrap().path(),
            true,
            false
        )
        .is_err());
    }

    /// GAE with λ = 1 and γ = 1 gives the undiscounted return to the episode's end minus the
    /// value; episodes laid end to end do not leak into each other.
    #[test]
    fn advantages_stop_at_the_end_of_each_episode() {
        let r = [1.0, 2.0, 3.0, 10.0, 20.0];
        let v = [0.5, 0.0, 0.0, 1.0, 0.0];
        let d = [false, false, true, false, true];
        let (adv, ret) = gae(&r, &v, &d, 1.0, 1.0);
        assert_eq!(ret, vec![6.0, 5.0, 3.0, 30.0, 20.0]);
        assert_eq!(adv[0], 5.5);
        assert_eq!(adv[3], 29.0);
    }
}
