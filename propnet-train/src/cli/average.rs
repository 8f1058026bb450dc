//! `propnet average`.

use super::prelude::*;

/// Average the weights of blobs of one spec and normalisation: checkpoints of one run,
/// or runs fine-tuned from one blob (evaluate the result like any blob).
#[derive(clap::Args)]
pub struct Args {
    /// The blobs (same spec and normalisation), e.g. `--model snap/*.pnb`.
    #[arg(long = "model", num_args = 1.., required = true)]
    pub models: Vec<PathBuf>,
    /// Output blob.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `propnet average`.
pub fn run(args: Args) -> Result<(), HostError> {
    let Args { models, out } = args;
    let blobs = models
        .iter()
        .map(|p| AlignedBlob::read(p))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let avg = propnet_train::blobio::average(&blobs)?;
    write_atomic(&out, avg.bytes())?;
    outln!(
        "wrote {} (the mean of {} blobs' weights)",
        out.display(),
        blobs.len()
    );
    Ok(())
}
