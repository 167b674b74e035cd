//! The GPU executor: every op records its kernel into the context's open encoder; nothing
//! runs until a download (or [`Context::submit`]).

mod blocked_tiles;
mod conv;
mod convert;
pub mod coop;
mod coop_tiles;
mod elementwise;
mod encoding;
mod gemm;
mod graph_conv;
mod graph_tiles;
mod layout;
mod normalization;
mod params;
mod pool;
mod resize;
mod tiled_tiles;
pub mod tune;
mod volume;

use std::sync::Arc;

use mmgcn_reference::HostTensor;

use super::{BackendImpl, HostData};
use crate::device::params::{KernelParams, Overrides};
use crate::device::{Binding, Kernel};
use crate::device::{Context, Precision};
use crate::error::{Error, Result};
use crate::gpu_tensor::GpuTensor;
use crate::ops::Activation;
use crate::ops::conv::{NodeConv, Pointwise, Temporal};
use crate::ops::elementwise::Unary;
use crate::ops::encoding::Sinusoidal;
use crate::ops::pool::MaxPool;
use crate::ops::resize::Resize;
use crate::ops::volume::Conv3d;
use mmgcn_reference::Window3d;

/// The WGSL kernels on one wgpu device.
#[derive(Clone, Debug)]
pub struct Gpu {
    ctx: Arc<Context>,
    /// Stores f32 whatever the context stores ([`BackendImpl::widened`](super::BackendImpl::widened)).
    wide: bool,
    /// Every tunable op runs this candidate (a measurement's executor).
    forced: Option<tune::Candidate>,
    /// Where the tunable ops note their calls (`mmgcn tune` finding a model's shapes).
    observer: Option<tune::Observed>,
}

impl Gpu {
    /// The executor on `ctx`, which takes the tuning cache's choices for its adapter the first
    /// time an executor is made on it (unless `MMGCN_TUNE=off`).
    pub fn new(ctx: Arc<Context>) -> Self {
        tune::load_cache(&ctx);
        Self {
            ctx,
            wide: false,
            forced: None,
            observer: None,
        }
    }

    pub fn context(&self) -> &Arc<Context> {
        &self.ctx
    }

    /// This executor with every tunable op run at `candidate` as given, even a tile its
    /// kernel does not divide evenly (how a measurement runs each candidate, and how a test
    /// makes a wrong one).
    #[doc(hidden)]
    pub fn with_candidate(&self, candidate: tune::Candidate) -> Self {
        Self {
            forced: Some(candidate),
            ..self.clone()
        }
    }

    /// This executor noting each tunable call it makes in `observed`.
    pub fn observing(&self, observed: tune::Observed) -> Self {
        Self {
            observer: Some(observed),
            ..self.clone()
        }
    }

    /// The kernels and the tuned pick for `call`.
    fn gemm_for(&self, call: &tune::TunedCall) -> (coop::Gemm<'static>, Option<tune::Pick>) {
        let gemm = coop::gemm(&self.ctx);
        (gemm, tune::pick(self, gemm, call))
    }
}

impl BackendImpl for Gpu {
    type Tensor = GpuTensor;

    fn describe(&self) -> String {
        let (adapter, family) = (self.ctx.adapter(), self.ctx.kernel_family());
        match self.ctx.precision() {
            Precision::F32 => format!("gpu: {adapter}, {family} kernels"),
            p => format!("gpu: {adapter}, {family} kernels ({p} storage)"),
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
            wide: true,
            ..self.clone()
        }
    }

    fn upload_impl(&self, host: HostData<'_>, storage: Precision) -> Result<GpuTensor> {
        GpuTensor::upload_as(&self.ctx, &host.to_f32(), storage)
    }

    fn to_storage(&self, t: &GpuTensor) -> Result<GpuTensor> {
        match self.wide {
            true => convert::to_f32(&self.ctx, t),
            false => convert::to_storage(&self.ctx, t),
        }
    }

    fn to_f32(&self, t: &GpuTensor) -> Result<GpuTensor> {
        convert::to_f32(&self.ctx, t)
    }

