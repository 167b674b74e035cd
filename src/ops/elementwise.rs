//! Elementwise ops: ReLU, sigmoid, tanh, and sums (with an optional ReLU).

use super::{Activation, dispatch_elements};
use crate::device::{Context, Kernel};
use crate::error::{Error, Result};
use crate::tensor::GpuTensor;

const UNARY: Kernel = Kernel {
    name: "elementwise",
    source: include_str!("../../kernels/elementwise.wgsl"),
    entry: "unary",
};
const ADD: Kernel = Kernel {
    name: "add",
    source: include_str!("../../kernels/add.wgsl"),
    entry: "main",
};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Unary {
    Relu,
    Sigmoid,
    Tanh,
}

impl Unary {
    fn code(self) -> f64 {
        match self {
            Self::Relu => 0.0,
            Self::Sigmoid => 1.0,
            Self::Tanh => 2.0,
        }
    }
}

/// `y = op(x)`, any shape. Kernel `kernels/elementwise.wgsl` (entry `unary`).
pub fn unary(ctx: &Context, x: &GpuTensor, op: Unary) -> Result<GpuTensor> {
    let y = GpuTensor::uninit_as(ctx, "unary", x.shape(), x.precision())?;
    dispatch_elements(
        ctx,
        &UNARY,
        &[("OP", op.code())],
        x.numel(),
        &[],
        &[x.binding(), y.binding()],
    )?;
    Ok(y)
}

/// Shape rule of [`add`]: both inputs the same shape.
pub fn add_shape(a: &[usize], b: &[usize]) -> Result<Vec<usize>> {
    if a != b {
        return Err(Error::shape(
            "add",
            format!("b of the same shape as a, {a:?}"),
            format!("{b:?}"),
        ));
    }
    Ok(a.to_vec())
}

/// `y = act(a + b)`, a and b of one shape. Kernel `kernels/add.wgsl`.
pub fn add(ctx: &Context, a: &GpuTensor, b: &GpuTensor, act: Activation) -> Result<GpuTensor> {
    add_shape(a.shape(), b.shape())?;
    let y = GpuTensor::uninit_as(ctx, "add", a.shape(), a.precision())?;
    dispatch_elements(
        ctx,
        &ADD,
        &[("RELU", act.is_relu() as u8 as f64)],
        a.numel(),
        &[],
        &[a.binding(), b.binding(), y.binding()],
    )?;
    Ok(y)
}
