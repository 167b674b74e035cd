//! The GPU executor: every op records its kernel into the context's open encoder; nothing
//! runs until a download (or [`Context::submit`]).

use std::sync::Arc;

use mmgcn_reference::HostTensor;

use super::Backend;
use crate::device::Context;
use crate::error::Result;
use crate::ops::conv::{self, Pointwise, Temporal};
use crate::ops::elementwise::{self, Unary};
use crate::ops::encoding::{self, Sinusoidal};
use crate::ops::{Activation, layout, normalization};
use crate::tensor::GpuTensor;

/// The WGSL kernels on one wgpu device.
#[derive(Clone, Debug)]
pub struct Gpu {
    ctx: Arc<Context>,
}

impl Gpu {
    pub fn new(ctx: Arc<Context>) -> Self {
        Self { ctx }
    }

    pub fn context(&self) -> &Arc<Context> {
        &self.ctx
    }
}

impl Backend for Gpu {
    type Tensor = GpuTensor;

    fn describe(&self) -> String {
        format!("gpu: {}", self.ctx.adapter())
    }

    fn upload(&self, host: &HostTensor) -> Result<GpuTensor> {
        GpuTensor::upload(&self.ctx, host)
    }

    fn download(&self, t: &GpuTensor) -> Result<HostTensor> {
        t.download(&self.ctx)
    }

    fn shape<'a>(&self, t: &'a GpuTensor) -> &'a [usize] {
        t.shape()
    }

    fn reshape(&self, t: &GpuTensor, shape: &[usize]) -> Result<GpuTensor> {
        t.reshape(shape)
    }

    fn pointwise_conv(
        &self,
        x: &GpuTensor,
        w: &GpuTensor,
        bias: Option<&GpuTensor>,
        residual: Option<&GpuTensor>,
        p: Pointwise,
    ) -> Result<GpuTensor> {
        conv::pointwise_conv(&self.ctx, x, w, bias, residual, p)
    }

    fn temporal_conv(
        &self,
        x: &GpuTensor,
        w: &GpuTensor,
        bias: Option<&GpuTensor>,
        residual: Option<&GpuTensor>,
        p: Temporal,
    ) -> Result<GpuTensor> {
        conv::temporal_conv(&self.ctx, x, w, bias, residual, p)
    }

    fn channel_affine(
        &self,
        x: &GpuTensor,
        scale: &GpuTensor,
        shift: &GpuTensor,
        act: Activation,
    ) -> Result<GpuTensor> {
        normalization::channel_affine(&self.ctx, x, scale, shift, act)
    }

    fn sinusoidal_encoding(
        &self,
        x: &GpuTensor,
        scales: &GpuTensor,
        p: Sinusoidal,
    ) -> Result<GpuTensor> {
        encoding::sinusoidal_encoding(&self.ctx, x, scales, p)
    }

    fn unary(&self, x: &GpuTensor, op: Unary) -> Result<GpuTensor> {
        elementwise::unary(&self.ctx, x, op)
    }

    fn add(&self, a: &GpuTensor, b: &GpuTensor, act: Activation) -> Result<GpuTensor> {
        elementwise::add(&self.ctx, a, b, act)
    }

    fn concat_channels(&self, xs: &[&GpuTensor]) -> Result<GpuTensor> {
        layout::concat_channels(&self.ctx, xs)
    }
}
