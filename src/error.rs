//! The one error type of the crate: each variant says what was expected and what was found.

use std::fmt;
use std::path::PathBuf;

/// Which limit an [`Error::Limit`] is about.
/// Not `#[non_exhaustive]`: the Python and C boundaries match every kind, so a new one is a
/// change they must make.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum LimitKind {
    /// One tensor per storage binding (the adapter's `max_storage_buffer_binding_size`):
    /// fewer windows at a time would fit.
    StorageBinding,
    /// The device's largest buffer (`max_buffer_size`).
    Buffer,
    /// A workgroup's size, memory or count.
    Workgroup,
    /// llvmpipe's loop budget per kernel invocation.
    LoopBudget,
    /// A size the kernels take as a u32.
    U32,
    /// The host's memory.
    HostMemory,
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// No wgpu adapter at all.
    #[error(
        "no GPU or software adapter was found (backends tried: {backends}). On Linux without a \
         GPU install Mesa's lavapipe: `apt-get install mesa-vulkan-drivers`; or use the native \
         CPU executor (the `cpu` device), which needs no adapter"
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

    /// Work that would exceed one of the adapter's limits or the host's memory.
    #[error("{op}: {what} needs {needed} but the limit is {limit}")]
    Limit {
        op: &'static str,
        /// Which limit: what a caller can do about it depends on this, not on `what`.
        kind: LimitKind,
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

    /// A checkpoint that does not fit the model: every problem found, each by name.
    #[error("{origin}: {} problem(s) with the weights:\n{}", problems.len(), list_problems(problems))]
    Weights {
        origin: String,
        problems: Vec<WeightProblem>,
    },

    /// Something the caller gave us is malformed (a setting, a file's content).
    #[error("{what}: {message}")]
    Invalid { what: String, message: String },
}

fn list_problems(problems: &[WeightProblem]) -> String {
    problems
        .iter()
        .map(|p| format!("  - {p}"))
        .collect::<Vec<_>>()
        .join("\n")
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

    #[cfg(feature = "gpu")]
    pub(crate) fn gpu(context: impl Into<String>, message: impl ToString) -> Self {
        Self::Gpu {
            context: context.into(),
            message: message.to_string(),
        }
    }
}

/// What is wrong with one name of a checkpoint.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum WeightProblem {
    /// The model needs this name and the file lacks it.
    Missing { name: String, expected: String },
    /// The file has the name with another shape.
    Misshapen {
        name: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    /// The file has a name the model does not use.
    Unused { name: String, shape: Vec<usize> },
    /// A value the model cannot use (e.g. a BatchNorm variance that is not positive).
    Invalid { name: String, message: String },
}

impl fmt::Display for WeightProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Missing { name, expected } => write!(f, "missing `{name}` (expected {expected})"),
            Self::Misshapen {
                name,
                expected,
                found,
            } => write!(f, "`{name}` has shape {found:?}, expected {expected:?}"),
            Self::Unused { name, shape } => {
                write!(
                    f,
                    "unused `{name}` {shape:?}: no part of the model reads it"
                )
            }
            Self::Invalid { name, message } => write!(f, "`{name}`: {message}"),
        }
    }
}