    fn download(&self, t: &GpuTensor) -> Result<HostTensor> {
        t.download(&self.ctx)
    }

    fn shape<'a>(&self, t: &'a GpuTensor) -> &'a [usize] {
        t.shape()
    }

    fn reshape_impl(&self, out: Vec<usize>, t: &GpuTensor, _shape: &[usize]) -> Result<GpuTensor> {
        t.reshape(&out)
    }

    fn pointwise_conv_impl(
        &self,
        out: [usize; 4],
        x: &GpuTensor,
        w: &GpuTensor,
        bias: Option<&GpuTensor>,
        residual: Option<&GpuTensor>,
        p: Pointwise,
    ) -> Result<GpuTensor> {
        let operands = conv::ConvOperands::new(x, w, bias, residual);
        let call = tune::TunedCall::new(
            x.shape(),
            w.shape(),
            &out,
            tune::OpParams::Pointwise(p),
            residual.is_some(),
        );
        let (gemm, pick) = self.gemm_for(&call);
        conv::pointwise_conv_in(
            &self.ctx,
            (gemm, pick.map(|k| (k, &call))),
            out,
            operands,
            p,
        )
    }

    fn temporal_conv_impl(
        &self,
        out: [usize; 4],
        x: &GpuTensor,
        w: &GpuTensor,
        bias: Option<&GpuTensor>,
        residual: Option<&GpuTensor>,
        p: Temporal,
    ) -> Result<GpuTensor> {
        let operands = conv::ConvOperands::new(x, w, bias, residual);
        let call = tune::TunedCall::new(
            x.shape(),
            w.shape(),
            &out,
            tune::OpParams::Temporal(p),
            residual.is_some(),
        );
        let (gemm, pick) = self.gemm_for(&call);
        conv::temporal_conv_in(
            &self.ctx,
            (gemm, pick.map(|k| (k, &call))),
            out,
            operands,
            p,
        )
    }

    fn channel_affine_impl(
        &self,
        out: [usize; 4],
        x: &GpuTensor,
        centre: &GpuTensor,
        scale: &GpuTensor,
        shift: &GpuTensor,
        act: Activation,
    ) -> Result<GpuTensor> {
        normalization::channel_affine(&self.ctx, out, x, centre, scale, shift, act)
    }

    fn sinusoidal_encoding_impl(
        &self,
        out: [usize; 4],
        x: &GpuTensor,
        scales: &GpuTensor,
        p: Sinusoidal,
    ) -> Result<GpuTensor> {
        encoding::sinusoidal_encoding(&self.ctx, out, x, scales, p)
    }

    fn unary_impl(&self, _out: Vec<usize>, x: &GpuTensor, op: Unary) -> Result<GpuTensor> {
        elementwise::unary(&self.ctx, x, op)
    }

    fn add_impl(
        &self,
        _out: Vec<usize>,
        a: &GpuTensor,
        b: &GpuTensor,
        act: Activation,
    ) -> Result<GpuTensor> {
        elementwise::add(&self.ctx, a, b, act)
    }

    fn concat_channels_impl(&self, _out: Vec<usize>, xs: &[&GpuTensor]) -> Result<GpuTensor> {
        layout::concat_channels(&self.ctx, xs, None, Activation::None)
    }

    fn concat_residual_impl(
        &self,
        _out: Vec<usize>,
        xs: &[&GpuTensor],
        residual: Option<&GpuTensor>,
        act: Activation,
    ) -> Result<GpuTensor> {
        layout::concat_channels(&self.ctx, xs, residual, act)
    }

    fn narrow_channels_impl(
        &self,
        out: Vec<usize>,
        x: &GpuTensor,
        start: usize,
        len: usize,
    ) -> Result<GpuTensor> {
        layout::narrow_channels(&self.ctx, out, x, start, len)
    }

    fn pgcn_attention_impl(
        &self,
        out: [usize; 4],
        proj: &GpuTensor,
        coef: &GpuTensor,
        adj: &GpuTensor,
    ) -> Result<GpuTensor> {
        graph_conv::pgcn_attention(&self.ctx, out, proj, coef, adj)
    }

    fn graph_aggregate_impl(
        &self,
        out: [usize; 4],
        x: &GpuTensor,
        adj: &GpuTensor,
    ) -> Result<GpuTensor> {
        graph_conv::graph_aggregate(&self.ctx, out, x, adj)
    }

    fn ctr_relation_impl(
        &self,
        out: [usize; 4],
        proj: &GpuTensor,
        _subsets: usize,
    ) -> Result<GpuTensor> {
        graph_conv::ctr_relation(&self.ctx, out, proj)
    }

    fn ctr_aggregate_impl(
        &self,
        out: [usize; 4],
        x3: &GpuTensor,
        adj: &GpuTensor,
        pa: &GpuTensor,
        shift: &GpuTensor,
        residual: Option<&GpuTensor>,
        act: Activation,
    ) -> Result<GpuTensor> {
        graph_conv::ctr_aggregate(&self.ctx, out, x3, adj, pa, shift, residual, act)
    }

    fn max_pool_temporal_impl(
        &self,
        out: [usize; 4],
        x: &GpuTensor,
        affine: Option<(&GpuTensor, &GpuTensor)>,
        p: MaxPool,
    ) -> Result<GpuTensor> {
        pool::max_pool_temporal(&self.ctx, out, x, affine, p)
    }

    fn adaptive_avg_pool_impl(
        &self,
        out: [usize; 4],
        x: &GpuTensor,
        out_t: usize,
        out_v: usize,
    ) -> Result<GpuTensor> {
        pool::adaptive_avg_pool(&self.ctx, out, x, out_t, out_v)
    }

    fn resize_impl(
        &self,
        out: [usize; 4],
        x: &GpuTensor,
        out_t: usize,
        out_v: usize,
        mode: Resize,
    ) -> Result<GpuTensor> {
        resize::resize(&self.ctx, out, x, out_t, out_v, mode)
    }

    fn node_conv_impl(
        &self,
        out: [usize; 4],
        x: &GpuTensor,
        w: &GpuTensor,
        bias: Option<&GpuTensor>,
        p: NodeConv,
    ) -> Result<GpuTensor> {
        conv::node_conv(&self.ctx, out, x, w, bias, p)
    }

    fn conv3d_impl(
        &self,
        out: [usize; 5],
        x: &GpuTensor,
        w: &GpuTensor,
        bias: Option<&GpuTensor>,
        p: Conv3d,
    ) -> Result<GpuTensor> {
        let call =
            tune::TunedCall::new(x.shape(), w.shape(), &out, tune::OpParams::Conv3d(p), false);
        volume::conv3d_in(&self.ctx, self.gemm_for(&call), out, x, w, bias, p)
    }

    fn max_pool3d_impl(&self, out: [usize; 5], x: &GpuTensor, win: Window3d) -> Result<GpuTensor> {
        volume::max_pool3d(&self.ctx, out, x, win)
    }

    fn layer_norm_impl(&self, _out: Vec<usize>, x: &GpuTensor, eps: f64) -> Result<GpuTensor> {
        normalization::layer_norm(&self.ctx, x, eps)
    }
}

