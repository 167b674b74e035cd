//! The reference executor: the `mmgcn-reference` crate (direct loops, f64 accumulation)
//! behind the same op interface, after the same shape checks the other executors make. It is
//! the validator every executor is checked against, not a fast path (`--device reference`).

use mmgcn_reference as reference;
use mmgcn_reference::{Conv2dParams, HostTensor};

use super::Backend;
use crate::error::{Error, Result};
use crate::ops::Activation;
use crate::ops::conv::{NodeConv, Pointwise, Temporal};
use crate::ops::elementwise::Unary;
use crate::ops::encoding::Sinusoidal;
use crate::ops::pool::MaxPool;
use crate::ops::resize::Resize;
use crate::ops::volume::Conv3d;
use mmgcn_reference::Window3d;

/// The plain-Rust reference (f64 accumulation, no wgpu): `--device reference`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Reference;

fn finish(y: HostTensor, residual: Option<&HostTensor>, act: Activation) -> HostTensor {
    let y = match residual {
        Some(r) => reference::add(&y, r),
        None => y,
    };
    match act {
        Activation::None => y,
        Activation::Relu => reference::relu(&y),
    }
}

fn as_conv_weight(w: &HostTensor, k: usize) -> HostTensor {
    let s = w.shape();
    HostTensor::new([s[0], s[1], k, 1], w.data().to_vec())
}

impl Backend for Reference {
    type Tensor = HostTensor;

    fn describe(&self) -> String {
        "reference: mmgcn-reference (f64)".into()
    }

    fn max_binding_bytes(&self) -> Option<u64> {
        None
    }

    fn upload_impl(&self, host: &HostTensor) -> Result<HostTensor> {
        Ok(host.clone())
    }

    fn download(&self, t: &HostTensor) -> Result<HostTensor> {
        Ok(t.clone())
    }

    fn shape<'a>(&self, t: &'a HostTensor) -> &'a [usize] {
        t.shape()
    }

    fn reshape(&self, t: &HostTensor, shape: &[usize]) -> Result<HostTensor> {
        t.clone()
            .reshape(shape)
            .map_err(|m| Error::shape("reshape", format!("a shape of {} elements", t.numel()), m))
    }

    fn pointwise_conv_impl(
        &self,
        _out: [usize; 4],
        x: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        residual: Option<&HostTensor>,
        p: Pointwise,
    ) -> Result<HostTensor> {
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
        _out: [usize; 4],
        x: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        residual: Option<&HostTensor>,
        p: Temporal,
    ) -> Result<HostTensor> {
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
        _out: [usize; 4],
        x: &HostTensor,
        scale: &HostTensor,
        shift: &HostTensor,
        act: Activation,
    ) -> Result<HostTensor> {
        Ok(finish(
            reference::channel_affine(x, scale, shift),
            None,
            act,
        ))
    }

    fn sinusoidal_encoding_impl(
        &self,
        _out: [usize; 4],
        x: &HostTensor,
        _scales: &HostTensor,
        p: Sinusoidal,
    ) -> Result<HostTensor> {
        // The reference computes the frequencies from their definition, not from the table.
        Ok(reference::sinusoidal_encoding(
            x, p.out_dim, p.alpha, p.beta,
        ))
    }

    fn unary(&self, x: &HostTensor, op: Unary) -> Result<HostTensor> {
        Ok(match op {
            Unary::Relu => reference::relu(x),
            Unary::Sigmoid => reference::sigmoid(x),
            Unary::Tanh => reference::tanh(x),
        })
    }

    fn add_impl(
        &self,
        _out: Vec<usize>,
        a: &HostTensor,
        b: &HostTensor,
        act: Activation,
    ) -> Result<HostTensor> {
        Ok(finish(reference::add(a, b), None, act))
    }

    fn concat_channels_impl(&self, _out: Vec<usize>, xs: &[&HostTensor]) -> Result<HostTensor> {
        Ok(reference::concat_channels(xs))
    }

    fn narrow_channels_impl(
        &self,
        _out: Vec<usize>,
        x: &HostTensor,
        start: usize,
        len: usize,
    ) -> Result<HostTensor> {
        Ok(reference::narrow_channels(x, start, len))
    }

    fn pgcn_attention_impl(
        &self,
        _out: [usize; 4],
        proj: &HostTensor,
        coef: &HostTensor,
        adj: &HostTensor,
    ) -> Result<HostTensor> {
        Ok(reference::pgcn_attention(proj, coef.data(), adj))
    }

    fn graph_aggregate_impl(
        &self,
        _out: [usize; 4],
        x: &HostTensor,
        adj: &HostTensor,
    ) -> Result<HostTensor> {
        Ok(reference::graph_aggregate(x, adj))
    }

    fn ctr_relation_impl(
        &self,
        _out: [usize; 4],
        proj: &HostTensor,
        subsets: usize,
    ) -> Result<HostTensor> {
        Ok(reference::ctr_relation(proj, subsets))
    }

    fn ctr_aggregate_impl(
        &self,
        _out: [usize; 4],
        x3: &HostTensor,
        adj: &HostTensor,
        pa: &HostTensor,
        shift: &HostTensor,
        residual: Option<&HostTensor>,
        act: Activation,
    ) -> Result<HostTensor> {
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
        _out: [usize; 4],
        x: &HostTensor,
        affine: Option<(&HostTensor, &HostTensor)>,
        p: MaxPool,
    ) -> Result<HostTensor> {
        let y = reference::max_pool_temporal(x, p.kernel, p.stride, p.padding);
        Ok(match affine {
            Some((scale, shift)) => reference::channel_affine(&y, scale, shift),
            None => y,
        })
    }

    fn adaptive_avg_pool_impl(
        &self,
        _out: [usize; 4],
        x: &HostTensor,
        out_t: usize,
        out_v: usize,
    ) -> Result<HostTensor> {
        Ok(reference::adaptive_avg_pool(x, out_t, out_v))
    }

    fn resize_impl(
        &self,
        _out: [usize; 4],
        x: &HostTensor,
        out_t: usize,
        out_v: usize,
        mode: Resize,
    ) -> Result<HostTensor> {
        Ok(match mode {
            Resize::Nearest => reference::resize_nearest(x, out_t, out_v),
            Resize::BilinearAlignCorners => reference::resize_bilinear(x, out_t, out_v),
        })
    }

    fn node_conv_impl(
        &self,
        _out: [usize; 4],
        x: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        p: NodeConv,
    ) -> Result<HostTensor> {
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
        _out: [usize; 5],
        x: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        p: Conv3d,
    ) -> Result<HostTensor> {
        let y = reference::conv3d(x, w, bias, p.stride, p.padding);
        Ok(finish(y, None, p.act))
    }

    fn max_pool3d_impl(
        &self,
        _out: [usize; 5],
        x: &HostTensor,
        win: Window3d,
    ) -> Result<HostTensor> {
        Ok(reference::max_pool3d(x, win))
    }

    fn layer_norm_impl(&self, x: &HostTensor, eps: f64) -> Result<HostTensor> {
        Ok(reference::layer_norm(x, eps))
    }
}
