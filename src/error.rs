//! The one error type of the crate: each variant says what was expected and what was found.

use std::path::PathBuf;

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// No wgpu adapter at all.
    #[error(
        "no GPU or software adapter was found (backends tried: {backends}). On Linux without a \
         GPU install Mesa's lavapipe: `apt-get install mesa-vulkan-drivers`; or run the CPU \
         reference with `--device cpu`"
    )]
    NoAdapter { backends: String },

    /// Adapters exist, but none fits what was asked for.
    #[error("no adapter matches {wanted}; adapters found: {available}")]
    AdapterNotFound { wanted: String, available: String },

    #[error("could not open a device on adapter `{adapter}`: {reason}")]
    RequestDevice { adapter: String, reason: String },

    /// An op got tensors of shapes it cannot take.
    #[error("{op}: expected {expected}, found {found}")]
    Shape {
        op: &'static str,
        expected: String,
        found: String,
    },

    /// An op's parameters are out of range (zero stride, groups that do not divide, ...).
    #[error("{op}: invalid parameter: {message}")]
    Param { op: &'static str, message: String },

    /// Work that would exceed one of the adapter's limits.
    #[error("{op}: {what} needs {needed} but the adapter allows {limit}")]
    Limit {
        op: &'static str,
        what: &'static str,
        needed: u64,
        limit: u64,
    },

    /// wgpu reported an error (shader compilation, validation, device loss, mapping).
    #[error("GPU error in {context}: {message}")]
    Gpu { context: String, message: String },

    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },

    /// Something the caller gave us is malformed (a setting, a file's content).
    #[error("{what}: {message}")]
    Invalid { what: String, message: String },
}

impl Error {
    pub(crate) fn shape(
        op: &'static str,
        expected: impl Into<String>,
        found: impl Into<String>,
    ) -> Self {
        Self::Shape {
            op,
            expected: expected.into(),
            found: found.into(),
        }
    }

    pub(crate) fn param(op: &'static str, message: impl Into<String>) -> Self {
        Self::Param {
            op,
            message: message.into(),
        }
    }

    pub(crate) fn gpu(context: impl Into<String>, message: impl ToString) -> Self {
        Self::Gpu {
            context: context.into(),
            message: message.to_string(),
        }
    }
}
