//! `propnet record`.

use super::prelude::*;

/// Run a measuring command and save what it measured as `results/NAME.json` (the
/// command, its last output line, which must be JSON, the date, the commit and the
/// machine): the records `propnet report` makes the docs from.
#[derive(clap::Args)]
pub struct Args {
    /// The record's name (`results/NAME.json`).
    pub name: String,
    /// Where records live.
    #[arg(long, default_value = "results")]
    pub dir: PathBuf,
    /// What the reader must know about the measurement (shown beside it).
    #[arg(long)]
    pub note: Option<String>,
    /// The command, after `--` (`propnet ...` or `propnet-firmware-sim ...` run this build).
    #[arg(last = true, required = true)]
    pub command: Vec<String>,
}

/// Runs `propnet record`.
pub fn run(args: Args) -> Result<(), HostError> {
    let Args {
        name,
        dir,
        note,
        command,
    } = args;
    let root = dir.parent().filter(|p| !p.as_os_str().is_empty());
    let rec = propnet_train::report::record(&command, root.unwrap_or(Path::new(".")), note)?;
    let path = propnet_train::report::write_record(&dir, &name, &rec)?;
    outln!(
        "recorded {} ({} s, commit {})",
        path.display(),
        rec.seconds,
        rec.commit
    );
    Ok(())
}
