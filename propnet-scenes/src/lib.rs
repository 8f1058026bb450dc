//! # propnet-scenes
//!
//! Ground-truth physics of the PropNet scenes, used both to generate training data and as
//! the plant of the firmware simulator. Parameters are those of the original scenes
//! (`../shared/reference/README.md` §2). Everything is deterministic: f64 state, libm
//! transcendental functions, fixed iteration orders.

#![deny(missing_docs)]

pub mod boxes;
pub mod cradle;
pub mod rng;
pub mod rope;

pub use boxes::{BoxParams, BoxScene};
pub use cradle::{Cradle, CradleParams};
pub use rng::Rng;
pub use rope::{Rope, RopeGraph, RopeParams};
