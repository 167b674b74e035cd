//! The wgpu wrappers of the per-channel affine that BatchNorm folds into, and of LayerNorm.
//! Parameters and shape rules: [`crate::ops::normalization`]; kernels: `kernels/`.

use super::params::*;
use super::{dispatch_elements, u32_of};
use crate::device::Overrides;
use crate::device::kernel;
use crate::device::{Context, Kernel};
use crate::error::{Error, Result};
use crate::gpu_tensor::GpuTensor;
use crate::ops::Activation;

const AFFINE: Kernel = kernel!(channel_affine);
const LAYER_NORM: Kernel = kernel!(layer_norm);

/// `y[n, c, t, v] = act((x[n, c, t, v] - centre[p]) * scale[p] + shift[p])`, p = c or (c, v).
///
/// x, y: (N, C, T, V); centre, scale, shift: (C) or (C, V). Kernel
/// `kernels/shared/channel_affine.wgsl`.
pub fn channel_affine(
    ctx: &Context,
    out: [usize; 4],
    x: &GpuTensor,
    centre: &GpuTensor,
    scale: &GpuTensor,
    shift: &GpuTensor,
    act: Activation,
) -> Result<GpuTensor> {
    let [_, c, t, v] = out;
    let per_node = scale.shape().len() == 2;
    // In the precision of its input: data_bn normalises f32 coordinates in an f16 context.
    let y = GpuTensor::uninit_as(ctx, "channel_affine", x.shape(), x.precision())?;
    dispatch_elements(
        ctx,
        &AFFINE,
        &Overrides::new().flag("RELU", act.is_relu()),
        x.numel(),
        {
            let c_stride = if per_node { v } else { 1 };
            let [len, c, t, v, c_stride, v_stride] = u32s(
                "channel_affine",
                [x.numel(), c, t, v, c_stride, per_node as usize],
            )?;
            AffineParams {
                len,
                c,
                t,
                v,
                c_stride,
                v_stride,
                ..Default::default()
            }
        },
        &[
            x.binding(),
            centre.binding(),
            scale.binding(),
            shift.binding(),
            y.binding(),
        ],
    )?;
    Ok(y)
}

/// LayerNorm over all axes but the first, weight 1 and bias 0: `(x - mean) / sqrt(var + eps)`
/// per sample. x: (N, ...). Kernel `kernels/shared/layer_norm.wgsl` (one workgroup per sample).
pub fn layer_norm(ctx: &Context, x: &GpuTensor, eps: f64) -> Result<GpuTensor> {
    const OP: &str = "layer_norm";
    let n = x.shape()[0];
    let per = x.numel() / n;
    // Three strided passes of 256 invocations and two 8-step tree reductions.
    let pass = super::nested_loop_trips(&[per.div_ceil(256) as u64]);
    ctx.check_loop_trips(OP, 3 * pass + 2 * super::nested_loop_trips(&[8]))?;
    let y = GpuTensor::uninit_as(ctx, OP, x.shape(), x.precision())?;
    let params = LayerNormParams {
        n: u32_of(OP, "batch", n)?,
        len: u32_of(OP, "elements per sample", per)?,
        ..Default::default()
    };
    let max = ctx.limits().max_compute_workgroups_per_dimension as usize;
    if n > max {
        return Err(Error::Limit {
            kind: crate::error::LimitKind::Workgroup,
            op: OP,
            what: "samples (one workgroup each)",
            needed: n as u64,
            limit: max as u64,
        });
    }
    ctx.dispatch(
        &LAYER_NORM,
        &Overrides::new().value("EPS", eps),
        bytemuck::bytes_of(&params),
        &[x.binding(), y.binding()],
        [n as u32, 1, 1],
    )?;
    Ok(y)
}
