//! # propnet-tasks
//!
//! The three PropNet tasks as the firmware, the firmware simulator and the host experiments
//! all run them: one crate, one place for each fact.
//!
//! Without features it is `#![no_std]` and allocates nothing: each scene's facts (objects,
//! relations, graph dims, dt, arena sizes, the topology builders) and the controllers that
//! run once per tick in memory the caller owns (statics in firmware):
//!
//! - [`tick`]: the tick logic every task shares ([`tick::Controller`] around a
//!   [`tick::Policy`]): sensor validation, stale and dropped readings, the overrun budget, the
//!   safe action and the flags that say why it was taken.
//! - [`clock`]: the Cortex-M4F clock that charges a tick for its model passes' work.
//! - [`rope`]: the rope (paper §5.3): PD and the MPC through a learned model, with online
//!   adaptation of the radii.
//! - [`cradle`]: Newton's cradle (paper §5.2): gradient descent on the release angle.
//! - [`boxes`]: box pushing under partial observation: the latent MPC.
//! - [`rng`]: the seeded generator every episode and fault draw uses.
//!
//! With the `std` feature it adds the ground truth the controllers are run against: the
//! simulators of the original scenes (`rope::Rope`, `cradle::Cradle`, `boxes::BoxScene`;
//! deterministic: f64 state, libm, fixed iteration orders), the episodes and goals, the
//! closed loops against the simulated plant, and `out!`/`outln!` for the host binaries.
#![no_std]
#![deny(missing_docs)]

#[cfg(feature = "std")]
extern crate std;

pub mod boxes;
pub mod clock;
pub mod cradle;
pub mod rng;
pub mod rope;
#[cfg(feature = "std")]
pub mod stdout;
pub mod tick;

pub use propnet_core;
pub use rng::Rng;

pub use boxes::BoxParams;
#[cfg(feature = "std")]
pub use boxes::BoxScene;
#[cfg(feature = "std")]
pub use cradle::Cradle;
pub use cradle::CradleParams;
#[cfg(feature = "std")]
pub use rope::Rope;
pub use rope::{RopeGraph, RopeParams};

#[cfg(test)]
mod tests {
    /// The models see the time steps as f32: the f64 steps of the simulators round to the
    /// f32 the blobs record.
    #[test]
    fn time_steps_round_to_the_f32_the_models_use() {
        assert_eq!(crate::cradle::DT as f32, 0.001f32);
        assert_eq!(crate::rope::DT as f32, 0.02f32);
        assert_eq!(crate::CradleParams::default().dt, 0.001);
        assert_eq!(crate::RopeParams::default().dt, 0.02);
        assert_eq!(crate::BoxParams::default().dt, crate::boxes::DT);
    }
}
