//! The pieces every block is made of: a conv with its BatchNorm folded in (read from the
//! authors' names), a residual path, and host-side helpers that stack several convs into one.

use mmgcn_reference::HostTensor;

use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::io::safetensors::WeightReader;
use crate::ops::Activation;
use crate::ops::conv::{ConvWeights, NodeConv, Pointwise, Temporal};
use crate::ops::normalization::{batch_norm_affine, batch_norm_centred, fold_batch_norm};
use crate::ops::volume::Conv3d;

/// Unwraps an `Option` inside a loader returning `Result<Option<_>>`: `None` means a name
/// the block needs is missing (already recorded in the reader).
macro_rules! some {
    ($e:expr) => {
        match $e {
            Some(v) => v,
            None => return Ok(None),
        }
    };
}
pub(crate) use some;

/// A conv's weights on the host before upload: w (Cout, Cin/groups, K), bias (Cout), in f64
/// (the stored values exactly, then whatever folding the block does, unrounded).
#[derive(Clone, Debug)]
pub struct HostConv {
    pub w: HostTensor<f64>,
    pub bias: Option<HostTensor<f64>>,
}

impl HostConv {
    pub fn cout(&self) -> usize {
        self.w.shape()[0]
    }

    /// Several convs over the same input as one: outputs stacked in order (biases absent in
    /// some become zeros).
    pub fn stack(parts: &[HostConv]) -> HostConv {
        let inner = &parts[0].w.shape()[1..];
        let cout: usize = parts.iter().map(HostConv::cout).sum();
        let mut w = Vec::with_capacity(cout * inner.iter().product::<usize>());
        let mut b = Vec::with_capacity(cout);
        for p in parts {
            assert_eq!(&p.w.shape()[1..], inner, "stacked convs share their input");
            w.extend_from_slice(p.w.data());
            match &p.bias {
                Some(bias) => b.extend_from_slice(bias.data()),
                None => b.extend(std::iter::repeat_n(0.0, p.cout())),
            }
        }
        let any_bias = parts.iter().any(|p| p.bias.is_some());
        let mut shape = vec![cout];
        shape.extend_from_slice(inner);
        HostConv {
            w: HostTensor::new(shape, w),
            bias: any_bias.then(|| HostTensor::new([cout], b)),
        }
    }

    /// Folds the BatchNorm under `prefix` (read from `r`) into this conv. A BatchNorm the
    /// reader found invalid is already recorded; the conv is then returned unfolded.
    pub fn fold_bn(self, r: &mut WeightReader, prefix: &str) -> HostConv {
        let bn = r.batch_norm(prefix, self.cout());
        match fold_batch_norm(&self.w, self.bias.as_ref(), &bn) {
            Ok((w, b)) => HostConv { w, bias: Some(b) },
            Err(_) => self,
        }
    }

    /// The conv split by input channel at `at`, w (Cout, Cin, K) into (Cout, at, K) and
    /// (Cout, Cin - at, K), so that conv(concat(a, b)) = first(a) + second(b); the bias stays
    /// with the first.
    pub fn split_inputs(&self, at: usize) -> (HostConv, HostConv) {
        let s = self.w.shape();
        let (cout, cin, k) = (s[0], s[1], s[2]);
        assert!(at <= cin, "split at input channel {at} of {cin}");
        let part = |lo: usize, hi: usize| {
            let w = (0..cout).flat_map(|o| &self.w.data()[(o * cin + lo) * k..(o * cin + hi) * k]);
            HostTensor::new([cout, hi - lo, k], w.copied().collect())
        };
        (
            HostConv {
                w: part(0, at),
                bias: self.bias.clone(),
            },
            HostConv {
                w: part(at, cin),
                bias: None,
            },
        )
    }

