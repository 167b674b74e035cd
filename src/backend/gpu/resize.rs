//! The wgpu wrappers of bilinear and nearest resizes over (T, V).
//! Parameters and shape rules: [`crate::ops::resize`]; kernels: `kernels/`.

use super::dispatch_elements;
use crate::device::Overrides;
use crate::device::{Context, Kernel};
use crate::error::Result;
use crate::ops::resize::*;
use crate::tensor::GpuTensor;

const RESIZE: Kernel = Kernel::main(
    "resize",
    include_str!("../../../kernels/shared/resize.wgsl"),
);

/// Resize of x (N, C, T, V) to (N, C, To, Vo). Kernel `kernels/resize.wgsl`.
pub fn resize(
    ctx: &Context,
    out: [usize; 4],
    x: &GpuTensor,
    _out_t: usize,
    _out_v: usize,
    mode: Resize,
) -> Result<GpuTensor> {
    const OP: &str = "resize";
    let y = GpuTensor::uninit_as(ctx, OP, &out, x.precision())?;
    let params = super::pool::resample_params(OP, x.shape(), out)?;
    dispatch_elements(
        ctx,
        &RESIZE,
        &Overrides::new().flag("BILINEAR", mode == Resize::BilinearAlignCorners),
        out.iter().product(),
        params,
        &[x.binding(), y.binding()],
    )?;
    Ok(y)
}
