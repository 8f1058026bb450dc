//! `propnet ppo`.

use super::control::ProtocolArg;
use super::prelude::*;
use propnet_train::ppo::{self, PpoConfig, Task};

/// Trains the model-free baseline: an actor-critic with PPO on the ground-truth scene
/// (observation normalisation, GAE, clipped surrogate, value and entropy terms), checkpointed
/// after every iteration in `--out` (`--resume` continues); the best policy on the
/// validation episodes is `OUT/best.json`, the learning curve `OUT/curve.png`.
#[derive(clap::Args)]
pub struct Args {
    /// Task: `rope` or `box`.
    #[arg(long, value_enum)]
    pub task: TaskArg,
    /// The episodes' protocol.
    #[arg(long, value_enum, default_value_t = ProtocolArg::Ours)]
    pub protocol: ProtocolArg,
    /// The run's directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Iterations to run (in all, with --resume).
    #[arg(long, default_value_t = 200)]
    pub iterations: usize,
    /// Environment steps per iteration.
    #[arg(long, default_value_t = 4096)]
    pub steps: usize,
    /// Passes over each iteration's samples.
    #[arg(long, default_value_t = 10)]
    pub epochs: usize,
    /// Minibatch.
    #[arg(long, default_value_t = 256)]
    pub minibatch: usize,
    /// Adam's learning rate.
    #[arg(long, default_value_t = 3e-4)]
    pub lr: f64,
    /// Weight of the entropy bonus.
    #[arg(long, default_value_t = 0.0)]
    pub entropy_coef: f64,
    /// Seed of the training episodes (validation: seed + 1).
    #[arg(long, default_value_t = 5000)]
    pub seed: u64,
    /// Continue the run in `--out`.
    #[arg(long)]
    pub resume: bool,
}

/// Runs `propnet ppo`.
pub fn run(args: Args) -> Result<(), HostError> {
    let task = match (args.task, args.protocol) {
        (TaskArg::Rope, ProtocolArg::Ours) => Task::Rope,
        (TaskArg::Rope, ProtocolArg::Authors) => Task::RopeAuthors,
        (TaskArg::Box, ProtocolArg::Ours) => Task::BoxOurs,
        (TaskArg::Box, ProtocolArg::Authors) => Task::BoxAuthors,
        (TaskArg::Cradle, _) => {
            return Err(HostError::Input(
                "ppo: the paper's DRL baseline is for the rope and the box".into(),
            ))
        }
    };
    let cfg = PpoConfig {
        iterations: args.iterations,
        steps: args.steps,
        epochs: args.epochs,
        minibatch: args.minibatch,
        lr: args.lr,
        entropy_coef: args.entropy_coef,
        seed: args.seed,
        ..PpoConfig::new(task)
    };
    let st = ppo::train(cfg, &args.out, args.resume, true)?;
    outln!(
        "trained {} iterations ({} environment steps, {:.0} s); best validation metric {:.4}; policy {}",
        st.iteration,
        st.env_steps,
        st.seconds,
        st.best_valid.unwrap_or(f64::NAN),
        args.out.join("best.json").display()
    );
    Ok(())
}
