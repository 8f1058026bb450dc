//! The `propnet` command-line tool: one file per subcommand under `cli/`.

mod cli;

use clap::{Parser, Subcommand};
use propnet_train::HostError;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "propnet",
    version,
    about = "Propagation Networks: import, check, evaluate"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
/// The subcommands; each one's help is its `Args` documentation in `cli/`.
enum Cmd {
    ImportAuthors(cli::import_authors::Args),
    CheckReference(cli::check_reference::Args),
    Eval(cli::eval::Args),
    Select(cli::select::Args),
    Info(cli::info::Args),
    Average(cli::average::Args),
    UpgradeBlob(cli::upgrade_blob::Args),
    Synth(cli::synth::Args),
    Generate(cli::generate::Args),
    Distil(cli::distil::Args),
    ValidateScene(cli::validate_scene::Args),
    Train(cli::train::Args),
    Record(cli::record::Args),
    Report(cli::report::Args),
    Demo(cli::demo::Args),
    Control(cli::control::Args),
    BoxLatent(cli::box_latent::Args),
    BoxCeiling(cli::box_ceiling::Args),
    Curve(cli::curve::Args),
    Ppo(cli::ppo::Args),
}

fn run(cli: Cli) -> Result<(), HostError> {
    match cli.cmd {
        Cmd::ImportAuthors(a) => cli::import_authors::run(a),
        Cmd::CheckReference(a) => cli::check_reference::run(a),
        Cmd::Eval(a) => cli::eval::run(a),
        Cmd::Select(a) => cli::select::run(a),
        Cmd::Info(a) => cli::info::run(a),
        Cmd::Average(a) => cli::average::run(a),
        Cmd::UpgradeBlob(a) => cli::upgrade_blob::run(a),
        Cmd::Synth(a) => cli::synth::run(a),
        Cmd::Generate(a) => cli::generate::run(a),
        Cmd::Distil(a) => cli::distil::run(a),
        Cmd::ValidateScene(a) => cli::validate_scene::run(a),
        Cmd::Train(a) => cli::train::run(a),
        Cmd::Record(a) => cli::record::run(a),
        Cmd::Report(a) => cli::report::run(a),
        Cmd::Demo(a) => cli::demo::run(a),
        Cmd::Control(a) => cli::control::run(a),
        Cmd::BoxLatent(a) => cli::box_latent::run(a),
        Cmd::BoxCeiling(a) => cli::box_ceiling::run(a),
        Cmd::Curve(a) => cli::curve::run(a),
        Cmd::Ppo(a) => cli::ppo::run(a),
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("propnet: {e}");
            ExitCode::FAILURE
        }
    }
}
