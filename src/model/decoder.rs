//! TFGCN's decoder (`Decoder` of `model/tfgcn.py`, reused by MMGCN): three stages of linear
//! bottlenecks, temporal pyramid pooling, a residual 1x1, and the feature fusion of the
//! encoder output with the upsampled global features.

use super::Taps;
use super::layers::{Conv, conv_dims, conv_unit, pointwise_spec, some};
use crate::backend::Backend;
use crate::error::Result;
use crate::io::safetensors::WeightReader;
use crate::ops::Activation;
use crate::ops::conv::Pointwise;
use crate::ops::elementwise::Unary;
use crate::ops::resize::Resize;

/// MobileNetV2's linear bottleneck: 1x1 expand (BN, ReLU), 1x1 (BN, ReLU), 1x1 project (bias,
/// BN), plus the input when widths agree. Names `{p}.block.0..2.conv.{0,1}`.
#[derive(Clone, Debug)]
pub struct LinearBottleneck<B: Backend> {
    expand: Conv<B>,
    mid: Conv<B>,
    project: Conv<B>,
    shortcut: bool,
}

impl<B: Backend> LinearBottleneck<B> {
    pub fn load(r: &mut WeightReader, b: &B, p: &str) -> Result<Option<Self>> {
        let expand = some!(conv_unit(
            r,
            b,
            &format!("{p}.block.0"),
            false,
            Activation::Relu
        )?);
        let mid = some!(conv_unit(
            r,
            b,
            &format!("{p}.block.1"),
            false,
            Activation::Relu
        )?);
        let project = some!(conv_unit(
            r,
            b,
            &format!("{p}.block.2"),
            true,
            Activation::None
        )?);
        Ok(Some(Self {
            shortcut: project.widths().1 == expand.widths().0,
            expand,
            mid,
            project,
        }))
    }

    pub fn forward(&self, b: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let h = self.expand.forward(b, x, None)?;
        let h = self.mid.forward(b, &h, None)?;
        self.project.forward(b, &h, self.shortcut.then_some(x))
    }
}

/// A stack of bottlenecks `{p}.0`, `{p}.1`, ... (as many as the checkpoint has).
pub fn load_stage<B: Backend>(
    r: &mut WeightReader,
    b: &B,
    p: &str,
) -> Result<Option<Vec<LinearBottleneck<B>>>> {
    let mut blocks = Vec::new();
    while r.contains(&format!("{p}.{}.block.0.conv.0.weight", blocks.len())) {
        blocks.push(some!(LinearBottleneck::load(
            r,
            b,
            &format!("{p}.{}", blocks.len())
        )?));
    }
    if blocks.is_empty() {
        r.shape(
            &format!("{p}.0.block.0.conv.0.weight"),
            "a bottleneck's first 1x1 conv",
        );
        return Ok(None);
    }
    Ok(Some(blocks))
}

/// Temporal pyramid pooling (`PyramidPooling` of tfgcn.py): average-pool to (b, nodes) for
/// each bin count b, 1x1 to in/4 (BN, ReLU), bilinear upsampling to the output size, concat
/// with the input (itself upsampled when the output length differs), 1x1 `out1` (BN, ReLU).
#[derive(Clone, Debug)]
pub struct PyramidPooling<B: Backend> {
    bins: Vec<usize>,
    branches: Vec<Conv<B>>,
    out: Conv<B>,
    /// The pools' width (`num_point`): `None` keeps the input's V (TFGCN's: the layout's nodes); MMGCN's
    /// refinement pools its image cells to 1.
    nodes: Option<usize>,
}

impl<B: Backend> PyramidPooling<B> {
    /// `{p}.conv1..4`, `{p}.out1`, with the bins of the model ({1, 2, 3, 5} in TFGCN / MMGCN).
    pub fn load(
        r: &mut WeightReader,
        b: &B,
        p: &str,
        bins: &[usize],
        nodes: Option<usize>,
    ) -> Result<Option<Self>> {
        // Stored in f32 whatever the executor stores (see `forward`).
        let b = &b.widened();
        let mut branches = Vec::with_capacity(bins.len());
        for i in 0..bins.len() {
            branches.push(some!(conv_unit(
                r,
                b,
                &format!("{p}.conv{}", i + 1),
                false,
                Activation::Relu
            )?));
        }
        let out = some!(conv_unit(
            r,
            b,
            &format!("{p}.out1"),
            false,
            Activation::Relu
        )?);
        Ok(Some(Self {
            bins: bins.to_vec(),
            branches,
            out,
            nodes,
        }))
    }

