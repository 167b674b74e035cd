//! Elementwise ops: ReLU, sigmoid, tanh, and sums (with an optional ReLU).

use super::Activation;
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

fn len_of(op: &'static str, t: &GpuTensor) -> Result<u32> {
    u32::try_from(t.numel()).map_err(|_| Error::Limit {
        op,
        what: "elements",
        needed: t.numel() as u64,
        limit: u32::MAX as u64,
    })
}

/// `y = op(x)`, any shape. Kernel `kernels/elementwise.wgsl` (entry `unary`).
pub fn unary(ctx: &Context, x: &GpuTensor, op: Unary) -> Result<GpuTensor> {
    let len = len_of("unary", x)?;
    let y = GpuTensor::uninit(ctx, "unary", x.shape())?;
    ctx.dispatch(
        &UNARY,
        &[("OP", op.code())],
        bytemuck::cast_slice(&[len, 0, 0, 0]),
        &[x.binding(), y.binding()],
        ctx.grid_1d("unary", (len as u64).div_ceil(256))?,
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
    let len = len_of("add", a)?;
    let y = GpuTensor::uninit(ctx, "add", a.shape())?;
    ctx.dispatch(
        &ADD,
        &[("RELU", act.is_relu() as u8 as f64)],
        bytemuck::cast_slice(&[len, 0, 0, 0]),
        &[a.binding(), b.binding(), y.binding()],
        ctx.grid_1d("add", (len as u64).div_ceil(256))?,
    )?;
    Ok(y)
}
