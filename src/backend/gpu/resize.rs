//! The wgpu wrappers of bilinear and nearest resizes over (T, V).
//! Parameters and shape rules: [`crate::ops::resize`]; kernels: `kernels/`.

use super::map_elements;
use crate::device::Overrides;
use crate::device::kernel;
use crate::device::{Context, Kernel};
use crate::error::Result;
use crate::gpu_tensor::GpuTensor;
use crate::ops::resize::*;

const RESIZE: Kernel = kernel!(resize);

/// Resize of x (N, C, T, V) to (N, C, To, Vo). Kernel `kernels/shared/resize.wgsl`.
pub fn resize(
    ctx: &Context,
    out: [usize; 4],
    x: &GpuTensor,
    _out_t: usize,
    _out_v: usize,
    mode: Resize,
) -> Result<GpuTensor> {
    const OP: &str = "resize";
    let params = super::pool::resample_params(OP, x.shape(), out)?;
    let bilinear = Overrides::new().flag("BILINEAR", mode == Resize::BilinearAlignCorners);
    map_elements(ctx, (OP, &RESIZE), &bilinear, x, &out, params)
}
