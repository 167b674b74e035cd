//! The reference executor: the `mmgcn-reference` crate (direct loops, f64 accumulation)
//! behind the same op interface, after the same shape checks the other executors make. It is
//! the validator every executor is checked against, not a fast path (`--device reference`).

use mmgcn_reference as reference;
use mmgcn_reference::{Conv2dParams, HostTensor};

use super::Backend;
use crate::error::{Error, Result};
use crate::ops::conv::{self, NodeConv, Pointwise, Temporal};
use crate::ops::elementwise::{self, Unary};
use crate::ops::encoding::{self, Sinusoidal};
use crate::ops::pool::{self, MaxPool};
use crate::ops::resize::{self, Resize};
use crate::ops::volume::{self, Conv3d};
use crate::ops::{Activation, graph_conv, layout, normalization};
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

    fn upload(&self, host: &HostTensor) -> Result<HostTensor> {
        if host.shape().is_empty() || host.shape().contains(&0) {
            return Err(Error::shape(
                "upload",
                "a shape with no zero-sized dimension",
                format!("{:?}", host.shape()),
            ));
        }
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

    fn pointwise_conv(
        &self,
        x: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        residual: Option<&HostTensor>,
        p: Pointwise,
    ) -> Result<HostTensor> {
        conv::pointwise_shape(
            x.shape(),
            w.shape(),
            bias.map(|b| b.shape()),
            residual.map(|r| r.shape()),
            p,
        )?;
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

    fn temporal_conv(
        &self,
        x: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        residual: Option<&HostTensor>,
        p: Temporal,
    ) -> Result<HostTensor> {
        conv::temporal_shape(
            x.shape(),
            w.shape(),
            bias.map(|b| b.shape()),
            residual.map(|r| r.shape()),
            p,
        )?;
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

    fn channel_affine(
        &self,
        x: &HostTensor,
        scale: &HostTensor,
        shift: &HostTensor,
        act: Activation,
    ) -> Result<HostTensor> {
        normalization::affine_shape(x.shape(), scale.shape(), shift.shape())?;
        Ok(finish(
            reference::channel_affine(x, scale, shift),
            None,
            act,
        ))
    }

    fn sinusoidal_encoding(
        &self,
        x: &HostTensor,
        _scales: &HostTensor,
        p: Sinusoidal,
    ) -> Result<HostTensor> {
        // The reference computes the frequencies from their definition, not from the table.
        encoding::sinusoidal_shape(x.shape(), p)?;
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

    fn add(&self, a: &HostTensor, b: &HostTensor, act: Activation) -> Result<HostTensor> {
        elementwise::add_shape(a.shape(), b.shape())?;
        Ok(finish(reference::add(a, b), None, act))
    }

    fn concat_channels(&self, xs: &[&HostTensor]) -> Result<HostTensor> {
        let shapes: Vec<&[usize]> = xs.iter().map(|x| x.shape()).collect();
        layout::concat_shape(&shapes)?;
        Ok(reference::concat_channels(xs))
    }

    fn narrow_channels(&self, x: &HostTensor, start: usize, len: usize) -> Result<HostTensor> {
        layout::narrow_shape(x.shape(), start, len)?;
        Ok(reference::narrow_channels(x, start, len))
    }

    fn pgcn_attention(
        &self,
        proj: &HostTensor,
        coef: &HostTensor,
        adj: &HostTensor,
    ) -> Result<HostTensor> {
        graph_conv::pgcn_attention_shape(proj.shape(), coef.shape(), adj.shape())?;
        Ok(reference::pgcn_attention(proj, coef.data(), adj))
    }

    fn graph_aggregate(&self, x: &HostTensor, adj: &HostTensor) -> Result<HostTensor> {
        graph_conv::graph_aggregate_shape(x.shape(), adj.shape())?;
        Ok(reference::graph_aggregate(x, adj))
    }

    fn ctr_relation(&self, proj: &HostTensor, subsets: usize) -> Result<HostTensor> {
        graph_conv::ctr_relation_shape(proj.shape(), subsets)?;
        Ok(reference::ctr_relation(proj, subsets))
    }

    fn ctr_aggregate(
        &self,
        x3: &HostTensor,
        adj: &HostTensor,
        pa: &HostTensor,
        shift: &HostTensor,
        residual: Option<&HostTensor>,
        act: Activation,
    ) -> Result<HostTensor> {
        graph_conv::ctr_aggregate_shape(
            x3.shape(),
            adj.shape(),
            pa.shape(),
            shift.shape(),
            residual.map(|r| r.shape()),
        )?;
        Ok(reference::ctr_aggregate(
            x3,
            adj,
            pa,
            shift.data(),
            residual,
            act.is_relu(),
        ))
    }

    fn max_pool_temporal(
        &self,
        x: &HostTensor,
        affine: Option<(&HostTensor, &HostTensor)>,
        p: MaxPool,
    ) -> Result<HostTensor> {
        pool::max_pool_shape(x.shape(), affine.map(|(a, b)| (a.shape(), b.shape())), p)?;
        let y = reference::max_pool_temporal(x, p.kernel, p.stride, p.padding);
        Ok(match affine {
            Some((scale, shift)) => reference::channel_affine(&y, scale, shift),
            None => y,
        })
    }

    fn adaptive_avg_pool(&self, x: &HostTensor, out_t: usize, out_v: usize) -> Result<HostTensor> {
        pool::adaptive_pool_shape(x.shape(), out_t, out_v)?;
        Ok(reference::adaptive_avg_pool(x, out_t, out_v))
    }

    fn resize(
        &self,
        x: &HostTensor,
        out_t: usize,
        out_v: usize,
        mode: Resize,
    ) -> Result<HostTensor> {
        resize::resize_shape(x.shape(), out_t, out_v)?;
        Ok(match mode {
            Resize::Nearest => reference::resize_nearest(x, out_t, out_v),
            Resize::BilinearAlignCorners => reference::resize_bilinear(x, out_t, out_v),
        })
    }

    fn node_conv(
        &self,
        x: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        p: NodeConv,
    ) -> Result<HostTensor> {
        conv::node_conv_shape(x.shape(), w.shape(), bias.map(|b| b.shape()), p)?;
        let cp = Conv2dParams {
            stride: (p.stride, 1),
            padding: (p.padding, 0),
            dilation: (1, 1),
            groups: p.groups,
        };
        Ok(finish(reference::conv2d(x, w, bias, cp), None, p.act))
    }

    fn conv3d(
        &self,
        x: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        p: Conv3d,
    ) -> Result<HostTensor> {
        volume::conv3d_shape(x.shape(), w.shape(), bias.map(|b| b.shape()), p)?;
        let y = reference::conv3d(x, w, bias, p.stride, p.padding);
        Ok(finish(y, None, p.act))
    }

    fn max_pool3d(&self, x: &HostTensor, win: Window3d) -> Result<HostTensor> {
        volume::max_pool3d_shape(x.shape(), win)?;
        Ok(reference::max_pool3d(x, win))
    }

    fn layer_norm(&self, x: &HostTensor, eps: f64) -> Result<HostTensor> {
        volume::layer_norm_shape(x.shape(), eps)?;
        Ok(reference::layer_norm(x, eps))
    }
}
