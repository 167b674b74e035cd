//! The motion encoder shared by PGCN, TFGCN and MMGCN: `data_bn`, then ten units of graph conv
//! (spatial) and temporal conv with a residual, channels 3 -> 64 x4 -> 128 x3 -> 256 x3 in the
//! authors' widths (read from the weights here), stride 2 at units 5 and 8.

use mmgcn_reference::HostTensor;

use super::gcn::{AttentionGcn, CtrGcn, GraphConv};
use super::layers::{Conv, Residual, pointwise_spec};
use super::temporal::{MultiScaleTemporal, TemporalBlock, TemporalConvUnit};
use super::{ModelKind, Taps};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::io::safetensors::WeightReader;
use crate::ops::Activation;
use crate::ops::conv::Pointwise;
use crate::ops::elementwise::Unary;
use crate::ops::normalization::data_bn_affine;

/// Temporal stride of each of the ten units (fixed by the authors' code, not by the weights).
pub const UNIT_STRIDES: [usize; 10] = [1, 1, 1, 1, 2, 1, 1, 2, 1, 1];

/// `data_bn`: BatchNorm1d over the V*C channels of the raw coordinates, as a (C, V) centred
/// affine.
#[derive(Clone, Debug)]
pub struct DataNorm<B: Backend> {
    centre: B::Tensor,
    scale: B::Tensor,
    shift: B::Tensor,
    pub channels: usize,
    pub nodes: usize,
}

impl<B: Backend> DataNorm<B> {
    /// Loads `data_bn.*` (C*V channels, channel index v*C + c) for `channels` coordinates.
    pub fn load(r: &mut WeightReader, b: &B, channels: usize, nodes: usize) -> Result<Self> {
        let bn = r.batch_norm("data_bn", channels * nodes);
        let [centre, scale, shift] = data_bn_affine(&bn, channels, nodes)
            .unwrap_or_else(|_| std::array::from_fn(|_| HostTensor::zeros([channels, nodes])));
        // f32 in an f16 context too: the normalised coordinates feed the sinusoidal encoding.
        Ok(Self {
            centre: b.upload_f32(&centre)?,
            scale: b.upload_f32(&scale)?,
            shift: b.upload_f32(&shift)?,
            channels,
            nodes,
        })
    }

    /// motion (N, C, T, V, 1) -> (N, C, T, V), normalised, stored in f32 (convert it with
    /// [`BackendImpl::to_storage`](crate::backend::BackendImpl::to_storage) for the ops of an f16 executor; upload motion with
    /// [`Backend::upload_f32`] to keep its full precision).
    pub fn forward(&self, b: &B, motion: &B::Tensor) -> Result<B::Tensor> {
        let s = b.shape(motion).to_vec();
        match s.as_slice() {
            &[n, c, t, v, 1] if c == self.channels && v == self.nodes && t > 0 && n > 0 => {
                let x = b.reshape(&b.to_f32(motion)?, &[n, c, t, v])?;
                b.channel_affine(&x, &self.centre, &self.scale, &self.shift, Activation::None)
            }
            _ => Err(Error::shape(
                "data_bn",
                format!(
                    "motion of shape (N, {}, T, {}, 1) with N, T >= 1 (one person per sample)",
                    self.channels, self.nodes
                ),
                format!("{s:?}"),
            )),
        }
    }
}

/// One encoder unit: `relu(tcn(gcn(x)) + residual(x))`.
#[derive(Clone, Debug)]
pub struct EncoderUnit<B: Backend> {
    pub name: String,
    /// Tap names of the unit's graph conv and multi-scale temporal block (made at load).
    gcn_tap: String,
    tcn_tap: String,
    gcn: GraphConv<B>,
    tcn: TemporalBlock<B>,
    residual: Residual<B>,
}

impl<B: Backend> EncoderUnit<B> {
    /// Loads unit `name` (e.g. `l5` or `encoder.l5`) of the given kind.
    pub fn load(
        r: &mut WeightReader,
        b: &B,
        kind: ModelKind,
        name: &str,
        graph: &HostTensor,
        stride: usize,
        has_residual: bool,
    ) -> Result<Option<Self>> {
        let gcn_prefix = format!("{name}.gcn1");
        let gcn = match kind {
            ModelKind::Pgcn => {
                AttentionGcn::load(r, b, &gcn_prefix, graph)?.map(GraphConv::Attention)
            }
            ModelKind::Tfgcn | ModelKind::Mmgcn => {
                CtrGcn::load(r, b, &gcn_prefix, graph)?.map(GraphConv::Ctr)
            }
        };
        let Some(gcn) = gcn else {
            r.skip_prefix(name);
            return Ok(None);
        };
        let (cin, cout) = gcn.widths();
        let tcn_prefix = format!("{name}.tcn1");
        let tcn = match kind {
            ModelKind::Pgcn => {
                TemporalConvUnit::load(r, b, &tcn_prefix, cout, stride)?.map(TemporalBlock::Single)
            }
            _ => MultiScaleTemporal::load(r, b, &tcn_prefix, cout, stride)?
                .map(TemporalBlock::MultiScale),
        };
        let Some(tcn) = tcn else {
            r.skip_prefix(name);
            return Ok(None);
        };
        let residual = if !has_residual {
            Residual::None
        } else if cin == cout && stride == 1 {
            Residual::Identity
        } else {
            let p = Pointwise {
                t_stride: stride,
                act: Activation::None,
            };
            let host = match kind {
                // unit_tcn with kernel 1: conv with bias, then BatchNorm.
                ModelKind::Pgcn => pointwise_spec(
                    &format!("{name}.residual.conv"),
                    true,
                    Some(&format!("{name}.residual.bn")),
                    cout,
                    cin,
                )
                .read(r),
                // A plain 1x1 conv with bias.
                _ => pointwise_spec(&format!("{name}.residual"), true, None, cout, cin).read(r),
            };
            Residual::Conv(Conv::pointwise(b, &host, p)?)
        };
        Ok(Some(Self {
            name: name.to_string(),
            gcn_tap: format!("{name}.gcn1"),
            tcn_tap: format!("{name}.tcn1"),
            gcn,
            tcn,
            residual,
        }))
    }