/// `shape` as `(N, C, T, V)`, or an error naming the op and the argument.
/// A weight or bias as the kernels bind it, `array<Weight>`: f32 in every context (rounding
/// BN-folded weights to f16 costs more than every stored activation together). The models
/// upload their weights in f32; one given in f16 is widened here.
pub(crate) fn weight_f32(ctx: &Context, w: &GpuTensor) -> Result<GpuTensor> {
    convert::to_f32(ctx, w)
}

/// [`weight_f32`] of an optional bias.
pub(crate) fn bias_f32(ctx: &Context, b: Option<&GpuTensor>) -> Result<Option<GpuTensor>> {
    b.map(|b| weight_f32(ctx, b)).transpose()
}

/// `v` as a u32 kernel parameter, or a limit error naming it.
/// Loop iterations one invocation runs through nested loops of `counts` iterations each
/// (outermost first), as llvmpipe's loop counter sees them: every loop also pays one trip for
/// the test that ends it, so a loop of n iterations costs n + 1 each time it is entered.
pub(crate) fn nested_loop_trips(counts: &[u64]) -> u64 {
    let mut entered = 1u64;
    let mut trips = 0u64;
    for &n in counts {
        trips = trips.saturating_add(entered.saturating_mul(n + 1));
        entered = entered.saturating_mul(n);
    }
    trips
}

