//! The temporal half of an encoder unit.
//!
//! - [`TemporalConvUnit`] is PGCN's `unit_tcn`: one K x 1 conv (stride s) with BatchNorm.
//! - [`MultiScaleTemporal`] is TFGCN's `MultiScale_TemporalConv`: dilated K x 1 branches, a
//!   max-pool branch and a 1x1 branch, each Cout/branches channels, concatenated.

use mmgcn_reference::HostTensor;

use super::layers::{Conv, ConvSpec, HostConv, bn_affine, conv_dims, pointwise_spec};
use crate::backend::Backend;
use crate::error::Result;
use crate::io::safetensors::WeightReader;
use crate::ops::Activation;
use crate::ops::conv::{Pointwise, Temporal};
use crate::ops::pool::MaxPool;

/// The dilations of the authors' encoder units (`PGCN_Encoder_unit`), kernel 5 each.
pub const DILATIONS: [usize; 6] = [1, 2, 3, 5, 7, 9];

/// PGCN's temporal conv (conv + BN; the unit's residual and ReLU are fused into it).
#[derive(Clone, Debug)]
pub struct TemporalConvUnit<B: Backend> {
    conv: Conv<B>,
}

impl<B: Backend> TemporalConvUnit<B> {
    /// Loads `{prefix}.conv.weight` (C, C, K, 1), `.bias`, `{prefix}.bn`; padding (K-1)/2.
    pub fn load(
        r: &mut WeightReader,
        b: &B,
        prefix: &str,
        channels: usize,
        stride: usize,
    ) -> Result<Option<Self>> {
        let Some([_, _, k, _]) = conv_dims(r, &format!("{prefix}.conv")) else {
            r.skip_prefix(prefix);
            return Ok(None);
        };
        let host = ConvSpec {
            conv: &format!("{prefix}.conv"),
            bias: true,
            bn: Some(&format!("{prefix}.bn")),
            shape: [channels, channels, k],
            kernel: [k, 1],
        }
        .read(r);
        let p = Temporal {
            stride,
            padding: (k - 1) / 2,
            act: Activation::Relu,
            ..Default::default()
        };
        Ok(Some(Self {
            conv: Conv::temporal(b, &host, p)?,
        }))
    }

    /// relu(bn(conv(x)) + residual).
    pub fn forward(&self, b: &B, x: &B::Tensor, residual: Option<&B::Tensor>) -> Result<B::Tensor> {
        self.conv.forward(b, x, residual)
    }
}

/// TFGCN's multi-scale temporal conv.
#[derive(Clone, Debug)]
pub struct MultiScaleTemporal<B: Backend> {
    /// The first 1x1 conv (+BN+ReLU) of every dilated branch and of the max-pool branch,
    /// stacked: ((D+1)*Cb, C).
    reduce: Conv<B>,
    /// One K x 1 conv (+BN+ReLU) per dilation, over its own Cb channels of `reduce`.
    dilated: Vec<Conv<B>>,
    pool: MaxPool,
    /// The BatchNorm after the max pool: (Cb) scale and shift.
    pool_bn: (B::Tensor, B::Tensor),
    /// The 1x1 branch (stride s, bias, BN).
    point: Conv<B>,
    branch: usize,
}

