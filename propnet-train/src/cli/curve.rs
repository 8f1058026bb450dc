//! `propnet curve`.

use super::prelude::*;
use propnet_train::train::progress::{self, Reference};

/// A training run's validation rollout MSE and speed against the samples it has seen, from
/// its checkpoint, beside reference models at the samples their training saw: a table and
/// two PNGs. For a `propnet ppo` run: its episodes' metric against environment steps, a
/// table and one PNG.
#[derive(clap::Args)]
pub struct Args {
    /// The run's checkpoint directory (`OUT.pnb.ckpt`; a PPO run: its `--out`).
    #[arg(long)]
    pub run: PathBuf,
    /// A reference as LABEL=SAMPLES=RECORD: its training samples (graphs) and a recorded
    /// `propnet eval --json` of it on the run's validation split (repeatable).
    #[arg(long = "reference")]
    pub references: Vec<String>,
    /// Table rows: every N-th epoch (and the first, the best and the last).
    #[arg(long, default_value_t = 10)]
    pub every: usize,
    /// The MSE figure.
    #[arg(long)]
    pub png: PathBuf,
    /// The speed figure (dynamics runs).
    #[arg(long)]
    pub speed_png: Option<PathBuf>,
    /// End with one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// `LABEL=SAMPLES=RECORD` → the reference (the record's `output.mse_mean`, `mse_median`).
fn reference(s: &str) -> Result<Reference, HostError> {
    let bad = || {
        HostError::Input(format!(
            "--reference {s}: expected LABEL=SAMPLES=RECORD.json"
        ))
    };
    let mut it = s.splitn(3, '=');
    let (Some(label), Some(samples), Some(record)) = (it.next(), it.next(), it.next()) else {
        return Err(bad());
    };
    let samples: f64 = samples.parse().map_err(|_| bad())?;
    let text = std::fs::read_to_string(record).map_err(|source| HostError::Io {
        path: record.to_string(),
        source,
    })?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| HostError::Input(format!("{record}: {e}")))?;
    let get = |k: &str| {
        v["output"][k]
            .as_f64()
            .ok_or_else(|| HostError::Input(format!("{record}: no output.{k}")))
    };
    Ok(Reference {
        label: label.to_string(),
        samples,
        mean: get("mse_mean")?,
        median: get("mse_median")?,
    })
}

/// Runs `propnet curve`.
pub fn run(args: Args) -> Result<(), HostError> {
    let refs = args
        .references
        .iter()
        .map(|r| reference(r))
        .collect::<Result<Vec<_>, _>>()?;
    let ppo_config = args.run.join("config.json");
    if let Ok(cfg) = propnet_train::train::read_json::<propnet_train::ppo::PpoConfig>(&ppo_config) {
        let (text, js) = propnet_train::ppo::report(&args.run, &cfg, args.every, &args.png)?;
        print_then_json(&text, args.json, || js);
        return Ok(());
    }
    let Some(speed_png) = &args.speed_png else {
        return Err(HostError::Input(
            "--speed-png: a dynamics run draws its speed figure too".into(),
        ));
    };
    let (text, js) = progress::report(&args.run, &refs, args.every, &args.png, speed_png)?;
    print_then_json(&text, args.json, || js);
    Ok(())
}
