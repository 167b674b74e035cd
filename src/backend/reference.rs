//! The reference executor: the `mmgcn-reference` crate (direct loops over f64 tensors) behind
//! the same op interface, after the same shape checks the other executors make. Its tensors
//! are f64 from upload to download, weights included (a model's load-time folding hands them
//! over in f64), so nothing on its path is rounded to f32. It is the validator every executor
//! is checked against, not a fast path (`--device reference`).

use mmgcn_reference as reference;
use mmgcn_reference::{Conv2dParams, HostTensor};

use super::{BackendImpl, HostData};
use crate::device::Precision;
use crate::error::Result;
use crate::ops::Activation;
use crate::ops::conv::{NodeConv, Pointwise, Temporal};
use crate::ops::elementwise::Unary;
use crate::ops::encoding::Sinusoidal;
use crate::ops::pool::MaxPool;
use crate::ops::resize::Resize;
use crate::ops::volume::Conv3d;
use mmgcn_reference::Window3d;

/// The plain-Rust reference (f64 tensors, no wgpu): `--device reference`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Reference;

fn finish(
    y: HostTensor<f64>,
    residual: Option<&HostTensor<f64>>,
    act: Activation,
) -> HostTensor<f64> {
    let y = match residual {
        Some(r) => reference::add(&y, r),
        None => y,
    };
    match act {
        Activation::None => y,
        Activation::Relu => reference::relu(&y),
    }
}

/// Refuses `op`'s f64 output of shape `out` where the process could not allocate it (under
/// `ulimit -v`), instead of aborting in the allocator.
fn room(op: &'static str, out: &[usize]) -> Result<()> {
    let bytes = out.iter().try_fold(8u64, |b, &d| b.checked_mul(d as u64));
    crate::host_memory::check(op, bytes.unwrap_or(u64::MAX))
}

fn as_conv_weight(w: &HostTensor<f64>, k: usize) -> HostTensor<f64> {
    let s = w.shape();
    HostTensor::new([s[0], s[1], k, 1], w.data().to_vec())
}

impl BackendImpl for Reference {
    type Tensor = HostTensor<f64>;

    fn describe(&self) -> String {
        "reference: mmgcn-reference (f64)".into()
    }

    fn max_binding_bytes(&self) -> Option<u64> {
        None
    }

    fn upload_impl(&self, host: HostData<'_>, _storage: Precision) -> Result<HostTensor<f64>> {
        room("upload", host.shape())?;
        Ok(host.to_f64().into_owned())
    }

    fn download(&self, t: &HostTensor<f64>) -> Result<HostTensor> {
        Ok(t.cast())
    }

    fn download_f64(&self, t: &HostTensor<f64>) -> Result<HostTensor<f64>> {
        Ok(t.clone())
    }

