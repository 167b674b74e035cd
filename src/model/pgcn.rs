//! PGCN (`Model` of `model/pgcn.py`): data_bn -> encoder -> joint pyramid upsampling of the
//! taps after units 4, 7, 10 (`unit_jpu`) -> pyramid-pooling head (`unit_PSPHead`).

use super::layers::{Conv, conv_dims, load_stored, some, stored_conv};
use super::{ModelKind, MotionEncoder, Taps, built, reader_for};
use crate::backend::Backend;
use crate::error::Result;
use crate::io::safetensors::{WeightFile, WeightReader};
use crate::layout::Layout;
use crate::ops::Activation;
use crate::ops::resize::Resize;

/// Bins of PGCN's pyramid pooling.
pub const PGCN_BINS: [usize; 4] = [1, 2, 3, 6];

/// A K x 1 conv without bias, BatchNorm `{bn}`, ReLU: `{conv}.weight` (Cout, Cin/g, K, 1).
fn temporal_bn<B: Backend>(
    r: &mut WeightReader,
    b: &B,
    conv: &str,
    bn: &str,
    groups: usize,
) -> Result<Option<Conv<B>>> {
    load_stored(r, b, (conv, false, Some(bn)), groups, Activation::Relu)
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
            let [channels, ..] = some!(conv_dims(r, &format!("{q}.0.conv1")));
            let depthwise = temporal_bn(
                r,
                b,
                &format!("{q}.0.conv1"),
                &format!("{q}.0.bn"),
                channels,
            )?;
            // SeparableConv2d's BN has no ReLU after it: take the depthwise one off.
            let depthwise = some!(depthwise).with_act(Activation::None);
            let pointwise = some!(temporal_bn(
                r,
                b,
                &format!("{q}.0.pointwise"),
                &format!("{q}.1"),
                1
            )?);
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
/// conv (BN, ReLU) of [x, branches], and a (1 x V) conv to the classes.
///
/// The branches are constant along V once upsampled, so the 3x1 conv's share of them is the
/// same for every node: it is computed on (T, 1) and broadcast, `fuse_branches`, and added to
/// `fuse_x`, the conv of x alone. That is the authors' conv split by input channel, and half
/// its work (and no concat of x).
#[derive(Clone, Debug)]
pub struct PspHead<B: Backend> {
    branches: Vec<Conv<B>>,
    fuse_x: Conv<B>,
    fuse_branches: Conv<B>,
    out: Conv<B>,
    pub classes: usize,
}

impl<B: Backend> PspHead<B> {
    pub fn load(r: &mut WeightReader, b: &B, p: &str) -> Result<Option<Self>> {
        let mut branches = Vec::with_capacity(PGCN_BINS.len());
        for i in 1..=PGCN_BINS.len() {
            let q = format!("{p}.convpsp.0.conv{i}");
            let (conv, bn) = (format!("{q}.0"), format!("{q}.1"));
            branches.push(some!(load_stored(
                r,
                b,
                (&conv, false, Some(&bn)),
                1,
                Activation::Relu
            )?));
        }
        // Both read before either is unwrapped, so a bad fuse conv leaves no cascade.
        let fuse = Self::load_fuse(r, b, p, &branches)?;
        let out = load_stored(
            r,
            b,
            (&format!("{p}.convpsp.4"), true, None),
            1,
            Activation::None,
        )?;
        let ((fuse_x, fuse_branches), out) = (some!(fuse), some!(out));
        Ok(Some(Self {
            classes: out.widths().1,
            branches,
            fuse_x,
            fuse_branches,
            out,
        }))
    }

    /// `{p}.convpsp.1` (Cout, C + sum of the branches' outputs, 3, 1) with BatchNorm
    /// `{p}.convpsp.2`, split into the conv of x (bias, ReLU) and that of the branches.
    fn load_fuse(
        r: &mut WeightReader,
        b: &B,
        p: &str,
        branches: &[Conv<B>],
    ) -> Result<Option<(Conv<B>, Conv<B>)>> {
        let name = format!("{p}.convpsp.1");
        let (host, [cout, cin, k, kv]) = some!(stored_conv(
            r,
            &name,
            false,
            Some(&format!("{p}.convpsp.2"))
        ));
        let x_width = branches[0].widths().0;
        let want = x_width + branches.iter().map(|c| c.widths().1).sum::<usize>();
        if cin != want || kv != 1 {
            let found = [cout, cin, k, kv];
            r.invalid(
                &format!("{name}.weight"),
                format!("expected (Cout, {want}, K, 1) (x and the branches), found {found:?}"),
            );
            return Ok(None);
        }
        let (of_x, of_branches) = host.split_inputs(x_width);
        let conv = |h, c, act| Conv::from_stored(b, h, [cout, c, k, 1], 1, act);
        Ok(Some((
            conv(&of_x, x_width, Activation::Relu)?,
            conv(&of_branches, cin - x_width, Activation::None)?,
        )))
    }

    /// x (N, C, T, V) -> (N, classes, T, 1).
    pub fn forward(&self, b: &B, x: &B::Tensor, taps: &mut Taps<B::Tensor>) -> Result<B::Tensor> {
        let (t, v) = (b.shape(x)[2], b.shape(x)[3]);
        let mut parts = Vec::with_capacity(self.branches.len());
        for (i, (&bins, conv)) in PGCN_BINS.iter().zip(&self.branches).enumerate() {
            let f = conv.forward(b, &b.adaptive_avg_pool(x, bins, v)?, None)?;
            taps.record(&format!("head.convpsp.0.conv{}", i + 1), &f);
            parts.push(b.resize(&f, t, 1, Resize::Nearest)?);
        }
        let refs: Vec<&B::Tensor> = parts.iter().collect();
        let of_branches = self
            .fuse_branches
            .forward(b, &b.concat_channels(&refs)?, None)?;
        let of_branches = b.resize(&of_branches, t, v, Resize::Nearest)?;
        let h = self.fuse_x.forward(b, x, Some(&of_branches))?;
        taps.record("head.convpsp.3", &h);
        let y = self.out.forward(b, &h, None)?;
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
    pub fn load(file: &WeightFile, b: &B, layout: &Layout) -> Result<Self> {
        let mut r = reader_for(file, ModelKind::Pgcn)?;
        let motion = MotionEncoder::read(&mut r, b, ModelKind::Pgcn, layout)?;
        let jpu = JointPyramid::load(&mut r, b, "jpu")?;
        let head = PspHead::load(&mut r, b, "head")?;
        r.finish()?;
        let parts = motion.zip(jpu).zip(head);
        built(
            file,
            parts.map(|((motion, jpu), head)| Self { motion, jpu, head }),
        )
    }

    /// motion (N, C, T, V, 1) -> logits (N, classes, T).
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
