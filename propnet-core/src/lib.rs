//! # propnet-core
//!
//! Propagation Networks (Li et al., ICRA 2019) for microcontrollers: `#![no_std]`, no
//! `alloc`, weights read in place from a blob, activations in a statically sized
//! [`Workspace`]. The same inputs give the same bits on x86-64 and on a Cortex-M4F: every
//! sum runs in a fixed order and nothing depends on threads or fast-math.
//!
//! ```text
//! blob (&'static [u8], flash) --Model::from_blob--> Model --Engine::new(&mut Workspace)--> Engine
//! Graph<N, R> (objects, relations) --Engine::predict / step / encode / decode / roll--> outputs
//! ```
//!
//! ## Models ([`blob::ModelKind`])
//! - **Interaction Network**: one relation MLP on `[x_r, x_s, a_r]`, effects summed per
//!   receiver, one object MLP on `[x_i, agg_i]` that outputs the prediction.
//! - **Vanilla PropNet** (eq. 3): L steps, each with its own relation MLP on
//!   `[x_r, x_s, a_r, h_r, h_s]` and object MLP on `[x_i, agg_i, h_i]`, then a predictor.
//! - **PropNet** (eq. 5): object encoder `c_o`, relation encoder `c_r`, then L steps of the
//!   shared relation propagator on `[c_r, h_r, h_s]` and object propagator on `[c_o, agg]`
//!   with a residual (`h = act(f(..) + h)`), then a predictor.
//! - **Partial observation** (box pushing): a PropNet encoder over the visible objects
//!   whose outputs are summed into a latent, a PropNet decoder on the per-object
//!   encodings, and a roller MLP on `[z_{t-H}..z_{t-1}, a_{t-H}..a_{t-1}]`.
//!
//! Every MLP is a chain of dense layers of any widths, each with or without ReLU, as the
//! blob says. Inputs are normalised inside the model: callers pass raw states and get raw
//! next states from [`Engine::step`] (`v' = out * std_v + mean_v`, `p' = p + v' dt`).
//!
//! ## Blob format (version [`blob::FORMAT_VERSION`])
//! All integers and floats little-endian.
//!
//! | offset | size | content |
//! |---|---|---|
//! | 0 | 8 | magic `b"PROPNETB"` |
//! | 8 | 4 | format version (u32) |
//! | 12 | 4 | header length `H` in bytes, CRC included (u32) |
//! | 16 | `H` | postcard-encoded [`blob::Header`] followed by its CRC-32/ISO-HDLC |
//! | `16 + H` | pad | zeros up to the next multiple of 64 bytes: offset `W` |
//! | `W` | `4 n` | `n = header.n_weights` f32: for each layer of `spec.layers`, `W (n_in, n_out)` row-major then `b (n_out)` |
//!
//! The blob ends right after the weights. The header carries the [`blob::ModelSpec`] (kind,
//! L, input layout, normalisation statistics, MLP layer counts, the layer table, and from
//! version 2 the relation layout of the training graphs, [`blob::Relations`]) and the
//! CRC32 of the weight section. Version 1 blobs (no layout) still load, as
//! [`blob::Relations::Unrecorded`]. [`Model::from_blob`] checks, in order: length, magic,
//! version, header CRC and decoding, exact total length, weight CRC, the spec's internal
//! consistency (every width the kind wires together), weight count, alignment of the
//! weight section (4 bytes; embed with [`include_blob!`]) and finiteness. Any failure is a
//! typed [`Error`]; no input panics.
//!
//! ## Kernels
//! All arithmetic is in [`nn`]: dense products tiled in registers, each output summed in
//! its one defined order, never fused (no FMA contraction: Rust emits none), so the tile
//! shape and the instruction set never change a bit. The tile is sized to the target's
//! registers: 4 × 4 scalars on a Cortex-M4F, 4 × 8 with SSE2, 6 × 16 with AVX2 (then 4-row
//! tiles) and 3 × 48 with AVX-512, then single rows. With the `std` feature (std hosts) [`nn::matmul_acc`] and [`nn::matmul_t_acc`]
//! are compiled for each and the CPU's widest is chosen at its first call (run-time
//! detection by the `multiversion` crate, which generates the one `unsafe` call into a
//! `#[target_feature]` function; AVX-512 is chosen on CPUs with Ice Lake's extensions, as
//! multiversion does to avoid older CPUs' AVX-512 clock penalty). Without `std` (the
//! firmware) the choice is made at compile time from the build's target features.
//!
//! ## Memory
//! A [`Workspace<N, R, F>`] is `F` f32 for graphs of up to `N` objects and `R` relations.
//! [`Model::arena_floats`] gives what a model needs; [`Engine::new`] refuses a model that
//! does not fit, with both numbers in bytes. Nothing else is written at inference time.
#![no_std]
#![deny(missing_docs)]
#![forbid(unsafe_code)]

#[cfg(feature = "std")]
extern crate std;

pub mod blob;
pub mod control;
pub mod error;
pub mod graph;
pub mod model;
pub mod nn;
mod part;

pub use blob::{write_blob, ModelKind, ModelSpec};
pub use error::{Error, Result};
pub use graph::{Graph, GraphDims};
pub use model::engine::{Decoding, Encoding};
pub use model::{Engine, GraphGrad, Model, Work, Workspace};
