//! PGCN (`Model` of `model/pgcn.py`): data_bn -> encoder -> joint pyramid upsampling of the
//! taps after units 4, 7, 10 (`unit_jpu`) -> pyramid-pooling head (`unit_PSPHead`).

use super::decoder::some;
use super::layers::{Conv, ConvSpec, conv_dims, pointwise_spec};
use super::{ModelKind, MotionEncoder, Taps};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::graph::Graph;
use crate::ops::Activation;
use crate::ops::conv::{NodeConv, Pointwise, Temporal};
use crate::ops::resize::Resize;
use crate::weights::{WeightFile, WeightReader};

/// Bins of PGCN's pyramid pooling.
pub const PGCN_BINS: [usize; 4] = [1, 2, 3, 6];

/// A 3x1 (or K x 1) conv without bias, BatchNorm `{bn}`, ReLU: `{conv}.weight` (Cout, Cin/g, K, 1).
fn temporal_bn<B: Backend>(
    r: &mut WeightReader,
    b: &B,
    conv: &str,
    bn: &str,
    groups: usize,
) -> Result<Option<Conv<B>>> {
    let d = some!(conv_dims(r, conv));
    let k = d.get(2).copied().unwrap_or(1);
    let host = ConvSpec {
        conv,
        bias: false,
        bn: Some(bn),
        shape: [d[0], d[1], k],
        kernel: [k, 1],
    }
    .read(r);
    let p = Temporal {
        padding: (k - 1) / 2,
        groups,
        act: Activation::Relu,
        ..Default::default()
    };
    Ok(Some(Conv::temporal(b, &host, p)?))
}

/// A (K x V) conv over all nodes: weight and folded bias on the backend.
#[derive(Clone, Debug)]
struct NodeConvLayer<B: Backend> {
    w: B::Tensor,
    bias: Option<B::Tensor>,
    p: NodeConv,
}

impl<B: Backend> NodeConvLayer<B> {
    fn load(
        r: &mut WeightReader,
        b: &B,
        conv: &str,
        bias: bool,
        bn: Option<&str>,
        act: Activation,
    ) -> Result<Option<Self>> {
        let d = some!(conv_dims(r, conv));
        let (cout, cin, k, kv) = (
            d[0],
            d[1],
            d.get(2).copied().unwrap_or(1),
            d.get(3).copied().unwrap_or(1),
        );
        let host = ConvSpec {
            conv,
            bias,
            bn,
            shape: [cout, cin, k * kv],
            kernel: [k, kv],
        }
        .read(r);
        Ok(Some(Self {
            w: b.upload(&host.w.reshape([cout, cin, k, kv]).expect("same size"))?,
            bias: host.bias.as_ref().map(|h| b.upload(h)).transpose()?,
            p: NodeConv {
                padding: (k - 1) / 2,
                act,
                ..Default::default()
            },
        }))
    }

    fn forward(&self, b: &B, x: &B::Tensor) -> Result<B::Tensor> {
        b.node_conv(x, &self.w, self.bias.as_ref(), self.p)
    }
}

/// `unit_jpu`: 3x1 convs of the three taps, nearest upsampling to the first tap's length,
/// concat, four separable (depthwise 3x1 + BN + 1x1) branches, concat.
#[derive(Clone, Debug)]
pub struct JointPyramid<B: Backend> {
    convs: Vec<Conv<B>>,
    branches: Vec<(Conv<B>, Conv<B>)>,
}

impl<B: Backend> JointPyramid<B> {
    pub fn load(r: &mut WeightReader, b: &B, p: &str) -> Result<Option<Self>> {
        let mut convs = Vec::with_capacity(3);
        for i in 1..=3 {
            convs.push(some!(temporal_bn(
                r,
                b,
                &format!("{p}.conv{i}.0"),
                &format!("{p}.conv{i}.1"),
                1
            )?));
        }
        let mut branches = Vec::with_capacity(4);
        for i in 1..=4 {
            let q = format!("{p}.dilation{i}");
            let d = some!(conv_dims(r, &format!("{q}.0.conv1")));
            let depthwise = some!(temporal_bn(
                r,
                b,
                &format!("{q}.0.conv1"),
                &format!("{q}.0.bn"),
                d[0]
            )?);
            // SeparableConv2d's BN has no ReLU after it: take the depthwise one off.
            let depthwise = depthwise.with_act(Activation::None);
            let pd = some!(conv_dims(r, &format!("{q}.0.pointwise")));
            let host = pointwise_spec(
                &format!("{q}.0.pointwise"),
                false,
                Some(&format!("{q}.1")),
                pd[0],
                pd[1],
            )
            .read(r);
            let pointwise = Conv::pointwise(
                b,
                &host,
                Pointwise {
                    act: Activation::Relu,
                    ..Default::default()
                },
            )?;
            branches.push((depthwise, pointwise));
        }
        Ok(Some(Self { convs, branches }))
    }