    /// Multiplies output channel o (weights and bias) by `s[o]`.
    pub fn scaled(&self, s: &[f64]) -> HostConv {
        let per = self.w.numel() / self.cout();
        HostConv {
            w: HostTensor::from_fn(self.w.shape().to_vec(), |i| self.w.data()[i] * s[i / per]),
            bias: self
                .bias
                .as_ref()
                .map(|b| HostTensor::from_fn([self.cout()], |o| b.data()[o] * s[o])),
        }
    }
}

/// What a conv reads from a checkpoint: `{conv}.weight` (Cout, Cin/groups, K, 1), optionally
/// `{conv}.bias`, optionally a BatchNorm under `{bn}` folded in.
pub struct ConvSpec<'a> {
    pub conv: &'a str,
    pub bias: bool,
    pub bn: Option<&'a str>,
    /// (Cout, Cin/groups, K)
    pub shape: [usize; 3],
    /// The stored weight's trailing dims: (K, 1) for K x 1 convs, (1, V) for the (1 x V) ones.
    pub kernel: [usize; 2],
}

impl ConvSpec<'_> {
    /// Reads and folds; problems are recorded in `r`.
    pub fn read(&self, r: &mut WeightReader) -> HostConv {
        let [cout, cin, k] = self.shape;
        let w = r.tensor_as(
            &format!("{}.weight", self.conv),
            &[cout, cin, self.kernel[0], self.kernel[1]],
            &[cout, cin, k],
        );
        let bias = self
            .bias
            .then(|| r.tensor(&format!("{}.bias", self.conv), &[cout]));
        let conv = HostConv { w, bias };
        match self.bn {
            Some(bn) => conv.fold_bn(r, bn),
            None => conv,
        }
    }
}

/// The `(scale, shift)` of the BatchNorm under `prefix`, in f64 (identity when the reader
/// found it invalid: that is recorded and loading fails at the end).
pub fn bn_affine(r: &mut WeightReader, prefix: &str, channels: usize) -> (Vec<f64>, Vec<f64>) {
    let bn = r.batch_norm(prefix, channels);
    batch_norm_affine(&bn).unwrap_or_else(|_| (vec![1.0; channels], vec![0.0; channels]))
}

/// The `(centre, scale, shift)` of the BatchNorm under `prefix` for a raw input
/// ([`batch_norm_centred`]; identity when the reader found it invalid, as [`bn_affine`]).
pub fn bn_centred(r: &mut WeightReader, prefix: &str, channels: usize) -> [Vec<f64>; 3] {
    let bn = r.batch_norm(prefix, channels);
    batch_norm_centred(&bn).unwrap_or_else(|_| {
        [
            vec![0.0; channels],
            vec![1.0; channels],
            vec![0.0; channels],
        ]
    })
}

/// A 1x1 conv spec: `{conv}.weight` (Cout, Cin, 1, 1).
pub fn pointwise_spec<'a>(
    conv: &'a str,
    bias: bool,
    bn: Option<&'a str>,
    cout: usize,
    cin: usize,
) -> ConvSpec<'a> {
    ConvSpec {
        conv,
        bias,
        bn,
        shape: [cout, cin, 1],
        kernel: [1, 1],
    }
}

/// What a [`Conv`] computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvKind {
    Pointwise(Pointwise),
    Temporal(Temporal),
    /// K x V over all nodes, collapsing V (no residual).
    Nodes(NodeConv),
    /// KD x KH x KW over (N, C, D, H, W) (no residual).
    Volume(Conv3d),
}

/// A conv on a backend: weights resident, settings fixed at load. A clone shares the
/// weights.
#[derive(Debug)]
pub struct Conv<B: Backend> {
    w: B::Tensor,
    bias: Option<B::Tensor>,
    kind: ConvKind,
    /// (input channels, output channels).
    widths: (usize, usize),
}

// By hand: the derive would ask `B: Clone`, and only the tensors need it.
impl<B: Backend> Clone for Conv<B> {
    fn clone(&self) -> Self {
        Self {
            w: self.w.clone(),
            bias: self.bias.clone(),
            kind: self.kind,
            widths: self.widths,
        }
    }
}

