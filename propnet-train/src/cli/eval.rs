//! `propnet eval`.

use super::prelude::*;

/// Rollout position MSE of a dynamics model over a dataset; for a latent (box) model,
/// its decoder's position error and its roller's error relative to the latents' spread.
#[derive(clap::Args)]
pub struct Args {
    /// The blob.
    #[arg(long)]
    pub model: PathBuf,
    /// Dataset (`states`, `attrs`, `actions`).
    #[arg(long)]
    pub data: PathBuf,
    /// Evaluate only N rollouts.
    #[arg(long)]
    pub limit: Option<usize>,
    /// The first rollout evaluated (e.g. the held-out split's start).
    #[arg(long, default_value_t = 0)]
    pub from: usize,
    #[command(flatten)]
    pub graph: GraphArg,
    /// End with one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// Runs `propnet eval`.
pub fn run(args: Args) -> Result<(), HostError> {
    let Args {
        model,
        data,
        limit,
        from,
        graph: GraphArg { rope_graph },
        json,
    } = args;
    let blob = AlignedBlob::read(&model)?;
    let m = blob.model()?;
    if m.kind() == propnet_core::ModelKind::PartialObs {
        let r = eval::eval_box(&m, &data, from, limit, !json)?;
        let line = format!(
            "eval box: {} rollouts from {from}, decoded position MAE {:.4}, roller error / latent spread: one step {:.4}, {} steps {:.4}\n",
            r.rollouts,
            r.decode_pos_mae,
            r.roll1_rel,
            eval::ROLL_STEPS,
            r.roll10_rel
        );
        print_then_json(&line, json, || r.json());
        return Ok(());
    }
    let r = eval::eval(&m, &data, from, limit, rope_graph, !json)?;
    let diverged = match r.diverged() {
        0 => String::new(),
        k => format!(
            " ({k} diverged, each counted as MSE {:e})",
            propnet_train::run::DIVERGED_MSE
        ),
    };
    let line = format!(
        "eval {}: {} rollouts from {from}, MSE mean {:.4} median {:.4}{diverged}\n",
        r.scene.name(),
        r.mse.len(),
        r.mean(),
        r.median()
    );
    print_then_json(&line, json, || r.json());
    Ok(())
}
