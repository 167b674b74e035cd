//! TFGCN's / MMGCN's `Classifer`: two depthwise-separable blocks and a 1x1 to the classes;
//! and MMGCN's fixed Gaussian smoothing of the logits along T.

use super::Taps;
use mmgcn_reference::HostTensor;

use super::layers::{Conv, HostConv, conv_dims, conv_unit, load_stored, pointwise_spec, some};
use crate::backend::Backend;
use crate::error::Result;
use crate::io::safetensors::WeightReader;
use crate::ops::Activation;
use crate::ops::conv::{Pointwise, Temporal};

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
        // Stored in f32 whatever the executor stores (see `forward`).
        let b = &b.widened();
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

    /// x (N, C, T, V) -> (N, classes, T, 1), in f32 whatever the executor stores: dsconv1
    /// sums the nodes away and its batch norm rescales that sum by its own spread, which
    /// multiplies the rounding of an f16 store (measured on the TFGCN fixture: 1.8x
    /// PyTorch's f16 error there); past it the tensors are V times smaller, so f32 costs
    /// little.
    pub fn forward(&self, b: &B, x: &B::Tensor, taps: &mut Taps<B::Tensor>) -> Result<B::Tensor> {
        let wide = b.widened();
        let y = self.forward_f32(&wide, &b.to_f32(x)?, taps)?;
        b.to_storage(&y)
    }

    fn forward_f32(&self, b: &B, x: &B::Tensor, taps: &mut Taps<B::Tensor>) -> Result<B::Tensor> {
        let h = self.dsconv1.forward(b, x)?;
        taps.record(&self.dsconv1.name, &h);
        let h = self.dsconv2.forward(b, &h)?;
        taps.record(&self.dsconv2.name, &h);
        let y = self.out.forward(b, &h, None)?;
        taps.record(&self.name, &y);
        Ok(y)
    }
}

/// The normalised Gaussian taps `exp(-(k - w/2)^2 / (2 sigma^2))` of the authors'
/// `gaussian_kernel`, rounded as it rounds them: each exponential in f64 (`math.exp`) stored
/// in an f32 tensor (`torch.Tensor([...])`), summed and divided in f32 (`gauss /=
/// gauss.sum()`), whatever the dtype the model runs in.
pub fn gaussian_taps(window: usize, sigma: f64) -> Vec<f64> {
    let centre = (window / 2) as f64;
    let raw: Vec<f32> = (0..window)
        .map(|k| (-(k as f64 - centre).powi(2) / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let sum: f32 = raw.iter().sum();
    raw.into_iter().map(|g| (g / sum) as f64).collect()
}

/// MMGCN's `apply_gaussian_filter(y, 3)`: every class's logits smoothed along T with the
/// fixed 3-tap Gaussian (sigma 1: 0.27407, 0.45186, 0.27407), zero padded so T is kept. Not
/// a weight of the checkpoint; a depthwise 3 x 1 conv with these taps.
#[derive(Clone, Debug)]
pub struct GaussianSmoothing<B: Backend> {
    conv: Conv<B>,
}

impl<B: Backend> GaussianSmoothing<B> {
    pub const WINDOW: usize = 3;
    pub const SIGMA: f64 = 1.0;

    pub fn new(b: &B, classes: usize) -> crate::Result<Self> {
        let taps = gaussian_taps(Self::WINDOW, Self::SIGMA);
        let w = HostTensor::from_fn([classes, 1, Self::WINDOW], |i| taps[i % Self::WINDOW]);
        let p = Temporal {
            padding: Self::WINDOW / 2,
            groups: classes,
            ..Temporal::default()
        };
        Ok(Self {
            conv: Conv::temporal(b, &HostConv { w, bias: None }, p)?,
        })
    }

    /// logits (N, classes, T, 1) -> smoothed (N, classes, T, 1).
    pub fn forward(&self, b: &B, logits: &B::Tensor) -> Result<B::Tensor> {
        self.conv.forward(b, logits, None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::Reference;

    #[test]
    fn gaussian_taps_are_the_authors() {
        let t = gaussian_taps(3, 1.0);
        // PyTorch 2.16's `gaussian_kernel(3, 1.0)`, to the bit (f32 values).
        assert_eq!(
            t,
            [0.2740686237812042, 0.45186275243759155, 0.2740686237812042]
        );
        // exp(-1/2) / (1 + 2 exp(-1/2)) and 1 / (1 + 2 exp(-1/2)), to f32's rounding.
        let e = (-0.5f64).exp();
        assert!((t[0] - e / (1.0 + 2.0 * e)).abs() < 1e-7 && t[0] == t[2]);
        assert!((t[1] - 1.0 / (1.0 + 2.0 * e)).abs() < 1e-7);
        assert!((t[0] - 0.27407).abs() < 1e-5 && (t[1] - 0.45186).abs() < 1e-5);
    }

    #[test]
    fn smoothing_by_hand_with_zero_padding() {
        let s = GaussianSmoothing::new(&Reference, 2).unwrap();
        let x = HostTensor::from_fn([1, 2, 4, 1], |i| {
            [1.0, -2.0, 0.5, 3.0, 7.0, 0.0, 1.0, 2.0][i]
        });
        let y = s.forward(&Reference, &x).unwrap();
        let t = gaussian_taps(3, 1.0);
        let (a, c) = (t[0], t[1]);
        let want = [
            c * 1.0 + a * -2.0,
            a * 1.0 + c * -2.0 + a * 0.5,
            a * -2.0 + c * 0.5 + a * 3.0,
            a * 0.5 + c * 3.0,
            c * 7.0,
            a * 7.0 + a * 1.0,
            c * 1.0 + a * 2.0,
            a * 1.0 + c * 2.0,
        ];
        for (g, w) in y.data().iter().zip(want) {
            assert!((*g - w).abs() < 1e-6, "{:?} vs {want:?}", y.data());
        }
    }
}
