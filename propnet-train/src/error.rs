//! The error type of the host crate.

use std::fmt;

/// Everything that can fail on the host side.
#[derive(Debug)]
#[non_exhaustive]
pub enum HostError {
    /// A file could not be read or written.
    Io {
        /// The path.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// A safetensors file is malformed or lacks a tensor.
    Tensors {
        /// The path.
        path: String,
        /// What is wrong.
        what: String,
    },
    /// The core refused something (a blob, a graph, a workspace).
    Core(propnet_core::Error),
    /// Bad command-line or data input.
    Input(String),
}

impl fmt::Display for HostError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HostError::Io { path, source } => write!(f, "{path}: {source}"),
            HostError::Tensors { path, what } => write!(f, "{path}: {what}"),
            HostError::Core(e) => write!(f, "{e}"),
            HostError::Input(s) => write!(f, "{s}"),
        }
    }
}

impl std::error::Error for HostError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            HostError::Io { source, .. } => Some(source),
            HostError::Core(e) => Some(e),
            _ => None,
        }
    }
}

impl From<propnet_core::Error> for HostError {
    fn from(e: propnet_core::Error) -> Self {
        HostError::Core(e)
    }
}

impl HostError {
    /// A closure that makes an I/O error at `path` a [`HostError::Io`]:
    /// `.map_err(HostError::io_at(path))`.
    pub fn io_at(path: &std::path::Path) -> impl Fn(std::io::Error) -> HostError + Copy + '_ {
        move |source| HostError::Io {
            path: path.display().to_string(),
            source,
        }
    }
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, HostError>;
