//! Layout ops: concatenation along channels.

use crate::device::{Context, Kernel};
use crate::error::{Error, Result};
use crate::tensor::GpuTensor;

const COPY_CHANNELS: Kernel = Kernel {
    name: "copy_channels",
    source: include_str!("../../kernels/copy_channels.wgsl"),
    entry: "main",
};

/// Output shape of [`concat_channels`]: inputs (N, C_i, ...rest) with one N and one rest.
pub fn concat_shape(shapes: &[&[usize]]) -> Result<Vec<usize>> {
    const OP: &str = "concat_channels";
    let first = *shapes
        .first()
        .ok_or_else(|| Error::shape(OP, "at least one input", "none"))?;
    if first.len() < 2 {
        return Err(Error::shape(
            OP,
            "inputs of shape (N, C, ...)",
            format!("{first:?}"),
        ));
    }
    for s in &shapes[1..] {
        if s.len() != first.len() || s[0] != first[0] || s[2..] != first[2..] {
            return Err(Error::shape(
                OP,
                format!("inputs like {first:?} in every axis but 1"),
                format!("{s:?}"),
            ));
        }
    }
    let mut out = first.to_vec();
    out[1] = shapes.iter().map(|s| s[1]).sum();
    Ok(out)
}

/// Concatenation along axis 1. xs: (N, C_i, ...rest); y: (N, sum C_i, ...rest). One dispatch
/// of `kernels/copy_channels.wgsl` per input.
pub fn concat_channels(ctx: &Context, xs: &[&GpuTensor]) -> Result<GpuTensor> {
    const OP: &str = "concat_channels";
    let shapes: Vec<&[usize]> = xs.iter().map(|x| x.shape()).collect();
    let out = concat_shape(&shapes)?;
    let y = GpuTensor::uninit(ctx, OP, &out)?;
    let rest: usize = out[2..].iter().product();
    let mut offset = 0;
    for x in xs {
        let len = u32::try_from(x.numel()).map_err(|_| Error::Limit {
            op: OP,
            what: "elements",
            needed: x.numel() as u64,
            limit: u32::MAX as u64,
        })?;
        let params = [
            len,
            x.shape()[1] as u32,
            out[1] as u32,
            rest as u32,
            offset as u32,
            0,
            0,
            0,
        ];
        ctx.dispatch(
            &COPY_CHANNELS,
            &[],
            bytemuck::cast_slice(&params),
            &[x.binding(), y.binding()],
            ctx.grid_1d(OP, (len as u64).div_ceil(256))?,
        )?;
        offset += x.shape()[1];
    }
    Ok(y)
}
