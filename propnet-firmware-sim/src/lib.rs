//! # propnet-firmware-sim
//!
//! Runs the shared controllers of `propnet-tasks` the way firmware does, against the
//! ground-truth scenes as the plant: called once per tick with sensor readings, returning
//! actuator commands, in memory sized at compile time, under injected faults.
//!
//! - [`firmware`]: the fault bench (static memory, boot from a blob, one tick per control
//!   period, a defined outcome for every fault) for the rope, the cradle and box pushing.
//! - [`qemu`]: the firmware in the loop: the rope controller inside the Cortex-M4F firmware
//!   under QEMU, tick for tick against the host's copy.
//! - [`cycles`]: estimated Cortex-M4 cycles of what QEMU executed.
//! - [`panics`]: the panic-path check of that firmware's tick and model load, over its
//!   disassembly.
#![deny(missing_docs)]

pub mod cycles;
pub mod firmware;
pub mod panics;
pub mod qemu;

pub use propnet_core;
pub use propnet_tasks;

/// Why an episode of the bench did not run to its end.
#[derive(Debug)]
pub enum SimError {
    /// The core refused (a corrupted blob at boot, a model that does not fit).
    Core(propnet_core::Error),
    /// The firmware in the loop could not be built or started.
    FirmwareStart(String),
    /// It exited, or closed the link, before the episode ended.
    FirmwareDied(String),
    /// It did not answer this tick within [`qemu::TICK_TIMEOUT`] (and was killed).
    FirmwareHung(usize),
    /// It answered out of protocol.
    FirmwareProtocol(String),
}

impl From<propnet_core::Error> for SimError {
    fn from(e: propnet_core::Error) -> Self {
        SimError::Core(e)
    }
}

impl std::fmt::Display for SimError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SimError::Core(e) => write!(f, "{e}"),
            SimError::FirmwareStart(s) => write!(f, "firmware did not start: {s}"),
            SimError::FirmwareDied(s) => write!(f, "firmware died: {s}"),
            SimError::FirmwareHung(t) => write!(
                f,
                "firmware did not answer tick {t} within {} s (killed)",
                qemu::TICK_TIMEOUT.as_secs()
            ),
            SimError::FirmwareProtocol(s) => write!(f, "firmware answered out of protocol: {s}"),
        }
    }
}

impl std::error::Error for SimError {}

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
