//! The op interface a model is written against, and its three executors: [`Gpu`] (the WGSL
//! kernels through wgpu, on any adapter), [`Cpu`] (native f32 on the host's cores: SIMD GEMMs
//! and threads) and [`Reference`] (the `mmgcn-reference` crate, f64 loops: the validator). A
//! model's forward is written once, generic over [`Backend`], so parity holds op by op and
//! layer by layer on every executor.

mod cpu;
mod executor;
#[cfg(feature = "gpu")]
mod gpu;
mod reference;

pub use cpu::{ArenaStats, Cpu, CpuTensor, Simd};
pub use executor::{Executor, Opened};
#[cfg(feature = "gpu")]
pub use gpu::Gpu;
/// The coop kernel family's kernel sets and its self-check.
#[cfg(feature = "gpu")]
pub use gpu::coop;
pub use reference::Reference;

use std::borrow::Cow;

use mmgcn_reference::{Element, HostTensor};

use crate::device::Precision;
use crate::error::Result;
use crate::ops::conv::{NodeConv, Pointwise, Temporal};
use crate::ops::elementwise::Unary;
use crate::ops::encoding::Sinusoidal;
use crate::ops::pool::MaxPool;
use crate::ops::resize::Resize;
use crate::ops::volume::Conv3d;
use crate::ops::{
    Activation, conv, elementwise, encoding, graph_conv, layout, normalization, pool, resize,
    volume,
};
pub use mmgcn_reference::Window3d;

/// Buffers an executor has made over its life: a forward repeated at the same shapes adds
/// none (both pooling executors test it).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BufferStats {
    pub allocations: u64,
    pub allocated_bytes: u64,
}

/// Host data on its way into an executor: f32 (inputs), or f64 (the weights a model derives
/// at load time, BatchNorm folded in: the reference keeps them exact, the other executors
/// round each once to f32).
#[derive(Clone, Copy, Debug)]
pub enum HostData<'a> {
    F32(&'a HostTensor<f32>),
    F64(&'a HostTensor<f64>),
}

impl HostData<'_> {
    pub fn shape(&self) -> &[usize] {
        match self {
            Self::F32(t) => t.shape(),
            Self::F64(t) => t.shape(),
        }
    }

    /// The data in f32: itself, or rounded to nearest.
    pub fn to_f32(&self) -> Cow<'_, HostTensor<f32>> {
        match *self {
            Self::F32(t) => Cow::Borrowed(t),
            Self::F64(t) => Cow::Owned(t.cast()),
        }
    }

    /// The data in f64 (exact).
    pub fn to_f64(&self) -> Cow<'_, HostTensor<f64>> {
        match *self {
            Self::F32(t) => Cow::Owned(t.cast()),
            Self::F64(t) => Cow::Borrowed(t),
        }
    }
}

/// The element types host data comes in: [`HostData`] of a tensor of them.
pub trait HostElement: Element {
    fn host_data(t: &HostTensor<Self>) -> HostData<'_>;
}

impl HostElement for f32 {
    fn host_data(t: &HostTensor<f32>) -> HostData<'_> {
        HostData::F32(t)
    }
}

impl HostElement for f64 {
    fn host_data(t: &HostTensor<f64>) -> HostData<'_> {
        HostData::F64(t)
    }
}

/// Every executor refuses the same shapes with the same error: each op is a provided method
/// that checks its inputs by the op's shape rule (in [`crate::ops`]) and hands the output
/// shape to the executor's `*_impl` method, so an executor implements the `*_impl` methods
/// and cannot skip the checks.
///
/// Executors and their tensors may be shared by threads (`Sync`, `Send`): the CPU executor runs
/// a forward on its own pool ([`Backend::scoped`]).
pub trait Backend: Sync + Clone {
    type Tensor: Clone + std::fmt::Debug + Send + Sync;

