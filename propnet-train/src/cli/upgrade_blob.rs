//! `propnet upgrade-blob`.

use super::prelude::*;

/// Rewrite a blob in this build's format version, recording the relation layout its
/// graphs had in training (blobs of format version 1 record none); weights unchanged.
#[derive(clap::Args)]
pub struct Args {
    /// The blob.
    #[arg(long)]
    pub model: PathBuf,
    /// The layout of its training graphs: `full` (cradle, box, the authors' rope graph)
    /// or `chain` (a rope model trained with `--rope-graph chain`).
    #[arg(long)]
    pub layout: RopeGraph,
    /// Output blob (may be the input; written atomically).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `propnet upgrade-blob`.
pub fn run(args: Args) -> Result<(), HostError> {
    let Args { model, layout, out } = args;
    let layout = layout.layout();
    let blob = propnet_train::blobio::upgrade(&AlignedBlob::read(&model)?, layout)?;
    write_atomic(&out, blob.bytes())?;
    outln!(
        "wrote {} ({} bytes, format version {}, {layout} relation layout)",
        out.display(),
        blob.bytes().len(),
        propnet_core::blob::FORMAT_VERSION
    );
    Ok(())
}
