//! The wgpu wrappers of ReLU, sigmoid, tanh and sums.
//! Parameters and shape rules: [`crate::ops::elementwise`]; kernels: `kernels/`.

use super::dispatch_elements;
use super::elements;
use super::params::*;
use crate::device::Overrides;
use crate::device::{Context, Kernel};
use crate::error::Result;
use crate::ops::Activation;
use crate::ops::elementwise::*;
use crate::tensor::GpuTensor;

const UNARY: Kernel = Kernel {
    name: "elementwise",
    source: include_str!("../../../kernels/shared/elementwise.wgsl"),
    entry: "unary",
};

const ADD: Kernel = Kernel::main("add", include_str!("../../../kernels/shared/add.wgsl"));

/// `y = op(x)`, any shape. Kernel `kernels/elementwise.wgsl` (entry `unary`).
pub fn unary(ctx: &Context, x: &GpuTensor, op: Unary) -> Result<GpuTensor> {
    let y = GpuTensor::uninit_as(ctx, "unary", x.shape(), x.precision())?;
    dispatch_elements(
        ctx,
        &UNARY,
        &Overrides::new().value("OP", unary_code(op)),
        x.numel(),
        LenParams {
            len: elements("unary", x.numel())?,
            ..Default::default()
        },
        &[x.binding(), y.binding()],
    )?;
    Ok(y)
}

/// `y = act(a + b)`, a and b of one shape. Kernel `kernels/add.wgsl`.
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
