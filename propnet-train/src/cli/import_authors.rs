//! `propnet import-authors`.

use super::prelude::*;

/// Convert a published PropNet checkpoint (safetensors) into a blob.
#[derive(clap::Args)]
pub struct Args {
    /// Scene of the checkpoint.
    #[arg(long, value_enum)]
    pub scene: Scene,
    /// `<scene>_weights.safetensors`.
    #[arg(long)]
    pub weights: PathBuf,
    /// `<scene>_stat.safetensors`.
    #[arg(long)]
    pub stat: PathBuf,
    /// Output blob (`.pnb`).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `propnet import-authors`.
pub fn run(args: Args) -> Result<(), HostError> {
    let Args {
        scene,
        weights,
        stat,
        out,
    } = args;
    let blob = import::import_authors(scene, &weights, &stat)?;
    write_atomic(&out, blob.bytes())?;
    let m = blob.model()?;
    outln!(
        "wrote {} ({} bytes, {:?}, {} layers)",
        out.display(),
        blob.bytes().len(),
        m.kind(),
        m.spec().layers.len()
    );
    Ok(())
}
