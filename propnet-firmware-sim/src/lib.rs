//! # propnet-firmware-sim
//!
//! Runs `propnet-core` the way firmware does, against the ground-truth scenes of
//! `propnet-scenes` as the plant: controllers called once per tick with sensor readings,
//! returning actuator commands, in memory sized at compile time.
//!
//! - [`rope`]: the rope task — the graph the core sees, goals made by random forces, PD and
//!   MPC controllers, and episodes against the simulated rope.
//! - [`boxes`]: the box-pushing task — episodes and goals, the Chamfer metric, the visible
//!   boxes' graph, and the latent MPC.
//! - [`cradle`]: the cradle task — the graph at rest with the left ball raised, the ground
//!   truth's peak height, and gradient descent on the release angle.
//! - [`firmware`]: the firmware-shaped controller (static memory, boot from a blob, one
//!   call per tick, a defined outcome for every fault) and the fault-injecting simulator.
//! - [`stdout`]: [`out!`] and [`outln!`], printing for the host binaries that exits quietly on a
//!   closed pipe.
#![deny(missing_docs)]

pub mod boxes;
pub mod cradle;
pub mod firmware;
pub mod rope;
pub mod stdout;

pub use propnet_core;
pub use propnet_scenes;

/// Copies `bytes` into memory that lives for the rest of the program, 4-byte aligned (the
/// blob's weights are read in place as f32): the simulated flash.
pub fn leak_aligned(bytes: &[u8]) -> &'static [u8] {
    let mut words = vec![0u32; bytes.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
    let words: &'static [u32] = Box::leak(words.into_boxed_slice());
    &bytemuck::cast_slice::<u32, u8>(words)[..bytes.len()]
}

/// Reads a blob file into simulated flash (see [`leak_aligned`]).
pub fn read_flash(path: &std::path::Path) -> std::io::Result<&'static [u8]> {
    Ok(leak_aligned(&std::fs::read(path)?))
}
