//! Pooling over (T, V): max pooling along T (TFGCN's max-pool branch) and adaptive average
//! pooling with PyTorch's bin rule (time means, pyramid pooling, node resampling).

use super::{dispatch_elements, nctv};
use crate::device::{Context, Kernel};
use crate::error::{Error, Result};
use crate::tensor::GpuTensor;

const MAX_POOL_TEMPORAL: Kernel = Kernel {
    name: "max_pool_temporal",
    source: include_str!("../../kernels/max_pool_temporal.wgsl"),
    entry: "main",
};
const ADAPTIVE_AVG_POOL: Kernel = Kernel {
    name: "adaptive_avg_pool",
    source: include_str!("../../kernels/adaptive_avg_pool.wgsl"),
    entry: "main",
};

/// A K x 1 max pooling window along T.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MaxPool {
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
}

/// Shape rule of [`max_pool_temporal`]: x (N, C, T, V), scale and shift (C) ->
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

/// Max pooling along T, then an optional per-channel `y * scale + shift` (a BatchNorm).
///
/// x: (N, C, T, V); scale, shift: (C). y: (N, C, Tout, V). Kernel `kernels/max_pool_temporal.wgsl`.
pub fn max_pool_temporal(
    ctx: &Context,
    x: &GpuTensor,
    affine: Option<(&GpuTensor, &GpuTensor)>,
    p: MaxPool,
) -> Result<GpuTensor> {
    const OP: &str = "max_pool_temporal";
    let out = max_pool_shape(x.shape(), affine.map(|(a, b)| (a.shape(), b.shape())), p)?;
    let [_, c, t, v] = nctv(OP, "x", x.shape())?;
    ctx.check_loop_trips(OP, super::nested_loop_trips(&[p.kernel as u64]))?;
    // The BatchNorm's scale and shift are weights: f32 in every context (`weight_f32`).
    let affine = match affine {
        Some((a, b)) => Some((super::weight_f32(ctx, a)?, super::weight_f32(ctx, b)?)),
        None => None,
    };
    let affine = affine.as_ref().map(|(a, b)| (a, b));
    let y = GpuTensor::uninit_as(ctx, OP, &out, x.precision())?;
    let params = [c, t, out[2], v, p.kernel, p.stride, p.padding];
    let unused = ctx.unused_binding();
    dispatch_elements(
        ctx,
        &MAX_POOL_TEMPORAL,
        &[("HAS_AFFINE", affine.is_some() as u8 as f64)],
        out.iter().product(),
        &params,
        &[
            x.binding(),
            affine.map_or(unused, |a| a.0.raw_binding()),
            affine.map_or(unused, |a| a.1.raw_binding()),
            y.binding(),
        ],
    )?;
    Ok(y)
}

/// Shape rule of [`adaptive_avg_pool`]: x (N, C, T, V) -> (N, C, To, Vo), To, Vo >= 1.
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

/// Adaptive average pooling over (T, V) to (To, Vo): bin i of o over n inputs covers
/// `[floor(i*n/o), ceil((i+1)*n/o))`. x: (N, C, T, V); y: (N, C, To, Vo).
/// Kernel `kernels/adaptive_avg_pool.wgsl`.
pub fn adaptive_avg_pool(
    ctx: &Context,
    x: &GpuTensor,
    out_t: usize,
    out_v: usize,
) -> Result<GpuTensor> {
    const OP: &str = "adaptive_avg_pool";
    let out = adaptive_pool_shape(x.shape(), out_t, out_v)?;
    // A bin of o over n inputs holds at most ceil(n / o) + 1 of them.
    let bin = |n: usize, o: usize| (n.div_ceil(o) + 1).min(n) as u64;
    let cells = bin(x.shape()[2], out_t) * bin(x.shape()[3], out_v);
    ctx.check_loop_trips(OP, super::nested_loop_trips(&[cells]))?;
    let y = GpuTensor::uninit_as(ctx, OP, &out, x.precision())?;
    let params = [x.shape()[2], x.shape()[3], out_t, out_v];
    dispatch_elements(
        ctx,
        &ADAPTIVE_AVG_POOL,
        &[],
        out.iter().product(),
        &params,
        &[x.binding(), y.binding()],
    )?;
    Ok(y)
}
