//! The wgpu wrappers of the per-channel affine that BatchNorm folds into.
//! Parameters and shape rules: [`crate::ops::normalization`]; kernels: `kernels/`.

use super::dispatch_elements;
use super::params::*;
use crate::device::Overrides;
use crate::device::kernel;
use crate::device::{Context, Kernel};
use crate::error::Result;
use crate::ops::Activation;
use crate::tensor::GpuTensor;

const AFFINE: Kernel = kernel!(channel_affine);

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
