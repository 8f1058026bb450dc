//! `propnet demo`.

use super::prelude::*;

/// End-to-end demo needing no external data: the shipped cradle model against the
/// ground-truth simulator.
#[derive(clap::Args)]
pub struct Args {
    /// The blob to run.
    #[arg(long, default_value = "models/cradle-propnet.pnb")]
    pub model: PathBuf,
    /// Initial angle of the left ball (degrees).
    #[arg(long, default_value_t = 45.0)]
    pub theta: f64,
}

/// Runs `propnet demo`.
pub fn run(args: Args) -> Result<(), HostError> {
    let Args { model, theta } = args;
    out!("{}", demo::demo(&model, theta)?);
    Ok(())
}
