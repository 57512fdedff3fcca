//! The library's error type: every failure names what went wrong and, where it helps, what to do.

use std::path::PathBuf;

/// Result alias used throughout the crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything the engine can fail with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// No adapter could be found or opened.
    #[error("{0}")]
    NoAdapter(String),

    /// The device refused the request (limits, features, device creation).
    #[error("GPU device: {0}")]
    Device(String),

    /// A wgpu validation or out-of-memory error caught by an error scope.
    #[error("wgpu error during {context}: {message}")]
    Wgpu { context: String, message: String },

    /// The device was lost (driver reset, `Device::destroy`, out of memory on some drivers).
    #[error("GPU device lost: {0}")]
    DeviceLost(String),

    /// Shapes do not fit together; both shapes are named.
    #[error("shape mismatch in {op}: {detail}")]
    Shape { op: &'static str, detail: String },

    /// A request exceeds a device limit; names the limit, the adapter and what to change.
    #[error("{0}")]
    Limit(String),

    /// An argument out of its valid range.
    #[error("invalid argument: {0}")]
    InvalidArgument(String),

    /// Autograd misuse (backward from a non-scalar, from a tensor without graph, ...).
    #[error("autograd: {0}")]
    Autograd(String),

    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A file was read but its content is not what was expected.
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },

    /// A numerical failure, such as a non-finite loss.
    #[error("{0}")]
    NonFinite(String),

    /// Work stopped on request before it finished (the run can be resumed).
    #[error("interrupted: {0}")]
    Interrupted(String),
}

impl Error {
    pub(crate) fn shape(op: &'static str, detail: impl Into<String>) -> Self {
        Error::Shape { op, detail: detail.into() }
    }
}
