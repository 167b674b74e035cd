//! The op interface a model is written against, and its three executors: [`Gpu`] (the WGSL
//! kernels through wgpu, on any adapter), [`Cpu`] (native f32 on the host's cores: SIMD GEMMs
//! and threads) and [`Reference`] (the `mmgcn-reference` crate, f64 loops: the validator). A
//! model's forward is written once, generic over [`Backend`], so parity holds op by op and
//! layer by layer on every executor.
//!
//! The ops are declared once, in the `declare_ops!` list below: each gives the checked
//! method on [`Backend`] and the `*_impl` method on [`BackendImpl`] an executor writes.
//! `Backend` is implemented for every `BackendImpl` and for nothing else, so no executor can
//! replace a checked method or skip its shape rule:
//!
//! ```compile_fail
//! use mmgcn::backend::{Backend, Reference};
//! // Refused: `Backend` already has its one implementation, for every executor.
//! impl Backend for Reference {}
//! ```

#[macro_use]
mod declare;

mod cpu;
mod executor;
#[cfg(feature = "gpu")]
mod gpu;
mod reference;

#[allow(deprecated)]
pub use cpu::Simd;
pub use cpu::{ArenaStats, Cpu, CpuKernels, CpuTensor};
pub use executor::{Executor, Opened, Visit};
#[cfg(feature = "gpu")]
pub use gpu::Gpu;
/// The coop kernel family's kernel sets and its self-check.
#[cfg(feature = "gpu")]
pub use gpu::coop;
/// Measured tile choices: candidates, measurement, the tuning cache's entries.
#[cfg(feature = "gpu")]
pub use gpu::tune;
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