/// Splits a reduction of `len` terms into the fewest equal ranges whose kernel invocations
/// stay within the adapter's loop budget, `trips(range length)` being an invocation's loop
/// iterations; one range where there is no budget; an error when one term is beyond it.
pub(crate) fn split_reduction(
    ctx: &Context,
    op: &'static str,
    len: usize,
    trips: impl Fn(usize) -> u64,
) -> Result<Vec<(usize, usize)>> {
    let Some(budget) = ctx.loop_budget() else {
        return Ok(vec![(0, len)]);
    };
    let per = if trips(len) <= budget {
        len
    } else {
        // The count grows with the range: bisect for the longest that fits.
        let (mut lo, mut hi) = (1usize, len);
        while lo < hi {
            let mid = lo + (hi - lo).div_ceil(2);
            if trips(mid) <= budget {
                lo = mid
            } else {
                hi = mid - 1
            }
        }
        lo
    };
    ctx.check_loop_trips(op, trips(per))?;
    let count = len.div_ceil(per);
    let size = len.div_ceil(count);
    Ok((0..count)
        .map(|i| (i * size, ((i + 1) * size).min(len)))
        .filter(|(lo, hi)| lo < hi)
        .collect())
}

pub(crate) fn u32_of(op: &'static str, what: &'static str, v: usize) -> Result<u32> {
    u32::try_from(v).map_err(|_| Error::Limit {
        kind: crate::error::LimitKind::U32,
        op,
        what,
        needed: v as u64,
        limit: u32::MAX as u64,
    })
}

/// Records a kernel that runs one invocation per element of a `len`-element index space, 256
/// per workgroup, the index split over x and y (`id = gid.x + gid.y * num_workgroups.x * 256`).
/// `params` is the kernel's uniform (its `len` field `len`); `bindings` are the storage
/// buffers from binding 1 on, the output last.
/// y (shape `out`, in x's precision) := `kernel` over x, one invocation per element of y.
pub(crate) fn map_elements<P: KernelParams>(
    ctx: &Context,
    (op, kernel): (&'static str, &Kernel),
    constants: &Overrides,
    x: &GpuTensor,
    out: &[usize],
    params: P,
) -> Result<GpuTensor> {
    let y = GpuTensor::uninit_as(ctx, op, out, x.precision())?;
    let len = out.iter().product();
    dispatch_elements(
        ctx,
        kernel,
        constants,
        len,
        params,
        &[x.binding(), y.binding()],
    )?;
    Ok(y)
}

pub(crate) fn dispatch_elements<P: KernelParams>(
    ctx: &Context,
    kernel: &Kernel,
    constants: &Overrides,
    len: usize,
    params: P,
    bindings: &[Binding<'_>],
) -> Result<()> {
    let bytes = bytemuck::bytes_of(&params);
    // Every elementwise kernel's uniform starts with its `len`, which bounds its grid.
    assert_eq!(
        P::FIELDS.first().map(|f| f.0),
        Some("len"),
        "{}: params without len",
        kernel.name
    );
    assert_eq!(
        bytes[..4],
        (len as u32).to_ne_bytes(),
        "{}: len",
        kernel.name
    );
    ctx.dispatch(
        kernel,
        constants,
        bytes,
        bindings,
        ctx.grid_1d(kernel.name, (len as u64).div_ceil(256))?,
    )
}

/// The `len` parameter of an elementwise kernel over `len` elements.
pub(crate) fn elements(op: &'static str, len: usize) -> Result<u32> {
    u32_of(op, "elements", len)
}