    pub fn widths(&self) -> (usize, usize) {
        self.gcn.widths()
    }

    /// x (N, Cin, T, V) -> (N, Cout, ceil(T / stride), V). Taps get `{name}.gcn1` (and, for
    /// the multi-scale units, `{name}.tcn1` before the residual): finer than the stored
    /// activations, for the debug mode.
    pub fn forward(&self, b: &B, x: &B::Tensor, taps: &mut Taps<B::Tensor>) -> Result<B::Tensor> {
        let g = self.gcn.forward(b, x)?;
        taps.record(&self.gcn_tap, &g);
        let residual = self.residual.forward(b, x)?;
        match &self.tcn {
            TemporalBlock::Single(t) => t.forward(b, &g, residual.as_ref()),
            // The debug mode's tap before the residual keeps the tail apart; otherwise the
            // residual and ReLU are fused into the branches' concatenation.
            TemporalBlock::MultiScale(t) if taps.wants(&self.tcn_tap) => {
                let y = t.forward(b, &g, None, Activation::None)?;
                taps.record(&self.tcn_tap, &y);
                match residual {
                    Some(res) => b.add(&y, &res, Activation::Relu),
                    None => b.unary(&y, Unary::Relu),
                }
            }
            TemporalBlock::MultiScale(t) => t.forward(b, &g, residual.as_ref(), Activation::Relu),
        }
    }
}

/// The outputs the decoders read: after units 4, 7 and 10.
#[derive(Clone, Debug)]
pub struct EncoderOutputs<T> {
    pub c1: T,
    pub c2: T,
    pub c3: T,
}

/// Ten encoder units.
#[derive(Clone, Debug)]
pub struct Encoder<B: Backend> {
    pub units: Vec<EncoderUnit<B>>,
}

impl<B: Backend> Encoder<B> {
    /// The last unit's output channels (what `c3` carries).
    pub fn out_channels(&self) -> usize {
        self.units.last().map_or(0, |u| u.widths().1)
    }

    /// Loads units `{prefix}l1` .. `{prefix}l10`; `None` when some unit could not be built
    /// (its problems are recorded in `r`).
    pub fn load(
        r: &mut WeightReader,
        b: &B,
        kind: ModelKind,
        prefix: &str,
        graph: &HostTensor,
    ) -> Result<Option<Self>> {
        let mut units = Vec::with_capacity(10);
        let mut complete = true;
        for (i, &stride) in UNIT_STRIDES.iter().enumerate() {
            let name = format!("{prefix}l{}", i + 1);
            match EncoderUnit::load(r, b, kind, &name, graph, stride, i > 0)? {
                Some(u) => units.push(u),
                None => complete = false,
            }
        }
        Ok(complete.then_some(Self { units }))
    }

    /// x (N, C, T, V) after data_bn -> the outputs of units 4, 7 and 10; every unit's output
    /// is offered to `taps` under the unit's name.
    pub fn forward(
        &self,
        b: &B,
        x: &B::Tensor,
        taps: &mut Taps<B::Tensor>,
    ) -> Result<EncoderOutputs<B::Tensor>> {
        let mut h = b.to_storage(x)?;
        let mut kept = Vec::with_capacity(3);
        for (i, unit) in self.units.iter().enumerate() {
            h = unit.forward(b, &h, taps)?;
            taps.record(&unit.name, &h);
            if matches!(i, 3 | 6 | 9) {
                kept.push(h.clone());
            }
        }
        let mut kept = kept.into_iter();
        match (kept.next(), kept.next(), kept.next()) {
            (Some(c1), Some(c2), Some(c3)) => Ok(EncoderOutputs { c1, c2, c3 }),
            _ => Err(Error::Invalid {
                what: "encoder".into(),
                message: format!("needs ten units, has {}", self.units.len()),
            }),
        }
    }
}
