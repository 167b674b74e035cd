//! The wgpu wrappers of max pooling along T and adaptive average pooling.
//! Parameters and shape rules: [`crate::ops::pool`]; kernels: `kernels/`.

use super::dispatch_elements;
use super::params::*;
use crate::device::Overrides;
use crate::device::kernel;
use crate::device::{Context, Kernel};
use crate::error::Result;
use crate::gpu_tensor::GpuTensor;
use crate::ops::nctv;
use crate::ops::pool::*;

const MAX_POOL_TEMPORAL: Kernel = kernel!(max_pool_temporal);

const ADAPTIVE_AVG_POOL: Kernel = kernel!(adaptive_avg_pool);

/// Max pooling along T, then an optional per-channel `y * scale + shift` (a BatchNorm).
///
/// x: (N, C, T, V); scale, shift: (C). y: (N, C, Tout, V). Kernel `kernels/shared/max_pool_temporal.wgsl`.
pub fn max_pool_temporal(
    ctx: &Context,
    out: [usize; 4],
    x: &GpuTensor,
    affine: Option<(&GpuTensor, &GpuTensor)>,
    p: MaxPool,
) -> Result<GpuTensor> {
    const OP: &str = "max_pool_temporal";
    let [_, c, t, v] = nctv(OP, "x", x.shape())?;
    ctx.check_loop_trips(OP, super::nested_loop_trips(&[p.kernel as u64]))?;
    // The BatchNorm's scale and shift are weights: f32 in every context (`weight_f32`).
    let affine = match affine {
        Some((a, b)) => Some((super::weight_f32(ctx, a)?, super::weight_f32(ctx, b)?)),
        None => None,
    };
    let affine = affine.as_ref().map(|(a, b)| (a, b));
    let y = GpuTensor::uninit_as(ctx, OP, &out, x.precision())?;
    let len: usize = out.iter().product();
    let [len, c, t_in, t_out, v, kernel, stride, padding] =
        u32s(OP, [len, c, t, out[2], v, p.kernel, p.stride, p.padding])?;
    let params = MaxPoolParams {
        len,
        c,
        t_in,
        t_out,
        v,
        kernel,
        stride,
        padding,
    };
    let unused = ctx.unused_binding();
    dispatch_elements(
        ctx,
        &MAX_POOL_TEMPORAL,
        &Overrides::new().flag("HAS_AFFINE", affine.is_some()),
        out.iter().product(),
        params,
        &[
            x.binding(),
            affine.map_or(unused, |a| a.0.raw_binding()),
            affine.map_or(unused, |a| a.1.raw_binding()),
            y.binding(),
        ],
    )?;
    Ok(y)
}

/// Adaptive average pooling over (T, V) to (To, Vo): bin i of o over n inputs covers
/// `[floor(i*n/o), ceil((i+1)*n/o))`. x: (N, C, T, V); y: (N, C, To, Vo).
/// Kernel `kernels/shared/adaptive_avg_pool.wgsl`.
pub fn adaptive_avg_pool(
    ctx: &Context,
    out: [usize; 4],
    x: &GpuTensor,
    out_t: usize,
    out_v: usize,
) -> Result<GpuTensor> {
    const OP: &str = "adaptive_avg_pool";
    // A bin of o over n inputs holds at most ceil(n / o) + 1 of them.
    let bin = |n: usize, o: usize| (n.div_ceil(o) + 1).min(n) as u64;
    let cells = bin(x.shape()[2], out_t) * bin(x.shape()[3], out_v);
    ctx.check_loop_trips(OP, super::nested_loop_trips(&[cells]))?;
    let params = resample_params(OP, x.shape(), out)?;
    let none = Overrides::new();
    super::map_elements(ctx, (OP, &ADAPTIVE_AVG_POOL), &none, x, &out, params)
}

/// The uniform of the resampling kernels (adaptive pooling, resizes) from x (N, C, T, V) to
/// `out` (N, C, To, Vo).
pub(super) fn resample_params(
    op: &'static str,
    x: &[usize],
    out: [usize; 4],
) -> Result<ResampleParams> {
    let len = out.iter().product();
    let [len, t_in, v_in, t_out, v_out] = u32s(op, [len, x[2], x[3], out[2], out[3]])?;
    Ok(ResampleParams {
        len,
        t_in,
        v_in,
        t_out,
        v_out,
        nearest_t: crate::ops::resize::nearest_scale(x[2], out[2]),
        nearest_v: crate::ops::resize::nearest_scale(x[3], out[3]),
        ..Default::default()
    })
}
