//! TFGCN's / MMGCN's `Classifer`: two depthwise-separable blocks and a 1x1 to the classes.

use mmgcn_reference::HostTensor;

use super::Taps;
use super::decoder::some;
use super::layers::{Conv, ConvSpec, conv_dims, conv_unit, pointwise_spec};
use crate::backend::Backend;
use crate::error::Result;
use crate::ops::Activation;
use crate::ops::conv::{NodeConv, Pointwise, Temporal};
use crate::weights::WeightReader;

/// The depthwise half of a `_DSConv`: (3, 1) along T, or (3, V) collapsing the nodes.
#[derive(Clone, Debug)]
enum Depthwise<B: Backend> {
    Temporal(Conv<B>),
    Nodes {
        w: B::Tensor,
        bias: B::Tensor,
        p: NodeConv,
    },
}

/// `_DSConv`: depthwise k x kv conv (BN, ReLU), then 1x1 (BN, ReLU).
#[derive(Clone, Debug)]
pub struct DepthwiseSeparable<B: Backend> {
    name: String,
    depthwise: Depthwise<B>,
    pointwise: Conv<B>,
}

impl<B: Backend> DepthwiseSeparable<B> {
    pub fn load(r: &mut WeightReader, b: &B, p: &str) -> Result<Option<Self>> {
        let dw = format!("{p}.conv.0.conv.0");
        let d = some!(conv_dims(r, &dw));
        let (c, k, kv) = (
            d[0],
            d.get(2).copied().unwrap_or(1),
            d.get(3).copied().unwrap_or(1),
        );
        let host = ConvSpec {
            conv: &dw,
            bias: false,
            bn: Some(&format!("{p}.conv.0.conv.1")),
            shape: [c, 1, k * kv],
            kernel: [k, kv],
        }
        .read(r);
        let depthwise = if kv == 1 {
            let t = Temporal {
                padding: (k - 1) / 2,
                groups: c,
                act: Activation::Relu,
                ..Default::default()
            };
            Depthwise::Temporal(Conv::temporal(b, &host, t)?)
        } else {
            let w = host.w.reshape([c, 1, k, kv]).expect("same size");
            Depthwise::Nodes {
                w: b.upload(&w)?,
                bias: b.upload(host.bias.as_ref().unwrap_or(&HostTensor::zeros([c])))?,
                p: NodeConv {
                    padding: (k - 1) / 2,
                    groups: c,
                    act: Activation::Relu,
                    ..Default::default()
                },
            }
        };
        let pointwise = some!(conv_unit(
            r,
            b,
            &format!("{p}.conv.1"),
            false,
            Activation::Relu
        )?);
        Ok(Some(Self {
            name: p.to_string(),
            depthwise,
            pointwise,
        }))
    }

    pub fn forward(&self, b: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let h = match &self.depthwise {
            Depthwise::Temporal(c) => c.forward(b, x, None)?,
            Depthwise::Nodes { w, bias, p } => b.node_conv(x, w, Some(bias), *p)?,
        };
        self.pointwise.forward(b, &h, None)
    }
}

/// The classifier: dsconv1, dsconv2, `out` (1x1, no bias) to the classes.
#[derive(Clone, Debug)]
pub struct Classifier<B: Backend> {
    name: String,
    dsconv1: DepthwiseSeparable<B>,
    dsconv2: DepthwiseSeparable<B>,
    out: Conv<B>,
    pub classes: usize,
}

impl<B: Backend> Classifier<B> {
    pub fn load(r: &mut WeightReader, b: &B, p: &str) -> Result<Option<Self>> {
        let dsconv1 = DepthwiseSeparable::load(r, b, &format!("{p}.dsconv1"))?;
        let dsconv2 = DepthwiseSeparable::load(r, b, &format!("{p}.dsconv2"))?;
        let d = some!(conv_dims(r, &format!("{p}.out.0")));
        let host = pointwise_spec(&format!("{p}.out.0"), false, None, d[0], d[1]).read(r);
        Ok(Some(Self {
            name: p.to_string(),
            dsconv1: some!(dsconv1),
            dsconv2: some!(dsconv2),
            out: Conv::pointwise(b, &host, Pointwise::default())?,
            classes: d[0],
        }))
    }

    /// x (N, C, T, V) -> (N, classes, T, 1).
    pub fn forward(&self, b: &B, x: &B::Tensor, taps: &mut Taps<B::Tensor>) -> Result<B::Tensor> {
        let h = self.dsconv1.forward(b, x)?;
        taps.record(&self.dsconv1.name, &h);
        let h = self.dsconv2.forward(b, &h)?;
        taps.record(&self.dsconv2.name, &h);
        let y = self.out.forward(b, &h, None)?;
        taps.record(&self.name, &y);
        Ok(y)
    }
}