    /// A short description, e.g. the adapter's name.
    fn describe(&self) -> String;
    /// The largest tensor one binding may hold, in bytes (`None`: no limit).
    fn max_binding_bytes(&self) -> Option<u64>;
    /// Runs work recorded but not yet run (after an op refused its inputs mid-forward, before
    /// the caller retries in smaller parts). It is run, not dropped: other threads may have
    /// recorded their own forwards into the same queue.
    fn flush_recorded(&self) -> Result<()> {
        Ok(())
    }
    /// Buffers made so far (`None`: the executor does not pool them, as the reference).
    fn buffer_stats(&self) -> Option<BufferStats> {
        None
    }
    /// A wgpu executor's counters (dispatches, submits, FLOPs, bytes bound); `None` elsewhere.
    fn device_stats(&self) -> Option<crate::device::DeviceStats> {
        None
    }
    /// Runs `f` (a whole forward) where this executor's ops run: the CPU executor's threads,
    /// so each of its ops starts without handing work to a pool and waiting on it (a thread
    /// wake-up per op: PGCN on one window took 0.93x the time without them). Others run `f`
    /// where they are.
    fn scoped<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        f()
    }
    /// Times every op (kernel) from now on, each on its own; turning it on resets the totals.
    fn set_profiling(&self, _on: bool) -> Result<()> {
        Err(crate::error::Error::param(
            "profile",
            format!("{} has no profiler", self.describe()),
        ))
    }
    /// What profiling measured: (op or kernel, calls and seconds), by name.
    fn profile(&self) -> Vec<(&'static str, crate::device::KernelTime)> {
        Vec::new()
    }
    /// How tensors are stored between ops: f32, or f16 on a wgpu adapter opened with
    /// `--precision f16` (the reference stores f64, and says F32: its outputs are compared
    /// as f32's are).
    fn precision(&self) -> Precision {
        Precision::F32
    }
    /// Copies host data in, stored in [`Backend::precision`] (weights at load time, inputs
    /// per forward).
    fn upload<E: HostElement>(&self, host: &HostTensor<E>) -> Result<Self::Tensor> {
        crate::ops::tensor_shape("upload", host.shape())?;
        self.upload_impl(E::host_data(host), self.precision())
    }
    /// [`Backend::upload`] past its shape check, stored in `storage` (an executor that
    /// stores only one precision ignores it).
    fn upload_impl(&self, host: HostData<'_>, storage: Precision) -> Result<Self::Tensor>;
    /// This executor storing f32 whatever [`Backend::precision`] is, sharing its device: for
    /// the blocks whose stored roundings f16 storage would amplify (statistics pooled over
    /// many positions, then normalised by a small variance). Load such a block with it, and
    /// run it on [`Backend::to_f32`] inputs. Executors that store f32 anyway return a copy.
    fn widened(&self) -> Self {
        self.clone()
    }
    /// Copies host data in at f32 whatever [`Backend::precision`] is: for the few tensors
    /// whose precision the model needs (the coordinates the sinusoidal encoding reads, and
    /// `data_bn`'s parameters).
    fn upload_f32<E: HostElement>(&self, host: &HostTensor<E>) -> Result<Self::Tensor> {
        crate::ops::tensor_shape("upload", host.shape())?;
        self.upload_impl(E::host_data(host), Precision::F32)
    }
    /// `t` stored in [`Backend::precision`]: itself where it already is, else a converted copy.
    fn to_storage(&self, t: &Self::Tensor) -> Result<Self::Tensor> {
        Ok(t.clone())
    }
    /// `t` stored in f32: itself where it already is, else a converted copy.
    fn to_f32(&self, t: &Self::Tensor) -> Result<Self::Tensor> {
        Ok(t.clone())
    }
    /// Copies a tensor out; on the GPU this submits what was recorded.
    fn download(&self, t: &Self::Tensor) -> Result<HostTensor>;
    /// Copies a tensor out at the precision it is stored in, widened to f64: the reference's
    /// f64 values as they are, the others' f32 (or f16) values exactly.
    fn download_f64(&self, t: &Self::Tensor) -> Result<HostTensor<f64>> {
        Ok(self.download(t)?.cast())
    }
    fn shape<'a>(&self, t: &'a Self::Tensor) -> &'a [usize];
    /// The same data under another shape of equal size.
    fn reshape(&self, t: &Self::Tensor, shape: &[usize]) -> Result<Self::Tensor>;

    /// 1x1 conv: x (N, Cin, T, V), w (Cout, Cin), bias (Cout), residual (N, Cout, T', V).
    fn pointwise_conv(
        &self,
        x: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        residual: Option<&Self::Tensor>,
        p: Pointwise,
    ) -> Result<Self::Tensor> {
        let out = conv::pointwise_shape(
            self.shape(x),
            self.shape(w),
            bias.map(|b| self.shape(b)),
            residual.map(|r| self.shape(r)),
            p,
        )?;
        self.pointwise_conv_impl(out, x, w, bias, residual, p)
    }
    /// [`Backend::pointwise_conv`] past its shape rule, `out` the output shape it gave.
    fn pointwise_conv_impl(
        &self,
        out: [usize; 4],
        x: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        residual: Option<&Self::Tensor>,
        p: Pointwise,
    ) -> Result<Self::Tensor>;
    /// K x 1 conv: x (N, Cin, T, V), w (Cout, Cin/groups, K), bias (Cout).
    fn temporal_conv(
        &self,
        x: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        residual: Option<&Self::Tensor>,
        p: Temporal,
    ) -> Result<Self::Tensor> {
        let out = conv::temporal_shape(
            self.shape(x),
            self.shape(w),
            bias.map(|b| self.shape(b)),
            residual.map(|r| self.shape(r)),
            p,
        )?;
        self.temporal_conv_impl(out, x, w, bias, residual, p)
    }
    /// [`Backend::temporal_conv`] past its shape rule, `out` the output shape it gave.
    fn temporal_conv_impl(
        &self,
        out: [usize; 4],
        x: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        residual: Option<&Self::Tensor>,
        p: Temporal,
    ) -> Result<Self::Tensor>;
    /// (x (N, C, T, V) - centre) * scale + shift, centre, scale and shift (C) or (C, V): an
    /// eval-mode BatchNorm of a raw input, the mean subtracted first as PyTorch does.
    fn channel_affine(
        &self,
        x: &Self::Tensor,
        centre: &Self::Tensor,
        scale: &Self::Tensor,
        shift: &Self::Tensor,
        act: Activation,
    ) -> Result<Self::Tensor> {
        let out = normalization::affine_shape(
            self.shape(x),
            [self.shape(centre), self.shape(scale), self.shape(shift)],
        )?;
        self.channel_affine_impl(out, x, centre, scale, shift, act)
    }
    /// [`Backend::channel_affine`] past its shape rule, `out` the output shape it gave.
    #[allow(clippy::too_many_arguments)]
    fn channel_affine_impl(
        &self,
        out: [usize; 4],
        x: &Self::Tensor,
        centre: &Self::Tensor,
        scale: &Self::Tensor,
        shift: &Self::Tensor,
        act: Activation,
    ) -> Result<Self::Tensor>;
    /// x (N, C, T, V) -> (N, out_dim, T, V); `scales` from [`Sinusoidal::scales`].
    fn sinusoidal_encoding(
        &self,
        x: &Self::Tensor,
        scales: &Self::Tensor,
        p: Sinusoidal,
    ) -> Result<Self::Tensor> {
        let out = encoding::sinusoidal_shape(self.shape(x), self.shape(scales), p)?;
        self.sinusoidal_encoding_impl(out, x, scales, p)
    }
    /// [`Backend::sinusoidal_encoding`] past its shape rule, `out` the output shape it gave.
    fn sinusoidal_encoding_impl(
        &self,
        out: [usize; 4],
        x: &Self::Tensor,
        scales: &Self::Tensor,
        p: Sinusoidal,
    ) -> Result<Self::Tensor>;
    fn unary(&self, x: &Self::Tensor, op: Unary) -> Result<Self::Tensor>;
    fn add(&self, a: &Self::Tensor, b: &Self::Tensor, act: Activation) -> Result<Self::Tensor> {
        let out = elementwise::add_shape(self.shape(a), self.shape(b))?;
        self.add_impl(out, a, b, act)
    }
    /// [`Backend::add`] past its shape rule, `out` the output shape it gave.
    fn add_impl(
        &self,
        out: Vec<usize>,
        a: &Self::Tensor,
        b: &Self::Tensor,
        act: Activation,
    ) -> Result<Self::Tensor>;
    /// Concatenation along axis 1.
    fn concat_channels(&self, xs: &[&Self::Tensor]) -> Result<Self::Tensor> {
        let out = layout::concat_shape(&xs.iter().map(|x| self.shape(x)).collect::<Vec<_>>())?;
        self.concat_channels_impl(out, xs)
    }
    /// [`Backend::concat_channels`] past its shape rule, `out` the output shape it gave.
    fn concat_channels_impl(&self, out: Vec<usize>, xs: &[&Self::Tensor]) -> Result<Self::Tensor>;
    /// `act(concat(xs) + residual)`, residual of the concatenation's shape: the multi-scale
    /// temporal block's tail. The default composes [`Self::concat_channels`], [`Self::add`]
    /// and [`Self::unary`]; an executor may fuse them (the wgpu one does, in one dispatch).
    fn concat_residual(
        &self,
        xs: &[&Self::Tensor],
        residual: Option<&Self::Tensor>,
        act: Activation,
    ) -> Result<Self::Tensor> {
        let y = self.concat_channels(xs)?;
        let found = residual.map(|r| self.shape(r));
        crate::ops::expect_shape("concat_residual", "residual", found, self.shape(&y))?;
        match (residual, act) {
            (Some(r), act) => self.add(&y, r, act),
            (None, Activation::Relu) => self.unary(&y, Unary::Relu),
            (None, Activation::None) => Ok(y),
        }
    }
    /// Channels `start .. start + len` of x (N, C, ...).
    fn narrow_channels(&self, x: &Self::Tensor, start: usize, len: usize) -> Result<Self::Tensor> {
        let out = layout::narrow_shape(self.shape(x), start, len)?;
        self.narrow_channels_impl(out, x, start, len)
    }
    /// [`Backend::narrow_channels`] past its shape rule, `out` the output shape it gave.
    fn narrow_channels_impl(
        &self,
        out: Vec<usize>,
        x: &Self::Tensor,
        start: usize,
        len: usize,
    ) -> Result<Self::Tensor>;

    /// PGCN adjacency: proj (N, 2*S*Ce, T, V), coef (S), adj (S, V, V) -> (N, S, V, V).
    fn pgcn_attention(
        &self,
        proj: &Self::Tensor,
        coef: &Self::Tensor,
        adj: &Self::Tensor,
    ) -> Result<Self::Tensor> {
        let out =
            graph_conv::pgcn_attention_shape(self.shape(proj), self.shape(coef), self.shape(adj))?;
        self.pgcn_attention_impl(out, proj, coef, adj)
    }
    /// [`Backend::pgcn_attention`] past its shape rule, `out` the output shape it gave.
    fn pgcn_attention_impl(
        &self,
        out: [usize; 4],
        proj: &Self::Tensor,
        coef: &Self::Tensor,
        adj: &Self::Tensor,
    ) -> Result<Self::Tensor>;
    /// PGCN node aggregation: x (N, C, T, V), adj (N, S, V, V) -> (N, S*C, T, V).
    fn graph_aggregate(&self, x: &Self::Tensor, adj: &Self::Tensor) -> Result<Self::Tensor> {
        let out = graph_conv::graph_aggregate_shape(self.shape(x), self.shape(adj))?;
        self.graph_aggregate_impl(out, x, adj)
    }
    /// [`Backend::graph_aggregate`] past its shape rule, `out` the output shape it gave.
    fn graph_aggregate_impl(
        &self,
        out: [usize; 4],
        x: &Self::Tensor,
        adj: &Self::Tensor,
    ) -> Result<Self::Tensor>;
    /// CTR-GC relations: proj (N, 2*S*R, 1, V) -> (N, S*R, 1, V*V).
    fn ctr_relation(&self, proj: &Self::Tensor, subsets: usize) -> Result<Self::Tensor> {
        let out = graph_conv::ctr_relation_shape(self.shape(proj), subsets)?;
        self.ctr_relation_impl(out, proj, subsets)
    }
    /// [`Backend::ctr_relation`] past its shape rule, `out` the output shape it gave.
    fn ctr_relation_impl(
        &self,
        out: [usize; 4],
        proj: &Self::Tensor,
        subsets: usize,
    ) -> Result<Self::Tensor>;
    /// CTR-GC aggregation: x3 (N, S*C, T, V), adj (N, S*C, 1, V*V), pa (S, V, V), shift (C),
    /// residual (N, C, T, V) -> (N, C, T, V).
    fn ctr_aggregate(
        &self,
        x3: &Self::Tensor,
        adj: &Self::Tensor,
        pa: &Self::Tensor,
        shift: &Self::Tensor,
        residual: Option<&Self::Tensor>,
        act: Activation,
    ) -> Result<Self::Tensor> {
        let out = graph_conv::ctr_aggregate_shape(
            self.shape(x3),
            self.shape(adj),
            self.shape(pa),
            self.shape(shift),
            residual.map(|r| self.shape(r)),
        )?;
        self.ctr_aggregate_impl(out, x3, adj, pa, shift, residual, act)
    }
    /// [`Backend::ctr_aggregate`] past its shape rule, `out` the output shape it gave.
    fn ctr_aggregate_impl(
        &self,
        out: [usize; 4],
        x3: &Self::Tensor,
        adj: &Self::Tensor,
        pa: &Self::Tensor,
        shift: &Self::Tensor,
        residual: Option<&Self::Tensor>,
        act: Activation,
    ) -> Result<Self::Tensor>;
    /// K x 1 max pooling along T, then an optional per-channel (scale, shift), each (C).
    fn max_pool_temporal(
        &self,
        x: &Self::Tensor,
        affine: Option<(&Self::Tensor, &Self::Tensor)>,
        p: MaxPool,
    ) -> Result<Self::Tensor> {
        let out = pool::max_pool_shape(
            self.shape(x),
            affine.map(|(a, b)| (self.shape(a), self.shape(b))),
            p,
        )?;
        self.max_pool_temporal_impl(out, x, affine, p)
    }
    /// [`Backend::max_pool_temporal`] past its shape rule, `out` the output shape it gave.
    fn max_pool_temporal_impl(
        &self,
        out: [usize; 4],
        x: &Self::Tensor,
        affine: Option<(&Self::Tensor, &Self::Tensor)>,
        p: MaxPool,
    ) -> Result<Self::Tensor>;
    /// Adaptive average pooling of x (N, C, T, V) to (N, C, To, Vo).
    fn adaptive_avg_pool(
        &self,
        x: &Self::Tensor,
        out_t: usize,
        out_v: usize,
    ) -> Result<Self::Tensor> {
        let out = pool::adaptive_pool_shape(self.shape(x), out_t, out_v)?;
        self.adaptive_avg_pool_impl(out, x, out_t, out_v)
    }
    /// [`Backend::adaptive_avg_pool`] past its shape rule, `out` the output shape it gave.
    fn adaptive_avg_pool_impl(
        &self,
        out: [usize; 4],
        x: &Self::Tensor,
        out_t: usize,
        out_v: usize,
    ) -> Result<Self::Tensor>;
    /// Resize of x (N, C, T, V) to (N, C, To, Vo).
    fn resize(
        &self,
        x: &Self::Tensor,
        out_t: usize,
        out_v: usize,
        mode: Resize,
    ) -> Result<Self::Tensor> {
        let out = resize::resize_shape(self.shape(x), out_t, out_v)?;
        self.resize_impl(out, x, out_t, out_v, mode)
    }
    /// [`Backend::resize`] past its shape rule, `out` the output shape it gave.
    fn resize_impl(
        &self,
        out: [usize; 4],
        x: &Self::Tensor,
        out_t: usize,
        out_v: usize,
        mode: Resize,
    ) -> Result<Self::Tensor>;
    /// K x V conv over all nodes: x (N, Cin, T, V), w (Cout, Cin/groups, K, V) -> (N, Cout, Tout, 1).
    fn node_conv(
        &self,
        x: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        p: NodeConv,
    ) -> Result<Self::Tensor> {
        let out =
            conv::node_conv_shape(self.shape(x), self.shape(w), bias.map(|b| self.shape(b)), p)?;
        self.node_conv_impl(out, x, w, bias, p)
    }
    /// [`Backend::node_conv`] past its shape rule, `out` the output shape it gave.
    fn node_conv_impl(
        &self,
        out: [usize; 4],
        x: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        p: NodeConv,
    ) -> Result<Self::Tensor>;
    /// 3D conv: x (N, Cin, D, H, W), w (Cout, Cin, KD, KH, KW), bias (Cout) -> (N, Cout, OD, OH, OW).
    fn conv3d(
        &self,
        x: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        p: Conv3d,
    ) -> Result<Self::Tensor> {
        let out =
            volume::conv3d_shape(self.shape(x), self.shape(w), bias.map(|b| self.shape(b)), p)?;
        self.conv3d_impl(out, x, w, bias, p)
    }
    /// [`Backend::conv3d`] past its shape rule, `out` the output shape it gave.
    fn conv3d_impl(
        &self,
        out: [usize; 5],
        x: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        p: Conv3d,
    ) -> Result<Self::Tensor>;
    /// 3D max pooling of x (N, C, D, H, W); padded cells never win.
    fn max_pool3d(&self, x: &Self::Tensor, win: Window3d) -> Result<Self::Tensor> {
        let out = volume::max_pool3d_shape(self.shape(x), win)?;
        self.max_pool3d_impl(out, x, win)
    }
    /// [`Backend::max_pool3d`] past its shape rule, `out` the output shape it gave.
    fn max_pool3d_impl(
        &self,
        out: [usize; 5],
        x: &Self::Tensor,
        win: Window3d,
    ) -> Result<Self::Tensor>;
    /// LayerNorm over all axes but the first, weight 1, bias 0.
    fn layer_norm(&self, x: &Self::Tensor, eps: f64) -> Result<Self::Tensor> {
        volume::layer_norm_shape(self.shape(x), eps)?;
        self.layer_norm_impl(x, eps)
    }
    /// [`Backend::layer_norm`] past its shape rule.
    fn layer_norm_impl(&self, x: &Self::Tensor, eps: f64) -> Result<Self::Tensor>;
}
