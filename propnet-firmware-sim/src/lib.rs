//! # propnet-firmware-sim
//!
//! Runs `propnet-core` the way firmware does, against the ground-truth scenes of
//! `propnet-scenes` as the plant: controllers called once per tick with sensor readings,
//! returning actuator commands, in memory sized at compile time.
//!
//! - [`rope`]: the rope task — the graph the core sees, goals made by random forces, PD and
//!   MPC controllers, and episodes against the simulated rope.
#![deny(missing_docs)]

pub mod rope;

pub use propnet_core;
