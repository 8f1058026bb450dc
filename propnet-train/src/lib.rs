//! # propnet-train
//!
//! The std host of propnet-rs: reads the reference data, imports the published
//! checkpoints into the core's blob format, checks the core against them, evaluates
//! rollouts, and provides the `propnet` command-line tool.

#![deny(missing_docs)]

pub mod blobio;
pub mod control;
pub mod dataset;
pub mod demo;
pub mod distil;
pub mod error;
pub mod eval;
pub mod import;
pub mod latent;
pub mod plot;
pub mod ppo;
pub mod progress;
pub mod reference;
pub mod report;
pub mod run;
pub mod scene;
pub mod select;
pub mod synth;
pub mod tensors;
pub mod train;

pub use error::{HostError, Result};
