//! The GPU executor: every op records its kernel into the context's open encoder; nothing
//! runs until a download (or [`Context::submit`]).

use std::sync::Arc;

use mmgcn_reference::HostTensor;

use super::Backend;
use crate::device::{Context, Precision};
use crate::error::Result;
use crate::ops::conv::{self, NodeConv, Pointwise, Temporal};
use crate::ops::elementwise::{self, Unary};
use crate::ops::encoding::{self, Sinusoidal};
use crate::ops::pool::{self, MaxPool};
use crate::ops::resize::{self, Resize};
use crate::ops::volume::{self, Conv3d};
use crate::ops::{self, Activation, graph_conv, layout, normalization};
use crate::tensor::GpuTensor;
use mmgcn_reference::Window3d;

/// The WGSL kernels on one wgpu device.
#[derive(Clone, Debug)]
pub struct Gpu {
    ctx: Arc<Context>,
    /// Stores f32 whatever the context stores ([`Backend::widened`]).
    wide: bool,
}

impl Gpu {
    pub fn new(ctx: Arc<Context>) -> Self {
        Self { ctx, wide: false }
    }

    pub fn context(&self) -> &Arc<Context> {
        &self.ctx
    }
}

impl Backend for Gpu {
    type Tensor = GpuTensor;

    fn describe(&self) -> String {
        match self.ctx.precision() {
            Precision::F32 => format!("gpu: {}", self.ctx.adapter()),
            p => format!("gpu: {} ({p} storage)", self.ctx.adapter()),
        }
    }

    fn max_binding_bytes(&self) -> Option<u64> {
        Some(self.ctx.max_binding_size())
    }

    fn flush_recorded(&self) -> Result<()> {
        self.ctx.submit()
    }

    fn buffer_stats(&self) -> Option<super::BufferStats> {
        let p = self.ctx.stats().pool;
        Some(super::BufferStats {
            allocations: p.allocations,
            allocated_bytes: p.allocated_bytes,
        })
    }

    fn device_stats(&self) -> Option<crate::device::DeviceStats> {
        Some(self.ctx.stats())
    }

    fn set_profiling(&self, on: bool) -> Result<()> {
        self.ctx.set_profiling(on)
    }

    fn profile(&self) -> Vec<(&'static str, crate::device::KernelTime)> {
        self.ctx.profile()
    }

    fn precision(&self) -> Precision {
        if self.wide {
            Precision::F32
        } else {
            self.ctx.precision()
        }
    }

    fn widened(&self) -> Self {
        Self {
            ctx: Arc::clone(&self.ctx),
            wide: true,
        }
    }

    fn upload(&self, host: &HostTensor) -> Result<GpuTensor> {
        GpuTensor::upload_as(&self.ctx, host, self.precision())
    }

    fn upload_f32(&self, host: &HostTensor) -> Result<GpuTensor> {
        GpuTensor::upload_as(&self.ctx, host, Precision::F32)
    }

    fn to_storage(&self, t: &GpuTensor) -> Result<GpuTensor> {
        match self.wide {
            true => ops::convert::to_f32(&self.ctx, t),
            false => ops::convert::to_storage(&self.ctx, t),
        }
    }

    fn to_f32(&self, t: &GpuTensor) -> Result<GpuTensor> {
        ops::convert::to_f32(&self.ctx, t)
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
        layout::concat_channels(&self.ctx, xs, None, Activation::None)
    }

    fn concat_residual(
        &self,
        xs: &[&GpuTensor],
        residual: Option<&GpuTensor>,
        act: Activation,
    ) -> Result<GpuTensor> {
        layout::concat_channels(&self.ctx, xs, residual, act)
    }

    fn narrow_channels(&self, x: &GpuTensor, start: usize, len: usize) -> Result<GpuTensor> {
        layout::narrow_channels(&self.ctx, x, start, len)
    }

    fn pgcn_attention(
        &self,
        proj: &GpuTensor,
        coef: &GpuTensor,
        adj: &GpuTensor,
    ) -> Result<GpuTensor> {
        graph_conv::pgcn_attention(&self.ctx, proj, coef, adj)
    }

    fn graph_aggregate(&self, x: &GpuTensor, adj: &GpuTensor) -> Result<GpuTensor> {
        graph_conv::graph_aggregate(&self.ctx, x, adj)
    }

    fn ctr_relation(&self, proj: &GpuTensor, subsets: usize) -> Result<GpuTensor> {
        graph_conv::ctr_relation(&self.ctx, proj, subsets)
    }

    fn ctr_aggregate(
        &self,
        x3: &GpuTensor,
        adj: &GpuTensor,
        pa: &GpuTensor,
        shift: &GpuTensor,
        residual: Option<&GpuTensor>,
        act: Activation,
    ) -> Result<GpuTensor> {
        graph_conv::ctr_aggregate(&self.ctx, x3, adj, pa, shift, residual, act)
    }

    fn max_pool_temporal(
        &self,
        x: &GpuTensor,
        affine: Option<(&GpuTensor, &GpuTensor)>,
        p: MaxPool,
    ) -> Result<GpuTensor> {
        pool::max_pool_temporal(&self.ctx, x, affine, p)
    }

    fn adaptive_avg_pool(&self, x: &GpuTensor, out_t: usize, out_v: usize) -> Result<GpuTensor> {
        pool::adaptive_avg_pool(&self.ctx, x, out_t, out_v)
    }

    fn resize(&self, x: &GpuTensor, out_t: usize, out_v: usize, mode: Resize) -> Result<GpuTensor> {
        resize::resize(&self.ctx, x, out_t, out_v, mode)
    }

    fn node_conv(
        &self,
        x: &GpuTensor,
        w: &GpuTensor,
        bias: Option<&GpuTensor>,
        p: NodeConv,
    ) -> Result<GpuTensor> {
        conv::node_conv(&self.ctx, x, w, bias, p)
    }

    fn conv3d(
        &self,
        x: &GpuTensor,
        w: &GpuTensor,
        bias: Option<&GpuTensor>,
        p: Conv3d,
    ) -> Result<GpuTensor> {
        volume::conv3d(&self.ctx, x, w, bias, p)
    }

    fn max_pool3d(&self, x: &GpuTensor, win: Window3d) -> Result<GpuTensor> {
        volume::max_pool3d(&self.ctx, x, win)
    }

    fn layer_norm(&self, x: &GpuTensor, eps: f64) -> Result<GpuTensor> {
        volume::layer_norm(&self.ctx, x, eps)
    }
}