impl<B: Backend> Conv<B> {
    pub fn pointwise(b: &B, host: &HostConv, p: Pointwise) -> Result<Self> {
        let s = host.w.shape();
        let w = host
            .w
            .clone()
            .reshape([s[0], s[1] * s[2]])
            .expect("same size");
        Self::new(b, &w, host, ConvKind::Pointwise(p), (s[1] * s[2], s[0]))
    }

    pub fn temporal(b: &B, host: &HostConv, p: Temporal) -> Result<Self> {
        let s = host.w.shape();
        Self::new(
            b,
            &host.w,
            host,
            ConvKind::Temporal(p),
            (s[1] * p.groups, s[0]),
        )
    }

    /// A 3D conv: `host.w` (Cout, Cin, KD, KH, KW).
    pub fn volume(b: &B, host: &HostConv, p: Conv3d) -> Result<Self> {
        let s = host.w.shape();
        Self::new(b, &host.w, host, ConvKind::Volume(p), (s[1], s[0]))
    }

    /// A conv as stored, (Cout, Cin/groups, K, Kv), zero padded by (K-1)/2 along T: a 1x1
    /// conv, a K x 1 conv when Kv = 1, else a K x Kv conv that collapses the Kv nodes. `host.w` is
    /// (Cout, Cin/groups, K*Kv).
    pub fn from_stored(
        b: &B,
        host: &HostConv,
        [cout, cin, k, kv]: [usize; 4],
        groups: usize,
        act: Activation,
    ) -> Result<Self> {
        let padding = (k - 1) / 2;
        if k == 1 && kv == 1 && groups == 1 {
            return Self::pointwise(
                b,
                host,
                Pointwise {
                    act,
                    ..Default::default()
                },
            );
        }
        if kv == 1 {
            let p = Temporal {
                padding,
                groups,
                act,
                ..Default::default()
            };
            return Self::temporal(b, host, p);
        }
        let w = host
            .w
            .clone()
            .reshape([cout, cin, k, kv])
            .expect("same size");
        let p = NodeConv {
            padding,
            groups,
            act,
            ..Default::default()
        };
        Self::new(b, &w, host, ConvKind::Nodes(p), (cin * groups, cout))
    }

    fn new(
        b: &B,
        w: &HostTensor<f64>,
        host: &HostConv,
        kind: ConvKind,
        widths: (usize, usize),
    ) -> Result<Self> {
        // Weights stay f32 whatever the executor stores (`ops::weight_f32` says why).
        let w = match kind {
            ConvKind::Volume(_) => b.upload_conv_weights(w, ConvWeights::Volume)?,
            ConvKind::Pointwise(_) => b.upload_conv_weights(w, ConvWeights::Pointwise)?,
            _ => b.upload_f32(w)?,
        };
        Ok(Self {
            w,
            bias: host.bias.as_ref().map(|h| b.upload_f32(h)).transpose()?,
            kind,
            widths,
        })
    }

    /// (input channels, output channels).
    pub fn widths(&self) -> (usize, usize) {
        self.widths
    }

    /// The conv, with an optional residual added before its activation.
    pub fn forward(&self, b: &B, x: &B::Tensor, residual: Option<&B::Tensor>) -> Result<B::Tensor> {
        match self.kind {
            ConvKind::Pointwise(p) => b.pointwise_conv(x, &self.w, self.bias.as_ref(), residual, p),
            ConvKind::Temporal(p) => b.temporal_conv(x, &self.w, self.bias.as_ref(), residual, p),
            ConvKind::Nodes(p) => match residual {
                None => b.node_conv(x, &self.w, self.bias.as_ref(), p),
                Some(_) => Err(Error::param("node_conv", "takes no residual")),
            },
            ConvKind::Volume(p) => match residual {
                None => b.conv3d(x, &self.w, self.bias.as_ref(), p),
                Some(_) => Err(Error::param("conv3d", "takes no residual")),
            },
        }
    }

