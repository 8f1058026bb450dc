//! `propnet select`.

use super::prelude::*;

/// Score candidate blobs by their pooled rollout MSE over evaluation sets (the mean over
/// all the sets' rollouts together) and name the lowest: the checkpoint-selection rule
/// of `models/README.md`. Prints each candidate as it is scored, then the ranking.
#[derive(clap::Args)]
pub struct Args {
    /// The candidate blobs (dynamics models of one scene).
    #[arg(long = "model", num_args = 1.., required = true)]
    pub models: Vec<PathBuf>,
    /// An evaluation set, `FILE`, `FILE:FROM` or `FILE:FROM:COUNT` (rollouts FROM to
    /// FROM + COUNT - 1); repeat for several. A range past the file's end is an error.
    #[arg(long = "set", required = true)]
    pub sets: Vec<propnet_train::select::EvalSet>,
    /// The incumbent's pooled score: a candidate is selected only if below it.
    #[arg(long)]
    pub beat: Option<f64>,
    /// Also write the scores as tab-separated values, rewritten after each candidate.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub graph: GraphArg,
    /// End with one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// Runs `propnet select`.
pub fn run(args: Args) -> Result<(), HostError> {
    let Args {
        models,
        sets,
        beat,
        out,
        graph: GraphArg { rope_graph },
        json,
    } = args;
    let mut done = Vec::new();
    let sel = propnet_train::select::select(&models, &sets, beat, rope_graph, !json, |c| {
        outln!("{}", c.line());
        done.push(c.clone());
        match &out {
            Some(p) => propnet_train::select::write_tsv(p, &done),
            None => Ok(()),
        }
    })?;
    print_then_json(&sel.table(), json, || sel.json());
    Ok(())
}
