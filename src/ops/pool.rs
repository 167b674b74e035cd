//! Pooling over (T, V): max pooling along T (TFGCN's max-pool branch) and adaptive average
//! pooling with PyTorch's bin rule (time means, pyramid pooling, node resampling).

use super::nctv;
use crate::error::{Error, Result};

/// A K x 1 max pooling window along T.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MaxPool {
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
}

/// Shape rule of [`Backend::max_pool_temporal`](crate::backend::Backend::max_pool_temporal): x (N, C, T, V), scale and shift (C) ->
/// (N, C, (T + 2p - K) / s + 1, V). PyTorch's rule that padding is at most half the kernel
/// holds, so every window sees at least one frame.
pub fn max_pool_shape(
    x: &[usize],
    affine: Option<(&[usize], &[usize])>,
    p: MaxPool,
) -> Result<[usize; 4]> {
    const OP: &str = "max_pool_temporal";
    let [n, c, t, v] = nctv(OP, "x", x)?;
    if p.kernel == 0 || p.stride == 0 || 2 * p.padding > p.kernel {
        return Err(Error::param(
            OP,
            format!(
                "kernel {} and stride {} must be at least 1 and padding {} at most half the kernel",
                p.kernel, p.stride, p.padding
            ),
        ));
    }
    if t + 2 * p.padding < p.kernel {
        return Err(Error::shape(
            OP,
            format!("at least {} frames", p.kernel - 2 * p.padding),
            format!("T = {t}"),
        ));
    }
    if let Some((scale, shift)) = affine
        && (scale != [c] || shift != [c])
    {
        return Err(Error::shape(
            OP,
            format!("scale and shift of shape [{c}]"),
            format!("{scale:?} and {shift:?}"),
        ));
    }
    Ok([n, c, (t + 2 * p.padding - p.kernel) / p.stride + 1, v])
}

/// Shape rule of [`Backend::adaptive_avg_pool`](crate::backend::Backend::adaptive_avg_pool): x (N, C, T, V) -> (N, C, To, Vo), To, Vo >= 1.
pub fn adaptive_pool_shape(x: &[usize], out_t: usize, out_v: usize) -> Result<[usize; 4]> {
    const OP: &str = "adaptive_avg_pool";
    let [n, c, _, _] = nctv(OP, "x", x)?;
    if out_t == 0 || out_v == 0 {
        return Err(Error::param(
            OP,
            format!("output size ({out_t}, {out_v}) has a zero"),
        ));
    }
    Ok([n, c, out_t, out_v])
}
