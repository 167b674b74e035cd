//! TFGCN's / MMGCN's `Classifer`: two depthwise-separable blocks and a 1x1 to the classes.

use super::Taps;
use super::layers::{Conv, conv_dims, conv_unit, load_stored, pointwise_spec, some};
use crate::backend::Backend;
use crate::error::Result;
use crate::ops::Activation;
use crate::ops::conv::Pointwise;
use crate::weights::WeightReader;

/// `_DSConv`: depthwise k x kv conv (BN, ReLU) — (3, 1) along T, or (3, V) collapsing the
/// nodes — then 1x1 (BN, ReLU).
#[derive(Clone, Debug)]
pub struct DepthwiseSeparable<B: Backend> {
    name: String,
    depthwise: Conv<B>,
    pointwise: Conv<B>,
}

impl<B: Backend> DepthwiseSeparable<B> {
    pub fn load(r: &mut WeightReader, b: &B, p: &str) -> Result<Option<Self>> {
        let dw = format!("{p}.conv.0.conv.0");
        let [channels, ..] = some!(conv_dims(r, &dw));
        let bn = format!("{p}.conv.0.conv.1");
        let depthwise = load_stored(r, b, (&dw, false, Some(&bn)), channels, Activation::Relu)?;
        let pointwise = conv_unit(r, b, &format!("{p}.conv.1"), false, Activation::Relu)?;
        Ok(Some(Self {
            name: p.to_string(),
            depthwise: some!(depthwise),
            pointwise: some!(pointwise),
        }))
    }

    pub fn forward(&self, b: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let h = self.depthwise.forward(b, x, None)?;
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
        let [classes, cin, ..] = some!(conv_dims(r, &format!("{p}.out.0")));
        let host = pointwise_spec(&format!("{p}.out.0"), false, None, classes, cin).read(r);
        Ok(Some(Self {
            name: p.to_string(),
            dsconv1: some!(dsconv1),
            dsconv2: some!(dsconv2),
            out: Conv::pointwise(b, &host, Pointwise::default())?,
            classes,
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
