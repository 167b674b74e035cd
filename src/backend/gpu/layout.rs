//! The wgpu wrappers of concatenation along channels and channel windows.
//! Parameters and shape rules: [`crate::ops::layout`]; kernels: `kernels/`.

use super::dispatch_elements;
use super::params::*;
use crate::device::Overrides;
use crate::device::kernel;
use crate::device::{Context, Kernel};
use crate::error::Result;
use crate::gpu_tensor::GpuTensor;
use crate::ops::Activation;
use crate::ops::layout::*;

const CONCAT_CHANNELS: Kernel = kernel!(concat_channels);

const COPY_CHANNELS: Kernel = kernel!(copy_channels);

/// Records one copy of `count` channels from `x` (from channel `src`) into `y` (at `dst`).
fn copy_channels(
    ctx: &Context,
    x: &GpuTensor,
    y: &GpuTensor,
    (src, dst, count): (usize, usize, usize),
) -> Result<()> {
    let rest: usize = x.shape()[2..].iter().product();
    let len = x.shape()[0] * count * rest;
    let [len, count, cx, cy, rest, src_offset, dst_offset] = u32s(
        "copy_channels",
        [len, count, x.shape()[1], y.shape()[1], rest, src, dst],
    )?;
    let params = CopyParams {
        len,
        count,
        cx,
        cy,
        rest,
        src_offset,
        dst_offset,
        _pad: 0,
    };
    dispatch_elements(
        ctx,
        &COPY_CHANNELS,
        &Overrides::new(),
        len as usize,
        params,
        &[x.binding(), y.binding()],
    )
}

/// Concatenation along axis 1 with an optional residual and activation:
/// `y = act(concat(xs) + residual)`. xs: (N, C_i, ...rest); residual and y: (N, sum C_i,
/// ...rest). One dispatch of `kernels/shared/concat_channels.wgsl` per 6 inputs (the models
/// concatenate 2 to 6), each applying the residual and activation to its window.
pub fn concat_channels(
    ctx: &Context,
    xs: &[&GpuTensor],
    residual: Option<&GpuTensor>,
    act: Activation,
) -> Result<GpuTensor> {
    const OP: &str = "concat_channels";
    let shapes: Vec<&[usize]> = xs.iter().map(|x| x.shape()).collect();
    let out = concat_shape(&shapes)?;
    crate::ops::expect_shape(
        "concat_residual",
        "residual",
        residual.map(|r| r.shape()),
        &out,
    )?;
    let y = GpuTensor::uninit_as(
        ctx,
        OP,
        &out,
        xs.first().map_or(ctx.precision(), |x| x.precision()),
    )?;
    let rest: usize = out[2..].iter().product();
    let unused = ctx.unused_binding();
    let constants = Overrides::new()
        .flag("HAS_RESIDUAL", residual.is_some())
        .flag("RELU", act.is_relu());
    let mut offset = 0;
    for part in xs.chunks(CONCAT_INPUTS) {
        // Cumulative channel counts, the total repeated past the last input.
        let mut ends = [0usize; 8];
        let mut total = 0;
        for (p, end) in ends.iter_mut().enumerate() {
            total += part.get(p).map_or(0, |x| x.shape()[1]);
            *end = total;
        }
        let mut bindings: Vec<_> = (0..CONCAT_INPUTS)
            .map(|p| part.get(p).map_or(unused, |x| x.binding()))
            .collect();
        bindings.push(residual.map_or(unused, |r| r.binding()));
        bindings.push(y.binding());
        let len = out[0] * total * rest;
        let [len32, rest32, cy, dst_offset] = u32s(OP, [len, rest, out[1], offset])?;
        let params = ConcatParams {
            len: len32,
            rest: rest32,
            cy,
            dst_offset,
            ends: u32s(OP, ends)?,
        };
        dispatch_elements(ctx, &CONCAT_CHANNELS, &constants, len, params, &bindings)?;
        offset += total;
    }
    Ok(y)
}

/// Channels `start .. start + len` of x (N, C, ...rest) as a tensor (N, len, ...rest): for
/// one sample a view of x's buffer where the window starts at a bindable offset (no
/// dispatch), else a copy by one dispatch of `kernels/shared/copy_channels.wgsl`.
pub fn narrow_channels(
    ctx: &Context,
    out: Vec<usize>,
    x: &GpuTensor,
    start: usize,
    len: usize,
) -> Result<GpuTensor> {
    if let Some(view) = x.channel_window(start, len, ctx.storage_offset_alignment()) {
        return Ok(view);
    }
    let y = GpuTensor::uninit_as(ctx, "narrow_channels", &out, x.precision())?;
    copy_channels(ctx, x, &y, (start, 0, len))?;
    Ok(y)
}

/// Inputs `kernels/shared/concat_channels.wgsl` binds: with the residual and y, 8 storage buffers,
/// the most every adapter allows a stage.
const CONCAT_INPUTS: usize = 6;