impl<B: Backend> MultiScaleTemporal<B> {
    /// Loads `{prefix}.branches.*` for C -> C channels with temporal stride `stride`.
    pub fn load(
        r: &mut WeightReader,
        b: &B,
        prefix: &str,
        channels: usize,
        stride: usize,
    ) -> Result<Option<Self>> {
        let d = DILATIONS.len();
        let Some([cb, ..]) = conv_dims(r, &format!("{prefix}.branches.0.0.conv.0")) else {
            r.skip_prefix(prefix);
            return Ok(None);
        };
        let br = |j: usize, rest: &str| format!("{prefix}.branches.{j}.{rest}");
        // The first 1x1 of each dilated branch and of the max-pool branch (index d).
        let firsts: Vec<HostConv> = (0..=d)
            .map(|j| {
                let conv = br(j, "0.conv.0");
                pointwise_spec(&conv, false, Some(&br(j, "0.conv.1")), cb, channels).read(r)
            })
            .collect();
        let reduce = Conv::pointwise(
            b,
            &HostConv::stack(&firsts),
            Pointwise {
                act: Activation::Relu,
                ..Default::default()
            },
        )?;
        let dilated = Self::load_dilated(r, b, prefix, cb, stride)?;
        let (scale, shift) = bn_affine(r, &br(d, "2"), cb);
        let point = pointwise_spec(
            &br(d + 1, "conv.0"),
            true,
            Some(&br(d + 1, "conv.1")),
            cb,
            channels,
        )
        .read(r);
        Ok(Some(Self {
            reduce,
            dilated,
            pool: MaxPool {
                kernel: 3,
                stride,
                padding: 1,
            },
            // f32 whatever the executor stores, as every weight (`ops::weight_f32`).
            pool_bn: (
                b.upload_f32(&HostTensor::new([cb], scale))?,
                b.upload_f32(&HostTensor::new([cb], shift))?,
            ),
            point: Conv::pointwise(
                b,
                &point,
                Pointwise {
                    t_stride: stride,
                    act: Activation::None,
                },
            )?,
            branch: cb,
        }))
    }

    /// The K x 1 conv (+BN+ReLU) of each dilated branch, `{prefix}.branches.{j}.1.*`.
    fn load_dilated(
        r: &mut WeightReader,
        b: &B,
        prefix: &str,
        cb: usize,
        stride: usize,
    ) -> Result<Vec<Conv<B>>> {
        let br = |j: usize, rest: &str| format!("{prefix}.branches.{j}.{rest}");
        let d = DILATIONS.len();
        let mut dilated = Vec::with_capacity(d);
        for (j, &dil) in DILATIONS.iter().enumerate() {
            let name = br(j, "1.conv.0");
            // A missing weight is recorded; the authors' kernel 5 keeps loading going.
            let k = conv_dims(r, &name).map_or(5, |d| d[2]);
            let host = ConvSpec {
                conv: &name,
                bias: false,
                bn: Some(&br(j, "1.conv.1")),
                shape: [cb, cb, k],
                kernel: [k, 1],
            }
            .read(r);
            let p = Temporal {
                stride,
                dilation: dil,
                padding: (k - 1) * dil / 2,
                act: Activation::Relu,
                groups: 1,
            };
            dilated.push(Conv::temporal(b, &host, p)?);
        }
        Ok(dilated)
    }

    /// x (N, C, T, V) -> (N, C, ceil(T / stride), V): `act(branches concatenated + residual)`
    /// (the unit's residual and ReLU, fused into the concatenation where the executor can).
    pub fn forward(
        &self,
        b: &B,
        x: &B::Tensor,
        residual: Option<&B::Tensor>,
        act: Activation,
    ) -> Result<B::Tensor> {
        let cb = self.branch;
        let reduced = self.reduce.forward(b, x, None)?;
        let mut outs = Vec::with_capacity(self.dilated.len() + 2);
        for (j, conv) in self.dilated.iter().enumerate() {
            let part = b.narrow_channels(&reduced, j * cb, cb)?;
            outs.push(conv.forward(b, &part, None)?);
        }
        let part = b.narrow_channels(&reduced, self.dilated.len() * cb, cb)?;
        outs.push(b.max_pool_temporal(
            &part,
            Some((&self.pool_bn.0, &self.pool_bn.1)),
            self.pool,
        )?);
        outs.push(self.point.forward(b, x, None)?);
        let refs: Vec<&B::Tensor> = outs.iter().collect();
        b.concat_residual(&refs, residual, act)
    }
}

/// Either kind, as an encoder unit holds it.
#[derive(Clone, Debug)]
pub enum TemporalBlock<B: Backend> {
    Single(TemporalConvUnit<B>),
    MultiScale(MultiScaleTemporal<B>),
}