    /// x (N, C, t, v) -> (N, Cout, T, V) at `size` = (T, V) (default (t, v)).
    ///
    /// In f32 whatever the executor stores: each branch normalises averages over many
    /// positions by their own (small) spread, which multiplies the rounding of an f16 store
    /// several times over (measured on the TFGCN fixture: the f16 error grew 5x across it).
    pub fn forward(&self, b: &B, x: &B::Tensor, size: Option<(usize, usize)>) -> Result<B::Tensor> {
        let wide = b.widened();
        let y = self.forward_f32(&wide, &b.to_f32(x)?, size)?;
        b.to_storage(&y)
    }

    fn forward_f32(&self, b: &B, x: &B::Tensor, size: Option<(usize, usize)>) -> Result<B::Tensor> {
        let (t, v) = (b.shape(x)[2], b.shape(x)[3]);
        let (to, vo) = size.unwrap_or((t, v));
        // The authors upsample the input only when the length changes.
        let input = if to != t {
            b.resize(x, to, vo, Resize::BilinearAlignCorners)?
        } else {
            x.clone()
        };
        let mut parts = vec![input];
        for (&bins, conv) in self.bins.iter().zip(&self.branches) {
            let pooled = b.adaptive_avg_pool(x, bins, self.nodes.unwrap_or(v))?;
            let f = conv.forward(b, &pooled, None)?;
            parts.push(b.resize(&f, to, vo, Resize::BilinearAlignCorners)?);
        }
        let refs: Vec<&B::Tensor> = parts.iter().collect();
        self.out.forward(b, &b.concat_channels(&refs)?, None)
    }
}

/// `GlobalFeatureExtractor`: three bottleneck stages, pyramid pooling, + a 1x1 of the input.
#[derive(Clone, Debug)]
pub struct GlobalFeatureExtractor<B: Backend> {
    pub name: String,
    stages: Vec<Vec<LinearBottleneck<B>>>,
    ppm: PyramidPooling<B>,
    res: Conv<B>,
}

impl<B: Backend> GlobalFeatureExtractor<B> {
    /// `nodes`: the pyramid pools' width (see [`PyramidPooling`]).
    pub fn load(
        r: &mut WeightReader,
        b: &B,
        p: &str,
        bins: &[usize],
        nodes: Option<usize>,
    ) -> Result<Option<Self>> {
        let mut stages = Vec::with_capacity(3);
        for i in 1..=3 {
            stages.push(some!(load_stage(r, b, &format!("{p}.bottleneck{i}"))?));
        }
        let ppm = some!(PyramidPooling::load(
            r,
            b,
            &format!("{p}.ppm"),
            bins,
            nodes
        )?);
        let [cout, cin, ..] = some!(conv_dims(r, &format!("{p}.res")));
        let host = pointwise_spec(&format!("{p}.res"), true, None, cout, cin).read(r);
        Ok(Some(Self {
            name: p.to_string(),
            stages,
            ppm,
            res: Conv::pointwise(b, &host, Pointwise::default())?,
        }))
    }

    /// Channels of the input (those of the 1x1 residual).
    pub fn in_channels(&self) -> usize {
        self.res.widths().0
    }

    /// x (N, C, t, v) -> (N, Cout, T, V) at `size` (default (t, v)). The 1x1 residual of the
    /// input is upsampled to the output when it is shorter, as the authors do.
    pub fn forward(
        &self,
        b: &B,
        x: &B::Tensor,
        size: Option<(usize, usize)>,
        taps: &mut Taps<B::Tensor>,
    ) -> Result<B::Tensor> {
        let mut h = x.clone();
        for block in self.stages.iter().flatten() {
            h = block.forward(b, &h)?;
        }
        let y = self.ppm.forward(b, &h, size)?;
        taps.record(&format!("{}.ppm", self.name), &y);
        let (yt, yv) = (b.shape(&y)[2], b.shape(&y)[3]);
        let y = if b.shape(x)[2] < yt {
            let res = b.resize(
                &self.res.forward(b, x, None)?,
                yt,
                yv,
                Resize::BilinearAlignCorners,
            )?;
            b.add(&y, &res, Activation::None)?
        } else {
            // Same length: the residual add is fused into the 1x1.
            self.res.forward(b, x, Some(&y))?
        };
        taps.record(&self.name, &y);
        Ok(y)
    }
}

