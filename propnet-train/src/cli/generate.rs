//! `propnet generate`.

use super::prelude::*;

/// Generate a dataset from a scene, in the reference layout (safetensors).
#[derive(clap::Args)]
pub struct Args {
    /// Scene.
    #[arg(long, value_enum)]
    pub scene: Scene,
    /// Number of rollouts.
    #[arg(long)]
    pub rollouts: usize,
    /// Seed; rollout i uses a stream derived from (seed, i), so results do not depend
    /// on the thread count.
    #[arg(long)]
    pub seed: u64,
    /// Rope length in masses (10..=20).
    #[arg(long, default_value_t = 15)]
    pub rope_length: usize,
    /// Rope: start each rollout from the first state of a rollout drawn from this
    /// dataset (`rope_train` layout, same rope length) instead of a random rope; the
    /// cylinders and impulses are drawn anew.
    #[arg(long)]
    pub start_from: Option<PathBuf>,
    /// With `--start-from`: skip its first N rollouts (e.g. to start only from a
    /// validation split's starts).
    #[arg(long, requires = "start_from", default_value_t = 0)]
    pub start_skip: usize,
    /// With `--start-from`: only N of its rollouts (after `--start-skip`; e.g. to keep a
    /// validation split's starts out).
    #[arg(long, requires = "start_from")]
    pub start_limit: Option<usize>,
    /// Box: rollouts per pile. Each group of this many consecutive rollouts shares one
    /// pile, pushed by each its own way (per-step velocities about a mean drawn per
    /// rollout); 1: every rollout its own pile and velocities U(-600, 100), as `box_train`.
    #[arg(long, default_value_t = 1)]
    pub group: usize,
    /// Box: hold each pusher velocity, drawn U(-600, 100), over segments of U{1, ..., 2N}
    /// steps (the scan MPC's piecewise-constant pushes) instead of drawing one per step
    /// (0).
    #[arg(long, default_value_t = 0)]
    pub hold: usize,
    /// Output file.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `propnet generate`.
pub fn run(args: Args) -> Result<(), HostError> {
    let Args {
        scene,
        rollouts,
        seed,
        rope_length,
        start_from,
        start_skip,
        start_limit,
        group,
        hold,
        out,
    } = args;
    let t = dataset::generate(
        scene,
        rollouts,
        seed,
        rope_length,
        start_from.as_deref(),
        start_skip,
        start_limit,
        group,
        hold,
        true,
    )?;
    dataset::write_safetensors(&out, &t)?;
    outln!(
        "wrote {} ({} rollouts of {})",
        out.display(),
        rollouts,
        scene.name()
    );
    Ok(())
}
