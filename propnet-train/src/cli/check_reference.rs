//! `propnet check-reference`.

use super::prelude::*;

/// Run the core on the authors' validation rollouts and compare with their outputs.
#[derive(clap::Args)]
pub struct Args {
    /// The blob.
    #[arg(long)]
    pub model: PathBuf,
    /// Scene.
    #[arg(long, value_enum)]
    pub scene: Scene,
    /// Directory holding `<scene>_valid_<i>.safetensors`.
    #[arg(long)]
    pub valid_dir: PathBuf,
    #[command(flatten)]
    pub graph: GraphArg,
    /// End with one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// Runs `propnet check-reference`.
pub fn run(args: Args) -> Result<(), HostError> {
    let Args {
        model,
        scene,
        valid_dir,
        graph: GraphArg { rope_graph },
        json,
    } = args;
    let blob = AlignedBlob::read(&model)?;
    let m = blob.model()?;
    let report = reference::check(&m, scene, &valid_dir, rope_graph, !json)?;
    print_then_json(&report.table(), json, || report.json());
    Ok(())
}
