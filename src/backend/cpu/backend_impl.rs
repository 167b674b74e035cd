//! `Backend` for the CPU executor: the shared shape rules first (`crate::ops`), so every
//! executor refuses the same inputs with the same message, then the op on this executor's
//! threads.

use mmgcn_reference::HostTensor;

use super::{
    Cpu, CpuTensor, Isa, conv, elementwise, encoding, graph_conv, layout, normalization, pool,
    resize, volume,
};
use std::collections::BTreeMap;

use crate::backend::{BackendImpl, BufferStats, HostData, Window3d};
use crate::device::KernelTime;
use crate::device::Precision;
use crate::error::Result;
use crate::ops::conv::{ConvWeights, NodeConv, Pointwise, Temporal};
use crate::ops::elementwise::Unary;
use crate::ops::encoding::Sinusoidal;
use crate::ops::graph_conv as gc;
use crate::ops::pool::MaxPool;
use crate::ops::resize::Resize;
use crate::ops::volume::Conv3d;
use crate::ops::{Activation, conv_flops};

use super::CpuKernels;

impl BackendImpl for Cpu {
    type Tensor = CpuTensor;

    fn describe(&self) -> String {
        let level = self.cpu_kernels_level();
        let kernels = match level {
            CpuKernels::Avx512 => "AVX-512 kernels".to_string(),
            CpuKernels::Avx2 => "AVX2 kernels".to_string(),
            _ => "GEMM-only".to_string(),
        };
        let asked = self.cpu_kernels();
        let lacking = if asked != CpuKernels::Widest && asked != level {
            format!(" ({asked} asked; this CPU lacks it)")
        } else {
            String::new()
        };
        let direct = if self.winograd() || level == CpuKernels::Portable {
            ""
        } else {
            ", direct K x 1 convs"
        };
        format!(
            "cpu: native f32, {} threads, {kernels}{lacking}{direct}",
            self.threads()
        )
    }

    fn max_binding_bytes(&self) -> Option<u64> {
        None
    }

