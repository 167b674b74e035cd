//! Resizes over (T, V): bilinear with align_corners=True (TFGCN, MMGCN) and nearest (PGCN).

use super::{dispatch_elements, nctv};
use crate::device::{Context, Kernel};
use crate::error::{Error, Result};
use crate::tensor::GpuTensor;

const RESIZE: Kernel = Kernel {
    name: "resize",
    source: include_str!("../../kernels/resize.wgsl"),
    entry: "main",
};

/// How [`resize`] samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Resize {
    /// `F.interpolate(mode='nearest')`: source `floor(dst * in / out)`.
    Nearest,
    /// `F.interpolate(mode='bilinear', align_corners=True)`: source `dst * (in-1) / (out-1)`.
    BilinearAlignCorners,
}

/// Shape rule of [`resize`]: x (N, C, T, V) -> (N, C, To, Vo), To, Vo >= 1.
pub fn resize_shape(x: &[usize], out_t: usize, out_v: usize) -> Result<[usize; 4]> {
    let [n, c, _, _] = nctv("resize", "x", x)?;
    if out_t == 0 || out_v == 0 {
        return Err(Error::param(
            "resize",
            format!("output size ({out_t}, {out_v}) has a zero"),
        ));
    }
    Ok([n, c, out_t, out_v])
}

/// Resize of x (N, C, T, V) to (N, C, To, Vo). Kernel `kernels/resize.wgsl`.
pub fn resize(
    ctx: &Context,
    x: &GpuTensor,
    out_t: usize,
    out_v: usize,
    mode: Resize,
) -> Result<GpuTensor> {
    const OP: &str = "resize";
    let out = resize_shape(x.shape(), out_t, out_v)?;
    let y = GpuTensor::uninit_as(ctx, OP, &out, x.precision())?;
    let params = [x.shape()[2], x.shape()[3], out_t, out_v];
    dispatch_elements(
        ctx,
        &RESIZE,
        &[(
            "BILINEAR",
            (mode == Resize::BilinearAlignCorners) as u8 as f64,
        )],
        out.iter().product(),
        &params,
        &[x.binding(), y.binding()],
    )?;
    Ok(y)
}