    fn shape<'a>(&self, t: &'a HostTensor<f64>) -> &'a [usize] {
        t.shape()
    }

    fn reshape_impl(
        &self,
        out: Vec<usize>,
        t: &HostTensor<f64>,
        _shape: &[usize],
    ) -> Result<HostTensor<f64>> {
        Ok(HostTensor::new(out, t.data().to_vec()))
    }

    fn pointwise_conv_impl(
        &self,
        out: [usize; 4],
        x: &HostTensor<f64>,
        w: &HostTensor<f64>,
        bias: Option<&HostTensor<f64>>,
        residual: Option<&HostTensor<f64>>,
        p: Pointwise,
    ) -> Result<HostTensor<f64>> {
        room("pointwise_conv", &out)?;
        let cp = Conv2dParams {
            stride: (p.t_stride, 1),
            ..Default::default()
        };
        Ok(finish(
            reference::conv2d(x, &as_conv_weight(w, 1), bias, cp),
            residual,
            p.act,
        ))
    }

    fn temporal_conv_impl(
        &self,
        out: [usize; 4],
        x: &HostTensor<f64>,
        w: &HostTensor<f64>,
        bias: Option<&HostTensor<f64>>,
        residual: Option<&HostTensor<f64>>,
        p: Temporal,
    ) -> Result<HostTensor<f64>> {
        room("temporal_conv", &out)?;
        let cp = Conv2dParams {
            stride: (p.stride, 1),
            padding: (p.padding, 0),
            dilation: (p.dilation, 1),
            groups: p.groups,
        };
        Ok(finish(
            reference::conv2d(x, &as_conv_weight(w, w.shape()[2]), bias, cp),
            residual,
            p.act,
        ))
    }

    fn channel_affine_impl(
        &self,
        out: [usize; 4],
        x: &HostTensor<f64>,
        centre: &HostTensor<f64>,
        scale: &HostTensor<f64>,
        shift: &HostTensor<f64>,
        act: Activation,
    ) -> Result<HostTensor<f64>> {
        room("channel_affine", &out)?;
        Ok(finish(
            reference::channel_affine(x, Some(centre), scale, shift),
            None,
            act,
        ))
    }

    fn sinusoidal_encoding_impl(
        &self,
        out: [usize; 4],
        x: &HostTensor<f64>,
        _scales: &HostTensor<f64>,
        p: Sinusoidal,
    ) -> Result<HostTensor<f64>> {
        room("sinusoidal_encoding", &out)?;
        // The reference computes the frequencies from their definition, not from the table.
        Ok(reference::sinusoidal_encoding(
            x, p.out_dim, p.alpha, p.beta,
        ))
    }

    fn unary_impl(
        &self,
        _out: Vec<usize>,
        x: &HostTensor<f64>,
        op: Unary,
    ) -> Result<HostTensor<f64>> {
        Ok(match op {
            Unary::Relu => reference::relu(x),
            Unary::Sigmoid => reference::sigmoid(x),
            Unary::Tanh => reference::tanh(x),
        })
    }

    fn add_impl(
        &self,
        out: Vec<usize>,
        a: &HostTensor<f64>,
        b: &HostTensor<f64>,
        act: Activation,
    ) -> Result<HostTensor<f64>> {
        room("add", &out)?;
        Ok(finish(reference::add(a, b), None, act))
    }

    fn concat_channels_impl(
        &self,
        out: Vec<usize>,
        xs: &[&HostTensor<f64>],
    ) -> Result<HostTensor<f64>> {
        room("concat_channels", &out)?;
        Ok(reference::concat_channels(xs))
    }

    fn concat_residual_impl(
        &self,
        _out: Vec<usize>,
        xs: &[&HostTensor<f64>],
        residual: Option<&HostTensor<f64>>,
        act: Activation,
    ) -> Result<HostTensor<f64>> {
        crate::backend::concat_residual_composed(self, xs, residual, act)
    }

    fn narrow_channels_impl(
        &self,
        out: Vec<usize>,
        x: &HostTensor<f64>,
        start: usize,
        len: usize,
    ) -> Result<HostTensor<f64>> {
        room("narrow_channels", &out)?;
        Ok(reference::narrow_channels(x, start, len))
    }

    fn pgcn_attention_impl(
        &self,
        out: [usize; 4],
        proj: &HostTensor<f64>,
        coef: &HostTensor<f64>,
        adj: &HostTensor<f64>,
    ) -> Result<HostTensor<f64>> {
        room("pgcn_attention", &out)?;
        Ok(reference::pgcn_attention(proj, coef.data(), adj))
    }

    fn graph_aggregate_impl(
        &self,
        out: [usize; 4],
        x: &HostTensor<f64>,
        adj: &HostTensor<f64>,
    ) -> Result<HostTensor<f64>> {
        room("graph_aggregate", &out)?;
        Ok(reference::graph_aggregate(x, adj))
    }

    fn ctr_relation_impl(
        &self,
        out: [usize; 4],
        proj: &HostTensor<f64>,
        subsets: usize,
    ) -> Result<HostTensor<f64>> {
        room("ctr_relation", &out)?;
        Ok(reference::ctr_relation(proj, subsets))
    }

    fn ctr_aggregate_impl(
        &self,
        out: [usize; 4],
        x3: &HostTensor<f64>,
        adj: &HostTensor<f64>,
        pa: &HostTensor<f64>,
        shift: &HostTensor<f64>,
        residual: Option<&HostTensor<f64>>,
        act: Activation,
    ) -> Result<HostTensor<f64>> {
        room("ctr_aggregate", &out)?;
        Ok(reference::ctr_aggregate(
            x3,
            adj,
            pa,
            shift.data(),
            residual,
            act.is_relu(),
        ))
    }

    fn max_pool_temporal_impl(
        &self,
        out: [usize; 4],
        x: &HostTensor<f64>,
        affine: Option<(&HostTensor<f64>, &HostTensor<f64>)>,
        p: MaxPool,
    ) -> Result<HostTensor<f64>> {
        room("max_pool_temporal", &out)?;
        let y = reference::max_pool_temporal(x, p.kernel, p.stride, p.padding);
        Ok(match affine {
            Some((scale, shift)) => reference::channel_affine(&y, None, scale, shift),
            None => y,
        })
    }

    fn adaptive_avg_pool_impl(
        &self,
        out: [usize; 4],
        x: &HostTensor<f64>,
        out_t: usize,
        out_v: usize,
    ) -> Result<HostTensor<f64>> {
        room("adaptive_avg_pool", &out)?;
        Ok(reference::adaptive_avg_pool(x, out_t, out_v))
    }

    fn resize_impl(
        &self,
        out: [usize; 4],
        x: &HostTensor<f64>,
        out_t: usize,
        out_v: usize,
        mode: Resize,
    ) -> Result<HostTensor<f64>> {
        room("resize", &out)?;
        Ok(match mode {
            Resize::Nearest => reference::resize_nearest(x, out_t, out_v),
            Resize::BilinearAlignCorners => reference::resize_bilinear(x, out_t, out_v),
        })
    }

    fn node_conv_impl(
        &self,
        out: [usize; 4],
        x: &HostTensor<f64>,
        w: &HostTensor<f64>,
        bias: Option<&HostTensor<f64>>,
        p: NodeConv,
    ) -> Result<HostTensor<f64>> {
        room("node_conv", &out)?;
        let cp = Conv2dParams {
            stride: (p.stride, 1),
            padding: (p.padding, 0),
            dilation: (1, 1),
            groups: p.groups,
        };
        Ok(finish(reference::conv2d(x, w, bias, cp), None, p.act))
    }

    fn conv3d_impl(
        &self,
        out: [usize; 5],
        x: &HostTensor<f64>,
        w: &HostTensor<f64>,
        bias: Option<&HostTensor<f64>>,
        p: Conv3d,
    ) -> Result<HostTensor<f64>> {
        room("conv3d", &out)?;
        let y = reference::conv3d(x, w, bias, p.stride, p.padding);
        Ok(finish(y, None, p.act))
    }

    fn max_pool3d_impl(
        &self,
        out: [usize; 5],
        x: &HostTensor<f64>,
        win: Window3d,
    ) -> Result<HostTensor<f64>> {
        room("max_pool3d", &out)?;
        Ok(reference::max_pool3d(x, win))
    }

    fn layer_norm_impl(
        &self,
        _out: Vec<usize>,
        x: &HostTensor<f64>,
        eps: f64,
    ) -> Result<HostTensor<f64>> {
        room("layer_norm", x.shape())?;
        Ok(reference::layer_norm(x, eps))
    }
}
