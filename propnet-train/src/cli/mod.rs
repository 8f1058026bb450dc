//! The subcommands of `propnet`, one file each: its arguments (`Args`) and its `run`.

pub mod average;
pub mod box_ceiling;
pub mod box_latent;
pub mod check_reference;
pub mod control;
pub mod curve;
pub mod demo;
pub mod distil;
pub mod eval;
pub mod generate;
pub mod import_authors;
pub mod info;
pub mod ppo;
pub mod record;
pub mod report;
pub mod select;
pub mod synth;
pub mod train;
pub mod upgrade_blob;
pub mod validate_scene;

use propnet_core::ModelKind;
use propnet_train::scene::RopeGraph;
use propnet_train::HostError;
use std::path::PathBuf;

/// Prints a subcommand's human-readable output, then, with `--json`, its JSON line last
/// (the line `propnet record` keeps): the output shape of every measuring subcommand.
pub(crate) fn print_then_json(text: &str, json: bool, line: impl FnOnce() -> serde_json::Value) {
    propnet_tasks::out!("{text}");
    if json {
        propnet_tasks::outln!("{}", line());
    }
}

/// What every subcommand uses.
pub(crate) mod prelude {
    pub(crate) use super::{parse_models, print_then_json, GraphArg, KindArg, TaskArg};
    pub(crate) use propnet_tasks::{out, outln};
    pub(crate) use propnet_train::blobio::{encode, write_atomic, AlignedBlob};
    pub(crate) use propnet_train::scene::{RopeGraph, Scene};
    pub(crate) use propnet_train::{dataset, demo, eval, import, reference, synth, HostError};
    pub(crate) use std::path::{Path, PathBuf};
}

/// The rope-graph option of the subcommands that run rope models.
#[derive(clap::Args, Debug, Clone, Copy)]
pub(crate) struct GraphArg {
    /// Rope: the graph's relations (`full`: the authors' 309 at 15 masses; `chain`: springs
    /// and mass-cylinder contacts only, 84). A model runs on the graph it was trained on:
    /// by default the layout its blob records (`full` if it records none; `train`: `full`),
    /// and a layout the blob contradicts is refused.
    #[arg(long)]
    pub rope_graph: Option<RopeGraph>,
}

/// Control tasks.
#[derive(Clone, Copy, clap::ValueEnum)]
pub(crate) enum TaskArg {
    /// Newton's cradle: the left ball's angle for a target height of the right ball.
    Cradle,
    /// Rope: move the free end to a goal configuration.
    Rope,
    /// Box pushing under partial observation.
    Box,
}

/// Model kinds on the command line.
#[derive(Clone, Copy, clap::ValueEnum)]
pub(crate) enum KindArg {
    /// Interaction Network.
    In,
    /// Vanilla PropNet.
    Vanilla,
    /// PropNet.
    Propnet,
    /// Partial-observation latent model.
    Partial,
}

impl KindArg {
    pub(crate) fn kind(self) -> ModelKind {
        match self {
            KindArg::In => ModelKind::Interaction,
            KindArg::Vanilla => ModelKind::VanillaPropNet,
            KindArg::Propnet => ModelKind::PropNet,
            KindArg::Partial => ModelKind::PartialObs,
        }
    }
}

/// `LABEL=PATH` model arguments, or the task's shipped models.
pub(crate) fn parse_models(
    args: &[String],
    task: TaskArg,
) -> Result<Vec<(String, PathBuf)>, HostError> {
    if args.is_empty() {
        let scene = match task {
            TaskArg::Cradle => "cradle",
            TaskArg::Rope => "rope",
            TaskArg::Box => "box",
        };
        return Ok(vec![
            (
                "PropNet".into(),
                PathBuf::from(format!("models/{scene}-propnet.pnb")),
            ),
            ("IN".into(), PathBuf::from(format!("models/{scene}-in.pnb"))),
        ]);
    }
    args.iter()
        .map(|a| match a.split_once('=') {
            Some((l, p)) if !l.is_empty() && !p.is_empty() => Ok((l.to_string(), PathBuf::from(p))),
            _ => Err(HostError::Input(format!(
                "--model {a}: expected LABEL=PATH"
            ))),
        })
        .collect()
}
