//! The wgpu wrappers of ReLU, sigmoid, tanh and sums.
//! Parameters and shape rules: [`crate::ops::elementwise`]; kernels: `kernels/`.

use super::dispatch_elements;
use super::elements;
use super::params::*;
use crate::device::Overrides;
use crate::device::kernel;
use crate::device::{Context, Kernel};
use crate::error::Result;
use crate::gpu_tensor::GpuTensor;
use crate::ops::Activation;
use crate::ops::elementwise::*;

const UNARY: Kernel = kernel!(elementwise, "unary");

const ADD: Kernel = kernel!(add);

/// `y = op(x)`, any shape. Kernel `kernels/shared/elementwise.wgsl` (entry `unary`).
pub fn unary(ctx: &Context, x: &GpuTensor, op: Unary) -> Result<GpuTensor> {
    let params = LenParams {
        len: elements("unary", x.numel())?,
        ..Default::default()
    };
    let code = Overrides::new().value("OP", unary_code(op));
    super::map_elements(ctx, ("unary", &UNARY), &code, x, x.shape(), params)
}

/// `y = act(a + b)`, a and b of one shape. Kernel `kernels/shared/add.wgsl`.
pub fn add(ctx: &Context, a: &GpuTensor, b: &GpuTensor, act: Activation) -> Result<GpuTensor> {
    let y = GpuTensor::uninit_as(ctx, "add", a.shape(), a.precision())?;
    dispatch_elements(
        ctx,
        &ADD,
        &Overrides::new().flag("RELU", act.is_relu()),
        a.numel(),
        LenParams {
            len: elements("add", a.numel())?,
            ..Default::default()
        },
        &[a.binding(), b.binding(), y.binding()],
    )?;
    Ok(y)
}

/// `elementwise.wgsl`'s `OP` override constant for `op`.
fn unary_code(op: Unary) -> f64 {
    match op {
        Unary::Relu => 0.0,
        Unary::Sigmoid => 1.0,
        Unary::Tanh => 2.0,
    }
}