    fn scoped<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        match &self.inner.threads {
            Some(pool) => pool.install(f),
            // On a worker of the global pool (where the caller is not one already).
            None => rayon::scope(|_| f()),
        }
    }

    fn upload_impl(&self, host: HostData<'_>, _storage: Precision) -> Result<CpuTensor> {
        super::upload(self, &host.to_f32())
    }

    fn upload_conv_weights_impl(&self, host: HostData<'_>, conv: ConvWeights) -> Result<CpuTensor> {
        let host = host.to_f32();
        let rank = host.shape().len();
        match (conv, self.isa()) {
            (ConvWeights::Volume, Some(_)) if rank == 5 => {
                volume::packed_weights_tensor(self, &host)
            }
            (ConvWeights::Pointwise, Some(Isa::Avx512)) if rank == 2 => {
                conv::packed_pointwise_weights(self, &host)
            }
            _ => super::upload(self, &host),
        }
    }

    fn download(&self, t: &CpuTensor) -> Result<HostTensor> {
        Ok(HostTensor::new(t.shape().to_vec(), t.data().to_vec()))
    }

    fn shape<'a>(&self, t: &'a CpuTensor) -> &'a [usize] {
        t.shape()
    }

    fn reshape_impl(&self, out: Vec<usize>, t: &CpuTensor, _shape: &[usize]) -> Result<CpuTensor> {
        Ok(CpuTensor {
            shape: out,
            storage: t.storage.clone(),
        })
    }

    fn pointwise_conv_impl(
        &self,
        out: [usize; 4],
        x: &CpuTensor,
        w: &CpuTensor,
        bias: Option<&CpuTensor>,
        residual: Option<&CpuTensor>,
        p: Pointwise,
    ) -> Result<CpuTensor> {
        self.run_counted(
            "pointwise_conv",
            numel(&out) + self.conv_scratch(x, w),
            conv_flops(&out, w.numel()),
            || conv::pointwise(self, x, w, bias, residual, p),
        )
    }

    fn temporal_conv_impl(
        &self,
        out: [usize; 4],
        x: &CpuTensor,
        w: &CpuTensor,
        bias: Option<&CpuTensor>,
        residual: Option<&CpuTensor>,
        p: Temporal,
    ) -> Result<CpuTensor> {
        self.run_counted(
            "temporal_conv",
            numel(&out)
                + self
                    .conv_scratch(x, w)
                    .max(conv::winograd_scratch(self, x, w, p, out[2])),
            conv_flops(&out, w.numel()),
            || conv::temporal(self, x, w, bias, residual, p, out[2]),
        )
    }

    fn channel_affine_impl(
        &self,
        out: [usize; 4],
        x: &CpuTensor,
        centre: &CpuTensor,
        scale: &CpuTensor,
        shift: &CpuTensor,
        act: Activation,
    ) -> Result<CpuTensor> {
        self.run_op("channel_affine", numel(&out), || {
            normalization::channel_affine(self, x, centre, scale, shift, act)
        })
    }

    fn sinusoidal_encoding_impl(
        &self,
        out: [usize; 4],
        x: &CpuTensor,
        _scales: &CpuTensor,
        p: Sinusoidal,
    ) -> Result<CpuTensor> {
        // The frequencies are taken in f64 from their definition, not from the f32 table.
        self.run_op("sinusoidal_encoding", numel(&out), || {
            encoding::sinusoidal(self, x, p)
        })
    }

    fn unary_impl(&self, _out: Vec<usize>, x: &CpuTensor, op: Unary) -> Result<CpuTensor> {
        self.run_op("unary", x.numel(), || elementwise::unary(self, x, op))
    }

    fn add_impl(
        &self,
        out: Vec<usize>,
        a: &CpuTensor,
        b: &CpuTensor,
        act: Activation,
    ) -> Result<CpuTensor> {
        self.run_op("add", numel(&out), || elementwise::add(self, a, b, act))
    }

    fn concat_channels_impl(&self, out: Vec<usize>, xs: &[&CpuTensor]) -> Result<CpuTensor> {
        self.run_op("concat_channels", numel(&out), || {
            layout::concat_channels(self, xs)
        })
    }

    fn concat_residual_impl(
        &self,
        _out: Vec<usize>,
        xs: &[&CpuTensor],
        residual: Option<&CpuTensor>,
        act: Activation,
    ) -> Result<CpuTensor> {
        crate::backend::concat_residual_composed(self, xs, residual, act)
    }

    fn narrow_channels_impl(
        &self,
        out: Vec<usize>,
        x: &CpuTensor,
        start: usize,
        len: usize,
    ) -> Result<CpuTensor> {
        self.run_op("narrow_channels", numel(&out), || {
            layout::narrow_channels(self, x, start, len)
        })
    }

    fn pgcn_attention_impl(
        &self,
        out: [usize; 4],
        proj: &CpuTensor,
        coef: &CpuTensor,
        adj: &CpuTensor,
    ) -> Result<CpuTensor> {
        self.run_counted(
            "pgcn_attention",
            numel(&out),
            gc::pgcn_attention_flops(out, proj.shape()),
            || graph_conv::pgcn_attention(self, proj, coef, adj),
        )
    }

    fn graph_aggregate_impl(
        &self,
        out: [usize; 4],
        x: &CpuTensor,
        adj: &CpuTensor,
    ) -> Result<CpuTensor> {
        self.run_counted(
            "graph_aggregate",
            numel(&out),
            gc::graph_aggregate_flops(out),
            || graph_conv::graph_aggregate(self, x, adj),
        )
    }

    fn ctr_relation_impl(
        &self,
        out: [usize; 4],
        proj: &CpuTensor,
        _subsets: usize,
    ) -> Result<CpuTensor> {
        self.run_op("ctr_relation", numel(&out), || {
            graph_conv::ctr_relation(self, proj)
        })
    }

    fn ctr_aggregate_impl(
        &self,
        out: [usize; 4],
        x3: &CpuTensor,
        adj: &CpuTensor,
        pa: &CpuTensor,
        shift: &CpuTensor,
        residual: Option<&CpuTensor>,
        act: Activation,
    ) -> Result<CpuTensor> {
        self.run_counted(
            "ctr_aggregate",
            numel(&out),
            gc::ctr_aggregate_flops(out, pa.shape()[0]),
            || graph_conv::ctr_aggregate(self, x3, adj, pa, shift, residual, act),
        )
    }

    fn max_pool_temporal_impl(
        &self,
        out: [usize; 4],
        x: &CpuTensor,
        affine: Option<(&CpuTensor, &CpuTensor)>,
        p: MaxPool,
    ) -> Result<CpuTensor> {
        self.run_op("max_pool_temporal", numel(&out), || {
            pool::max_pool_temporal(self, x, affine, p, out[2])
        })
    }

    fn adaptive_avg_pool_impl(
        &self,
        out: [usize; 4],
        x: &CpuTensor,
        out_t: usize,
        out_v: usize,
    ) -> Result<CpuTensor> {
        self.run_op("adaptive_avg_pool", numel(&out), || {
            pool::adaptive_avg_pool(self, x, out_t, out_v)
        })
    }

    fn resize_impl(
        &self,
        out: [usize; 4],
        x: &CpuTensor,
        out_t: usize,
        out_v: usize,
        mode: Resize,
    ) -> Result<CpuTensor> {
        self.run_op("resize", numel(&out), || {
            resize::resize(self, x, out_t, out_v, mode)
        })
    }

    fn node_conv_impl(
        &self,
        out: [usize; 4],
        x: &CpuTensor,
        w: &CpuTensor,
        bias: Option<&CpuTensor>,
        p: NodeConv,
    ) -> Result<CpuTensor> {
        self.run_counted(
            "node_conv",
            // The dense form's gathered columns, (Cin K V) for each of N Tout, and its
            // product (the grouped form takes neither).
            numel(&out) + self.conv_scratch(x, w) + node_conv_scratch(&out, w, p),
            conv_flops(&out, w.numel()),
            || conv::node_conv(self, x, w, bias, p, out[2]),
        )
    }

    fn conv3d_impl(
        &self,
        out: [usize; 5],
        x: &CpuTensor,
        w: &CpuTensor,
        bias: Option<&CpuTensor>,
        p: Conv3d,
    ) -> Result<CpuTensor> {
        self.run_counted(
            "conv3d",
            numel(&out) + self.conv_scratch(x, w) + volume::CONV3D_COLUMN_BLOCK,
            conv_flops(&out, w.numel()),
            || volume::conv3d(self, x, w, bias, p, out),
        )
    }

    fn max_pool3d_impl(&self, out: [usize; 5], x: &CpuTensor, win: Window3d) -> Result<CpuTensor> {
        self.run_op("max_pool3d", numel(&out), || {
            volume::max_pool3d(self, x, win, out)
        })
    }

    fn buffer_stats(&self) -> Option<BufferStats> {
        let s = self.stats();
        Some(BufferStats {
            allocations: s.allocations,
            allocated_bytes: s.allocated_bytes,
        })
    }

    fn set_profiling(&self, on: bool) -> Result<()> {
        *self.inner.profile.lock().unwrap_or_else(|e| e.into_inner()) = on.then(BTreeMap::new);
        Ok(())
    }

    fn profile(&self) -> Vec<(&'static str, KernelTime)> {
        let p = self.inner.profile.lock().unwrap_or_else(|e| e.into_inner());
        p.iter().flatten().map(|(k, v)| (*k, *v)).collect()
    }

    fn layer_norm_impl(&self, out: Vec<usize>, x: &CpuTensor, eps: f64) -> Result<CpuTensor> {
        self.run_op("layer_norm", numel(&out), || {
            normalization::layer_norm(self, x, eps)
        })
    }
}

fn numel(shape: &[usize]) -> usize {
    shape.iter().product()
}

impl Cpu {
    /// Elements of scratch a conv may take beside its output: a padded or phase-split copy
    /// of the input, the packed weights, and a GEMM's packing per thread (a conv3d adds a
    /// block of im2col columns, a node conv its columns). The memory limit counts them, so
    /// too large a bound refuses or frees what a forward needs.
    fn conv_scratch(&self, x: &CpuTensor, w: &CpuTensor) -> usize {
        const PACKING_PER_THREAD: usize = 1 << 17;
        2 * x.numel() + w.numel() + self.threads() * PACKING_PER_THREAD
    }
}

/// Elements of `conv::node_conv`'s scratch for output `out`.
fn node_conv_scratch(out: &[usize; 4], w: &CpuTensor, p: NodeConv) -> usize {
    if p.groups > 1 {
        return 0;
    }
    w.numel() / out[1] * out[0] * out[2] + numel(out)
}