/// `FeatureFusionModule`: lower path upsample + 1x1 (BN, ReLU) + 1x1 (bias, BN); higher path
/// 1x1 (bias, BN) + upsample; summed, ReLU.
#[derive(Clone, Debug)]
pub struct FeatureFusion<B: Backend> {
    dwconv: Conv<B>,
    /// `dwconv` without its ReLU, for the conv-before-resize order.
    dwconv_linear: Conv<B>,
    lower: Conv<B>,
    higher: Conv<B>,
}

impl<B: Backend> FeatureFusion<B> {
    pub fn load(r: &mut WeightReader, b: &B, p: &str) -> Result<Option<Self>> {
        let dwconv = some!(conv_unit(
            r,
            b,
            &format!("{p}.dwconv"),
            false,
            Activation::Relu
        )?);
        Ok(Some(Self {
            dwconv_linear: dwconv.clone().with_act(Activation::None),
            dwconv,
            // The sum with the higher path and its ReLU are fused into this conv.
            lower: some!(conv_unit(
                r,
                b,
                &format!("{p}.conv_lower_res"),
                true,
                Activation::Relu
            )?),
            higher: some!(conv_unit(
                r,
                b,
                &format!("{p}.conv_higher_res"),
                true,
                Activation::None
            )?),
        }))
    }

    pub fn forward(
        &self,
        b: &B,
        higher: &B::Tensor,
        lower: &B::Tensor,
        (t, v): (usize, usize),
    ) -> Result<B::Tensor> {
        // A 1x1 conv (bias, folded BN) commutes with a bilinear resize (its weights sum to 1),
        // so it runs at whichever resolution has fewer positions; only the ReLU must follow
        // the resize. TFGCN upsamples (T / 4 -> T here), MMGCN also shrinks V to 1.
        let s = b.shape(lower);
        let l = if s[2] * s[3] < t * v {
            let d = self.dwconv_linear.forward(b, lower, None)?;
            let up = b.resize(&d, t, v, Resize::BilinearAlignCorners)?;
            b.unary(&up, Unary::Relu)?
        } else {
            let up = b.resize(lower, t, v, Resize::BilinearAlignCorners)?;
            self.dwconv.forward(b, &up, None)?
        };
        let h = self.higher.forward(b, higher, None)?;
        let h = b.resize(&h, t, v, Resize::BilinearAlignCorners)?;
        self.lower.forward(b, &l, Some(&h))
    }
}

/// TFGCN's `Decoder`: global features of the encoder output, fused back with it at (T, V).
#[derive(Clone, Debug)]
pub struct Decoder<B: Backend> {
    pub name: String,
    gfe: GlobalFeatureExtractor<B>,
    fusion: FeatureFusion<B>,
}

/// Bins of TFGCN's and MMGCN's temporal pyramid pooling.
pub const TFGCN_BINS: [usize; 4] = [1, 2, 3, 5];

impl<B: Backend> Decoder<B> {
    pub fn load(r: &mut WeightReader, b: &B, p: &str) -> Result<Option<Self>> {
        let gfe = GlobalFeatureExtractor::load(
            r,
            b,
            &format!("{p}.global_feature_extractor"),
            &TFGCN_BINS,
            None,
        )?;
        let fusion = FeatureFusion::load(r, b, &format!("{p}.feature_fusion"))?;
        let (gfe, fusion) = (some!(gfe), some!(fusion));
        Ok(Some(Self {
            name: p.to_string(),
            gfe,
            fusion,
        }))
    }

    /// c3 (N, Cenc, t, V) -> (N, Cout, T, V) at `size` = (T, V).
    pub fn forward(
        &self,
        b: &B,
        c3: &B::Tensor,
        size: (usize, usize),
        taps: &mut Taps<B::Tensor>,
    ) -> Result<B::Tensor> {
        // MMGCN's decoder ends at (T, 1): its fusion's V-collapsing resize averages the
        // nodes and its batch norms rescale that, which f16 stores amplify (measured: 2.7x
        // PyTorch's f16 error on the projected-encoding case). At V = 1 past the encoder,
        // f32 costs little. TFGCN's ends at (T, V), where the work is: it keeps the storage.
        if size.1 == 1 {
            let wide = b.widened();
            let c3 = b.to_f32(c3)?;
            let global = self.gfe.forward(&wide, &c3, None, taps)?;
            let y = self.fusion.forward(&wide, &c3, &global, size)?;
            taps.record(&self.name, &y);
            return b.to_storage(&y);
        }
        let global = self.gfe.forward(b, c3, None, taps)?;
        let y = self.fusion.forward(b, c3, &global, size)?;
        taps.record(&self.name, &y);
        Ok(y)
    }
}