    /// The same conv with another activation.
    pub fn with_act(mut self, act: Activation) -> Self {
        match &mut self.kind {
            ConvKind::Pointwise(p) => p.act = act,
            ConvKind::Temporal(p) => p.act = act,
            ConvKind::Nodes(p) => p.act = act,
            ConvKind::Volume(p) => p.act = act,
        }
        self
    }
}

/// The skip path around a block.
#[derive(Clone, Debug)]
pub enum Residual<B: Backend> {
    None,
    Identity,
    Conv(Conv<B>),
}

impl<B: Backend> Residual<B> {
    /// The residual of x, or `None` when there is none.
    pub fn forward(&self, b: &B, x: &B::Tensor) -> Result<Option<B::Tensor>> {
        Ok(match self {
            Self::None => None,
            Self::Identity => Some(x.clone()),
            Self::Conv(c) => Some(c.forward(b, x, None)?),
        })
    }
}

/// The stored (Cout, Cin/groups, K, Kv) of `{prefix}.weight`, or `None` when it is missing
/// or not 4-D (both recorded in `r`).
pub fn conv_dims(r: &mut WeightReader, prefix: &str) -> Option<[usize; 4]> {
    let name = format!("{prefix}.weight");
    let shape = r.shape(&name, "a conv weight (Cout, Cin/groups, K, Kv)")?;
    match <[usize; 4]>::try_from(shape.as_slice()) {
        Ok(d) if !d.contains(&0) => Some(d),
        _ => {
            r.invalid(
                &name,
                format!("expected a conv weight (Cout, Cin/groups, K, Kv), found {shape:?}"),
            );
            None
        }
    }
}

/// A conv read at the shape it is stored in, `{conv}.weight` (Cout, Cin/g, K, Kv), with its
/// bias and BatchNorm when asked: the conv as (Cout, Cin/g, K*Kv) and the stored dims.
pub fn stored_conv(
    r: &mut WeightReader,
    conv: &str,
    bias: bool,
    bn: Option<&str>,
) -> Option<(HostConv, [usize; 4])> {
    let d = conv_dims(r, conv)?;
    let [cout, cin, k, kv] = d;
    let host = ConvSpec {
        conv,
        bias,
        bn,
        shape: [cout, cin, k * kv],
        kernel: [k, kv],
    }
    .read(r);
    Some((host, d))
}

/// [`stored_conv`] then [`Conv::from_stored`]: a conv of whatever kernel the checkpoint holds.
pub fn load_stored<B: Backend>(
    r: &mut WeightReader,
    b: &B,
    (conv, bias, bn): (&str, bool, Option<&str>),
    groups: usize,
    act: Activation,
) -> Result<Option<Conv<B>>> {
    let (host, dims) = some!(stored_conv(r, conv, bias, bn));
    Ok(Some(Conv::from_stored(b, &host, dims, groups, act)?))
}

/// The authors' `conv_unit` as a 1x1 conv: `{prefix}.conv.0` (bias when `bias`), BatchNorm
/// `{prefix}.conv.1`, then `act`. `None` when the weight is missing.
pub fn conv_unit<B: Backend>(
    r: &mut WeightReader,
    b: &B,
    prefix: &str,
    bias: bool,
    act: Activation,
) -> Result<Option<Conv<B>>> {
    let conv = format!("{prefix}.conv.0");
    let Some(d) = conv_dims(r, &conv) else {
        r.skip_prefix(prefix);
        return Ok(None);
    };
    let [cout, cin, ..] = d;
    let host = pointwise_spec(&conv, bias, Some(&format!("{prefix}.conv.1")), cout, cin).read(r);
    Ok(Some(Conv::pointwise(
        b,
        &host,
        Pointwise {
            act,
            ..Default::default()
        },
    )?))
}