declare_ops! {
    /// What an executor implements: its tensor type, its housekeeping, and one `*_impl`
    /// method per op, called with the output shape the op's shape rule gave (so an
    /// executor never checks shapes itself). Adding an executor is this implementation plus
    /// one entry in the `executors!` registry (`src/backend/executor.rs`).
    ///
    /// Executors and their tensors may be shared by threads (`Sync`, `Send`): the CPU
    /// executor runs a forward on its own pool ([`BackendImpl::scoped`]).
    pub trait BackendImpl {
        type Tensor: Clone + std::fmt::Debug + Send + Sync;

        /// A short description, e.g. the adapter's name.
        fn describe(&self) -> String;
        /// The largest tensor one binding may hold, in bytes (`None`: no limit).
        fn max_binding_bytes(&self) -> Option<u64>;
        /// Runs work recorded but not yet run (after an op refused its inputs mid-forward,
        /// before the caller retries in smaller parts). It is run, not dropped: other threads
        /// may have recorded their own forwards into the same queue.
        fn flush_recorded(&self) -> Result<()> {
            Ok(())
        }
        /// Buffers made so far (`None`: the executor does not pool them, as the reference).
        fn buffer_stats(&self) -> Option<BufferStats> {
            None
        }
        /// A wgpu executor's counters (dispatches, submits, FLOPs, bytes bound); `None`
        /// elsewhere.
        fn device_stats(&self) -> Option<crate::device::DeviceStats> {
            None
        }
        /// Runs `f` (a whole forward) where this executor's ops run: the CPU executor's
        /// threads, so each of its ops starts without handing work to a pool and waiting on
        /// it (a thread wake-up per op: PGCN on one window took 0.93x the time without them).
        /// Others run `f` where they are.
        fn scoped<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
            f()
        }
        /// Times every op (kernel) from now on, each on its own; turning it on resets the
        /// totals.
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
        /// `--precision f16` (the reference stores f64, and says F32: its outputs are
        /// compared as f32's are).
        fn precision(&self) -> Precision {
            Precision::F32
        }
        /// [`Backend::upload`] past its shape check, stored in `storage` (an executor that
        /// stores only one precision ignores it).
        fn upload_impl(&self, host: HostData<'_>, storage: Precision) -> Result<Self::Tensor>;
        /// [`Backend::upload_conv_weights`] past its shape check: an executor whose conv
        /// reads its weights repacked may keep only that copy. The default uploads them in
        /// f32 as they are.
        fn upload_conv_weights_impl(
            &self,
            host: HostData<'_>,
            _conv: crate::ops::conv::ConvWeights,
        ) -> Result<Self::Tensor> {
            self.upload_impl(host, Precision::F32)
        }
        /// This executor storing f32 whatever [`BackendImpl::precision`] is, sharing its
        /// device: for the blocks whose stored roundings f16 storage would amplify
        /// (statistics pooled over many positions, then normalised by a small variance). Load
        /// such a block with it, and run it on [`BackendImpl::to_f32`] inputs. Executors that
        /// store f32 anyway return a copy.
        fn widened(&self) -> Self {
            self.clone()
        }
        /// `t` stored in [`BackendImpl::precision`]: itself where it already is, else a
        /// converted copy.
        fn to_storage(&self, t: &Self::Tensor) -> Result<Self::Tensor> {
            Ok(t.clone())
        }
        /// `t` stored in f32: itself where it already is, else a converted copy.
        fn to_f32(&self, t: &Self::Tensor) -> Result<Self::Tensor> {
            Ok(t.clone())
        }
        /// Copies a tensor out; on the GPU this submits what was recorded.
        fn download(&self, t: &Self::Tensor) -> Result<HostTensor>;
        /// Copies a tensor out at the precision it is stored in, widened to f64: the
        /// reference's f64 values as they are, the others' f32 (or f16) values exactly.
        fn download_f64(&self, t: &Self::Tensor) -> Result<HostTensor<f64>> {
            Ok(self.download(t)?.cast())
        }
        fn shape<'a>(&self, t: &'a Self::Tensor) -> &'a [usize];
    }

    /// The ops a model is written against, each checked by its shape rule (in
    /// [`crate::ops`]) before the executor's `*_impl` method runs: every executor refuses
    /// the same inputs with the same error. Implemented once, for every [`BackendImpl`].
    pub trait Backend {
        /// Copies host data in, stored in [`BackendImpl::precision`] (weights at load time,
        /// inputs per forward).
        fn upload<E: HostElement>(&self, host: &HostTensor<E>) -> Result<Self::Tensor> {
            crate::ops::tensor_shape("upload", host.shape())?;
            self.upload_impl(E::host_data(host), self.precision())
        }
        /// Copies host data in at f32 whatever [`BackendImpl::precision`] is: for the few
        /// tensors whose precision the model needs (the coordinates the sinusoidal encoding
        /// reads, and `data_bn`'s parameters).
        fn upload_f32<E: HostElement>(&self, host: &HostTensor<E>) -> Result<Self::Tensor> {
            crate::ops::tensor_shape("upload", host.shape())?;
            self.upload_impl(E::host_data(host), Precision::F32)
        }
        /// A conv's weights, in f32 as every weight, for the conv `conv` names: a 1x1 conv's
        /// (Cout, Cin) or a conv3d's (Cout, Cin, KD, KH, KW). The CPU executor keeps them in
        /// its kernel's packed layout alone where its kernel reads them so (conv3d at its SIMD
        /// levels, 1x1 at AVX-512), and rebuilds the row-major data only if something else
        /// reads it.
        fn upload_conv_weights<E: HostElement>(
            &self,
            host: &HostTensor<E>,
            conv: crate::ops::conv::ConvWeights,
        ) -> Result<Self::Tensor> {
            crate::ops::tensor_shape("upload", host.shape())?;
            self.upload_conv_weights_impl(E::host_data(host), conv)
        }
    }

    ops {
        /// The same data under another shape of equal size.
        fn reshape / reshape_impl(t: &Self::Tensor, shape: &[usize]) -> Vec<usize>
            = |e| layout::reshape_shape(e.shape(t), shape);
        /// 1x1 conv: x (N, Cin, T, V), w (Cout, Cin), bias (Cout), residual (N, Cout, T', V).
        fn pointwise_conv / pointwise_conv_impl(
            x: &Self::Tensor,
            w: &Self::Tensor,
            bias: Option<&Self::Tensor>,
            residual: Option<&Self::Tensor>,
            p: Pointwise,
        ) -> [usize; 4] = |e| conv::pointwise_shape(
            e.shape(x),
            e.shape(w),
            bias.map(|t| e.shape(t)),
            residual.map(|t| e.shape(t)),
            p,
        );
        /// K x 1 conv: x (N, Cin, T, V), w (Cout, Cin/groups, K), bias (Cout).
        fn temporal_conv / temporal_conv_impl(
            x: &Self::Tensor,
            w: &Self::Tensor,
            bias: Option<&Self::Tensor>,
            residual: Option<&Self::Tensor>,
            p: Temporal,
        ) -> [usize; 4] = |e| conv::temporal_shape(
            e.shape(x),
            e.shape(w),
            bias.map(|t| e.shape(t)),
            residual.map(|t| e.shape(t)),
            p,
        );
        /// (x (N, C, T, V) - centre) * scale + shift, centre, scale and shift (C) or (C, V):
        /// an eval-mode BatchNorm of a raw input, the mean subtracted first as PyTorch does.
        fn channel_affine / channel_affine_impl(
            x: &Self::Tensor,
            centre: &Self::Tensor,
            scale: &Self::Tensor,
            shift: &Self::Tensor,
            act: Activation,
        ) -> [usize; 4] = |e| normalization::affine_shape(
            e.shape(x),
            [e.shape(centre), e.shape(scale), e.shape(shift)],
        );
        /// x (N, C, T, V) -> (N, out_dim, T, V); `scales` from [`Sinusoidal::scales`].
        fn sinusoidal_encoding / sinusoidal_encoding_impl(
            x: &Self::Tensor,
            scales: &Self::Tensor,
            p: Sinusoidal,
        ) -> [usize; 4] = |e| encoding::sinusoidal_shape(e.shape(x), e.shape(scales), p);
        /// ReLU, sigmoid or tanh of every element.
        fn unary / unary_impl(x: &Self::Tensor, op: Unary) -> Vec<usize>
            = |e| elementwise::unary_shape(e.shape(x));
        /// `act(a + b)`, both of one shape.
        fn add / add_impl(a: &Self::Tensor, b: &Self::Tensor, act: Activation) -> Vec<usize>
            = |e| elementwise::add_shape(e.shape(a), e.shape(b));
        /// Concatenation along axis 1.
        fn concat_channels / concat_channels_impl(xs: &[&Self::Tensor]) -> Vec<usize>
            = |e| layout::concat_shape(&xs.iter().map(|x| e.shape(x)).collect::<Vec<_>>());
        /// `act(concat(xs) + residual)`, residual of the concatenation's shape: the
        /// multi-scale temporal block's tail. The CPU executor and the reference compose it from
        /// other ops; an executor may fuse it (the wgpu one does, in one dispatch).
        fn concat_residual / concat_residual_impl(
            xs: &[&Self::Tensor],
            residual: Option<&Self::Tensor>,
            act: Activation,
        ) -> Vec<usize> = |e| layout::concat_residual_shape(
            &xs.iter().map(|x| e.shape(x)).collect::<Vec<_>>(),
            residual.map(|r| e.shape(r)),
        );
        /// Channels `start .. start + len` of x (N, C, ...).
        fn narrow_channels / narrow_channels_impl(x: &Self::Tensor, start: usize, len: usize)
            -> Vec<usize> = |e| layout::narrow_shape(e.shape(x), start, len);
        /// PGCN adjacency: proj (N, 2*S*Ce, T, V), coef (S), adj (S, V, V) -> (N, S, V, V).
        fn pgcn_attention / pgcn_attention_impl(
            proj: &Self::Tensor,
            coef: &Self::Tensor,
            adj: &Self::Tensor,
        ) -> [usize; 4] = |e| {
            graph_conv::pgcn_attention_shape(e.shape(proj), e.shape(coef), e.shape(adj))
        };
        /// PGCN node aggregation: x (N, C, T, V), adj (N, S, V, V) -> (N, S*C, T, V).
        fn graph_aggregate / graph_aggregate_impl(x: &Self::Tensor, adj: &Self::Tensor)
            -> [usize; 4] = |e| graph_conv::graph_aggregate_shape(e.shape(x), e.shape(adj));
        /// CTR-GC relations: proj (N, 2*S*R, 1, V) -> (N, S*R, 1, V*V).
        fn ctr_relation / ctr_relation_impl(proj: &Self::Tensor, subsets: usize) -> [usize; 4]
            = |e| graph_conv::ctr_relation_shape(e.shape(proj), subsets);
        /// CTR-GC aggregation: x3 (N, S*C, T, V), adj (N, S*C, 1, V*V), pa (S, V, V), shift
        /// (C), residual (N, C, T, V) -> (N, C, T, V).
        fn ctr_aggregate / ctr_aggregate_impl(
            x3: &Self::Tensor,
            adj: &Self::Tensor,
            pa: &Self::Tensor,
            shift: &Self::Tensor,
            residual: Option<&Self::Tensor>,
            act: Activation,
        ) -> [usize; 4] = |e| graph_conv::ctr_aggregate_shape(
            e.shape(x3),
            e.shape(adj),
            e.shape(pa),
            e.shape(shift),
            residual.map(|r| e.shape(r)),
        );
        /// K x 1 max pooling along T, then an optional per-channel (scale, shift), each (C).
        fn max_pool_temporal / max_pool_temporal_impl(
            x: &Self::Tensor,
            affine: Option<(&Self::Tensor, &Self::Tensor)>,
            p: MaxPool,
        ) -> [usize; 4] = |e| pool::max_pool_shape(
            e.shape(x),
            affine.map(|(s, t)| (e.shape(s), e.shape(t))),
            p,
        );
        /// Adaptive average pooling of x (N, C, T, V) to (N, C, To, Vo).
        fn adaptive_avg_pool / adaptive_avg_pool_impl(
            x: &Self::Tensor,
            out_t: usize,
            out_v: usize,
        ) -> [usize; 4] = |e| pool::adaptive_pool_shape(e.shape(x), out_t, out_v);
        /// Resize of x (N, C, T, V) to (N, C, To, Vo).
        fn resize / resize_impl(x: &Self::Tensor, out_t: usize, out_v: usize, mode: Resize)
            -> [usize; 4] = |e| resize::resize_shape(e.shape(x), out_t, out_v);
        /// K x V conv over all nodes: x (N, Cin, T, V), w (Cout, Cin/groups, K, V) ->
        /// (N, Cout, Tout, 1).
        fn node_conv / node_conv_impl(
            x: &Self::Tensor,
            w: &Self::Tensor,
            bias: Option<&Self::Tensor>,
            p: NodeConv,
        ) -> [usize; 4] = |e| {
            conv::node_conv_shape(e.shape(x), e.shape(w), bias.map(|t| e.shape(t)), p)
        };
        /// 3D conv: x (N, Cin, D, H, W), w (Cout, Cin, KD, KH, KW), bias (Cout) ->
        /// (N, Cout, OD, OH, OW).
        fn conv3d / conv3d_impl(
            x: &Self::Tensor,
            w: &Self::Tensor,
            bias: Option<&Self::Tensor>,
            p: Conv3d,
        ) -> [usize; 5] = |e| {
            volume::conv3d_shape(e.shape(x), e.shape(w), bias.map(|t| e.shape(t)), p)
        };
        /// 3D max pooling of x (N, C, D, H, W); padded cells never win.
        fn max_pool3d / max_pool3d_impl(x: &Self::Tensor, win: Window3d) -> [usize; 5]
            = |e| volume::max_pool3d_shape(e.shape(x), win);
        /// LayerNorm over all axes but the first, weight 1, bias 0.
        fn layer_norm / layer_norm_impl(x: &Self::Tensor, eps: f64) -> Vec<usize>
            = |e| normalization::layer_norm_shape(e.shape(x), eps);
    }
}

/// [`Backend::concat_residual`] from [`Backend::concat_channels`], [`Backend::add`] and
/// [`Backend::unary`]: for executors that do not fuse it.
pub(crate) fn concat_residual_composed<B: Backend>(
    b: &B,
    xs: &[&B::Tensor],
    residual: Option<&B::Tensor>,
    act: Activation,
) -> Result<B::Tensor> {
    let y = b.concat_channels(xs)?;
    match (residual, act) {
        (Some(r), act) => b.add(&y, r, act),
        (None, Activation::Relu) => b.unary(&y, Unary::Relu),
        (None, Activation::None) => Ok(y),
    }
}
