//! Precision conversions: an f32 tensor to the context's storage precision and back. Both
//! are the identity (the same tensor, no dispatch) where the precisions already agree.

use super::params::LenParams;
use super::{dispatch_elements, elements};
use crate::device::Overrides;
use crate::device::kernel;
use crate::device::{Context, Kernel, Precision};
use crate::error::Result;
use crate::gpu_tensor::GpuTensor;

const CONVERT: Kernel = kernel!(convert);

/// x (any shape) in the context's storage precision.
pub fn to_storage(ctx: &Context, x: &GpuTensor) -> Result<GpuTensor> {
    if x.precision() == ctx.precision() {
        return Ok(x.clone());
    }
    // The context stores f16 and x is f32.
    let y = GpuTensor::uninit(ctx, "to_storage", x.shape())?;
    convert(ctx, x, &y, false)?;
    Ok(y)
}

/// x (any shape) stored in f32.
pub fn to_f32(ctx: &Context, x: &GpuTensor) -> Result<GpuTensor> {
    if x.precision() == Precision::F32 {
        return Ok(x.clone());
    }
    let y = GpuTensor::uninit_as(ctx, "to_f32", x.shape(), Precision::F32)?;
    convert(ctx, &y, x, true)?;
    Ok(y)
}

/// One dispatch between `wide` (f32) and `narrow` (storage precision): the kernel's f32
/// binding is bound raw, so the kernel compiles for the narrow tensor's precision.
fn convert(ctx: &Context, wide: &GpuTensor, narrow: &GpuTensor, to_f32: bool) -> Result<()> {
    let bindings = [wide.raw_binding(), narrow.binding()];
    let constants = Overrides::new().flag("TO_F32", to_f32);
    let len = wide.numel();
    let params = LenParams {
        len: elements("convert", len)?,
        ..Default::default()
    };
    dispatch_elements(ctx, &CONVERT, &constants, len, params, &bindings)
}
