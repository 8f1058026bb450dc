//! `propnet synth`.

use super::prelude::*;

/// Write a blob of any model kind with seeded random weights (for benchmarks, fuzz
/// seeds and tests; not a trained model).
#[derive(clap::Args)]
pub struct Args {
    /// Model kind.
    #[arg(long, value_enum)]
    pub kind: KindArg,
    /// Scene whose input layout to use.
    #[arg(long, value_enum)]
    pub scene: Scene,
    /// Propagation steps.
    #[arg(long, default_value_t = 3)]
    pub steps: u8,
    /// Small widths instead of the published ones.
    #[arg(long)]
    pub small: bool,
    /// Seed of the weights.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output blob.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `propnet synth`.
pub fn run(args: Args) -> Result<(), HostError> {
    let Args {
        kind,
        scene,
        steps,
        small,
        seed,
        out,
    } = args;
    let spec = if small {
        synth::small_spec(kind.kind(), scene, steps)?
    } else {
        synth::published_spec(
            kind.kind(),
            scene,
            steps,
            synth::unit_norm(synth::core_dims(scene)),
        )?
    };
    let blob = encode(&spec, &synth::random_weights(&spec, seed))?;
    write_atomic(&out, blob.bytes())?;
    outln!(
        "wrote {} ({} bytes, {:?})",
        out.display(),
        blob.bytes().len(),
        spec.kind
    );
    Ok(())
}
