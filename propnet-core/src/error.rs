//! The one error type of the crate: every failure of loading, graph building and inference.

use core::fmt;

/// Everything that can go wrong in `propnet-core`. Variants are prefixed by the phase that
/// reports them: `Blob*` at load, `Graph*` while building a graph, `Workspace*` when binding
/// a model to memory, `Input*` / `Call*` at inference time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Error {
    /// The blob is shorter than its fixed prefix, its header or the weights the header announces.
    BlobTooShort {
        /// Bytes needed.
        need: usize,
        /// Bytes present.
        have: usize,
    },
    /// The blob does not start with [`crate::blob::MAGIC`]: it is not a PropNet blob.
    BlobBadMagic,
    /// The blob was written by a format version this build does not read (older than
    /// [`crate::blob::OLDEST_VERSION`] or newer than [`crate::blob::FORMAT_VERSION`]).
    BlobVersion {
        /// Version in the blob.
        found: u32,
        /// Newest version this build reads.
        supported: u32,
    },
    /// The postcard header failed to decode or its CRC32 did not match (corruption).
    BlobHeaderCorrupt,
    /// The blob is longer than the header says (trailing bytes).
    BlobTrailingBytes {
        /// Expected total length.
        expected: usize,
        /// Actual length.
        found: usize,
    },
    /// The CRC32 of the weight section does not match the header.
    BlobWeightsCrc {
        /// CRC stored in the header.
        expected: u32,
        /// CRC of the bytes present.
        found: u32,
    },
    /// The weight section is not 4-byte aligned in memory, so f32 cannot be read in place.
    /// Embed blobs with [`crate::include_blob!`] or load them into an aligned buffer.
    BlobMisaligned {
        /// Address of the weight section modulo 4.
        misalignment: usize,
    },
    /// The model spec is inconsistent: wrong number of MLPs for the kind, a layer chain whose
    /// widths do not meet, a zero width, or dimensions beyond the crate's limits.
    BlobSpec {
        /// What is wrong.
        what: &'static str,
    },
    /// A layer's input or output width does not match what the model kind wires into it.
    BlobShape {
        /// Index of the layer in the blob's layer table.
        layer: u16,
        /// Width the wiring requires.
        expected: u32,
        /// Width the blob declares.
        found: u32,
    },
    /// The number of weight floats does not match the layer table.
    BlobWeightCount {
        /// Floats the layer table needs.
        expected: usize,
        /// Floats in the blob.
        found: usize,
    },
    /// A weight, bias or normalisation statistic is NaN or infinite, or a std is not positive.
    BlobNotFinite {
        /// Which section.
        what: &'static str,
    },
    /// The output buffer given to the blob writer is too small.
    BlobBufferTooSmall {
        /// Bytes needed.
        need: usize,
        /// Bytes available.
        have: usize,
    },
    /// Adding an object or relation would exceed the graph's compile-time capacity.
    GraphCapacity {
        /// `"objects"` or `"relations"`.
        what: &'static str,
        /// The capacity.
        capacity: usize,
    },
    /// A relation names an object index that does not exist.
    GraphNoSuchObject {
        /// The index named.
        index: usize,
        /// Objects in the graph.
        count: usize,
    },
    /// A feature vector has the wrong length for the graph's dimensions, or a dimension
    /// exceeds the crate limit ([`crate::graph::MAX_STATE`] etc.).
    GraphDims {
        /// Which feature (`"state"`, `"attr"`, `"action"`, `"relation attr"`).
        what: &'static str,
        /// Length required.
        expected: usize,
        /// Length given.
        found: usize,
    },
    /// The host builds graphs of another relation layout than the model was trained on
    /// ([`crate::Model::check_relations`]).
    GraphRelations {
        /// The layout the blob records.
        trained: crate::blob::Relations,
        /// The layout the host builds.
        built: crate::blob::Relations,
    },
    /// The workspace arena is too small for this model at the workspace's capacities.
    WorkspaceTooSmall {
        /// Bytes the model needs.
        need_bytes: usize,
        /// Bytes the workspace has.
        have_bytes: usize,
    },
    /// An input (state, attribute, action, latent) is NaN or infinite. The call did nothing.
    InputNotFinite {
        /// Object index (or history row for the roller).
        index: usize,
    },
    /// A relation attribute is NaN or infinite (relation `index`). The call did nothing.
    InputRelationNotFinite {
        /// Relation index.
        index: usize,
    },
    /// The model produced a NaN or infinite output (for object `index`); nothing was written.
    OutputNotFinite {
        /// Object index.
        index: usize,
    },
    /// The call does not exist for this model kind (e.g. `encode` on a PropNet dynamics model).
    CallWrongKind,
    /// A parameter of a planning or adaptation call is out of range (a non-finite step
    /// size, a terminal step past the horizon, ...). The call did nothing.
    CallParameter {
        /// Which parameter, and the range it must be in.
        what: &'static str,
    },
    /// A slice argument has the wrong length.
    CallShape {
        /// Which argument.
        what: &'static str,
        /// Length required.
        expected: usize,
        /// Length given.
        found: usize,
    },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Error::BlobTooShort { need, have } => {
                write!(f, "blob too short: need {need} bytes, have {have}")
            }
            Error::BlobBadMagic => write!(f, "not a PropNet blob (bad magic)"),
            Error::BlobVersion { found, supported } => write!(
                f,
                "blob format version {found}, this build reads versions {} to {supported}", crate::blob::OLDEST_VERSION
            ),
            Error::BlobHeaderCorrupt => write!(f, "blob header corrupt (decode or CRC32 failure)"),
            Error::BlobTrailingBytes { expected, found } => {
                write!(f, "blob has trailing bytes: expected {expected} bytes, found {found}")
            }
            Error::BlobWeightsCrc { expected, found } => write!(
                f,
                "blob weights corrupt: CRC32 {found:#010x}, header says {expected:#010x}"
            ),
            Error::BlobMisaligned { misalignment } => write!(
                f,
                "blob weight section misaligned by {misalignment} bytes: load it 4-byte aligned (include_blob!)"
            ),
            Error::BlobSpec { what } => write!(f, "blob model spec inconsistent: {what}"),
            Error::BlobShape { layer, expected, found } => write!(
                f,
                "blob layer {layer}: width {found} where the model needs {expected}"
            ),
            Error::BlobWeightCount { expected, found } => write!(
                f,
                "blob holds {found} weight floats, its layer table needs {expected}"
            ),
            Error::BlobNotFinite { what } => write!(f, "blob {what} contain NaN, Inf or a non-positive std"),
            Error::BlobBufferTooSmall { need, have } => {
                write!(f, "blob output buffer too small: need {need} bytes, have {have}")
            }
            Error::GraphCapacity { what, capacity } => {
                write!(f, "graph capacity exceeded: at most {capacity} {what}")
            }
            Error::GraphNoSuchObject { index, count } => {
                write!(f, "relation names object {index}, graph has {count} objects")
            }
            Error::GraphDims { what, expected, found } => {
                write!(f, "{what}: length {found}, expected {expected}")
            }
            Error::GraphRelations { trained, built } => write!(
                f,
                "the model was trained on the {trained} graph, the host builds the {built} graph"
            ),
            Error::WorkspaceTooSmall { need_bytes, have_bytes } => write!(
                f,
                "workspace too small: need {need_bytes} bytes, have {have_bytes}"
            ),
            Error::InputNotFinite { index } => write!(f, "input of object/row {index} is NaN or infinite"),
            Error::InputRelationNotFinite { index } => {
                write!(f, "attribute of relation {index} is NaN or infinite")
            }
            Error::OutputNotFinite { index } => write!(f, "model output for object {index} is not finite"),
            Error::CallWrongKind => write!(f, "this call does not exist for the model's kind"),
            Error::CallParameter { what } => write!(f, "parameter out of range: {what}"),
            Error::CallShape { what, expected, found } => {
                write!(f, "{what}: length {found}, expected {expected}")
            }
        }
    }
}

impl core::error::Error for Error {}

/// Result alias of the crate.
pub type Result<T> = core::result::Result<T, Error>;