    pub fn forward(
        &self,
        b: &B,
        c1: &B::Tensor,
        c2: &B::Tensor,
        c3: &B::Tensor,
    ) -> Result<B::Tensor> {
        let f1 = self.convs[0].forward(b, c1, None)?;
        let (t, v) = (b.shape(&f1)[2], b.shape(&f1)[3]);
        let f2 = b.resize(&self.convs[1].forward(b, c2, None)?, t, v, Resize::Nearest)?;
        let f3 = b.resize(&self.convs[2].forward(b, c3, None)?, t, v, Resize::Nearest)?;
        let feat = b.concat_channels(&[&f3, &f2, &f1])?;
        let mut outs = Vec::with_capacity(self.branches.len());
        for (dw, pw) in &self.branches {
            outs.push(pw.forward(b, &dw.forward(b, &feat, None)?, None)?);
        }
        let refs: Vec<&B::Tensor> = outs.iter().collect();
        b.concat_channels(&refs)
    }
}

/// `unit_PSPHead`: pyramid pooling with (1 x V) branch convs and nearest upsampling, a 3x1
/// conv (BN, ReLU), and a (1 x V) conv to the classes.
#[derive(Clone, Debug)]
pub struct PspHead<B: Backend> {
    branches: Vec<NodeConvLayer<B>>,
    fuse: Conv<B>,
    out: NodeConvLayer<B>,
    pub classes: usize,
}

impl<B: Backend> PspHead<B> {
    pub fn load(r: &mut WeightReader, b: &B, p: &str) -> Result<Option<Self>> {
        let mut branches = Vec::with_capacity(PGCN_BINS.len());
        for i in 1..=PGCN_BINS.len() {
            let q = format!("{p}.convpsp.0.conv{i}");
            branches.push(some!(NodeConvLayer::load(
                r,
                b,
                &format!("{q}.0"),
                false,
                Some(&format!("{q}.1")),
                Activation::Relu
            )?));
        }
        let fuse = some!(temporal_bn(
            r,
            b,
            &format!("{p}.convpsp.1"),
            &format!("{p}.convpsp.2"),
            1
        )?);
        let d = some!(conv_dims(r, &format!("{p}.convpsp.4")));
        let out = some!(NodeConvLayer::load(
            r,
            b,
            &format!("{p}.convpsp.4"),
            true,
            None,
            Activation::None
        )?);
        Ok(Some(Self {
            branches,
            fuse,
            out,
            classes: d[0],
        }))
    }

    /// x (N, C, T, V) -> (N, classes, T, 1).
    pub fn forward(&self, b: &B, x: &B::Tensor, taps: &mut Taps<B::Tensor>) -> Result<B::Tensor> {
        let (t, v) = (b.shape(x)[2], b.shape(x)[3]);
        let mut parts = vec![x.clone()];
        for (i, (&bins, conv)) in PGCN_BINS.iter().zip(&self.branches).enumerate() {
            let f = conv.forward(b, &b.adaptive_avg_pool(x, bins, v)?)?;
            taps.record(&format!("head.convpsp.0.conv{}", i + 1), &f);
            parts.push(b.resize(&f, t, v, Resize::Nearest)?);
        }
        let refs: Vec<&B::Tensor> = parts.iter().collect();
        let h = self.fuse.forward(b, &b.concat_channels(&refs)?, None)?;
        taps.record("head.convpsp.3", &h);
        let y = self.out.forward(b, &h)?;
        taps.record("head", &y);
        Ok(y)
    }
}

#[derive(Clone, Debug)]
pub struct Pgcn<B: Backend> {
    pub motion: MotionEncoder<B>,
    pub jpu: JointPyramid<B>,
    pub head: PspHead<B>,
}

impl<B: Backend> Pgcn<B> {
    /// Loads every name of a PGCN checkpoint (all problems listed together).
    pub fn load(file: &WeightFile, b: &B, graph: &Graph) -> Result<Self> {
        let kind = ModelKind::recognise(file)?;
        if kind != ModelKind::Pgcn {
            return Err(Error::Invalid {
                what: file.origin().to_string(),
                message: format!("holds a {kind} checkpoint, not PGCN"),
            });
        }
        let mut r = WeightReader::new(file);
        let motion = MotionEncoder::read(&mut r, b, kind, graph)?;
        let jpu = JointPyramid::load(&mut r, b, "jpu")?;
        let head = PspHead::load(&mut r, b, "head")?;
        r.finish()?;
        match (motion, jpu, head) {
            (Some(motion), Some(jpu), Some(head)) => Ok(Self { motion, jpu, head }),
            _ => Err(Error::Invalid {
                what: file.origin().to_string(),
                message: "the model could not be built".into(),
            }),
        }
    }

    /// motion (N, 3, T, V, 1) -> logits (N, classes, T).
    pub fn forward(
        &self,
        b: &B,
        motion: &B::Tensor,
        taps: &mut Taps<B::Tensor>,
    ) -> Result<B::Tensor> {
        let s = b.shape(motion).to_vec();
        let out = self.motion.forward(b, motion, taps)?;
        let feat = self.jpu.forward(b, &out.c1, &out.c2, &out.c3)?;
        taps.record("jpu", &feat);
        let y = self.head.forward(b, &feat, taps)?;
        b.reshape(&y, &[s[0], self.head.classes, s[2]])
    }
}
