//! The ops' definitions, one file per family: each op's parameters and its shape rule, shared
//! by every executor (so all of them refuse the same inputs with the same message). Nothing
//! here runs an op: the executors are in [`crate::backend`].

pub mod conv;
pub mod elementwise;
pub mod encoding;
pub mod graph_conv;
pub mod layout;
pub mod normalization;
pub mod pool;
pub mod resize;
pub mod volume;

use crate::error::{Error, Result};

/// What follows an op's sum, fused into its kernel.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Activation {
    #[default]
    None,
    Relu,
}

impl Activation {
    pub(crate) fn is_relu(self) -> bool {
        self == Self::Relu
    }
}

/// FLOPs (2 per multiply-add) of a conv of weights `w_numel` into `out`: every output takes
/// one multiply-add per weight of its output channel (`out[1]` channels). Counted by the
/// executors' profiles and device counters.
pub fn conv_flops(out: &[usize], w_numel: usize) -> u64 {
    let per_output = w_numel / out.get(1).copied().unwrap_or(1).max(1);
    2 * (out.iter().product::<usize>() * per_output) as u64
}

pub(crate) fn nctv(op: &'static str, what: &str, shape: &[usize]) -> Result<[usize; 4]> {
    match *shape {
        [n, c, t, v] if n * c * t * v > 0 => Ok([n, c, t, v]),
        _ => Err(Error::shape(
            op,
            format!("{what} of shape (N, C, T, V) with no zero dimension"),
            format!("{shape:?}"),
        )),
    }
}

/// The element count of a tensor of `shape`, or an error naming `op` when the shape has no
/// dimension or a zero-sized one (no executor makes such a tensor).
pub(crate) fn tensor_shape(op: &'static str, shape: &[usize]) -> Result<usize> {
    if shape.is_empty() || shape.contains(&0) {
        return Err(Error::shape(
            op,
            "a shape with no zero-sized dimension",
            format!("{shape:?}"),
        ));
    }
    Ok(shape.iter().product())
}

/// Checks that an optional tensor has exactly `want`.
pub(crate) fn expect_shape(
    op: &'static str,
    what: &str,
    found: Option<&[usize]>,
    want: &[usize],
) -> Result<()> {
    match found {
        Some(s) if s != want => Err(Error::shape(
            op,
            format!("{what} of shape {want:?}"),
            format!("{s:?}"),
        )),
        _ => Ok(()),
    }
}
