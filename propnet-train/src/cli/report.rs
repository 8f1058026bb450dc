//! `propnet report`.

use super::prelude::*;

/// Write `docs/RESULTS.md`, `models/README.md` and `docs/figures/` from the records in
/// `results/` and `models/manifest.toml`; with `--check`, fail if the committed files
/// differ from that (or a shipped blob's SHA-256 from the manifest's).
#[derive(clap::Args)]
pub struct Args {
    /// Compare instead of writing.
    #[arg(long)]
    pub check: bool,
    /// The repository's root.
    #[arg(long, default_value = ".")]
    pub root: PathBuf,
}

/// Runs `propnet report`.
pub fn run(args: Args) -> Result<(), HostError> {
    let Args { check, root } = args;
    let files = propnet_train::report::report(&root, check)?;
    if check {
        outln!("docs/RESULTS.md and models/README.md match the records");
    } else {
        for f in files {
            outln!("wrote {}", f.display());
        }
    }
    Ok(())
}
