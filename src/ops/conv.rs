//! Convolutions over `(N, C, T, V)`: pointwise (1x1) and temporal (K x 1).

use super::{Activation, expect_shape, nctv};
use crate::error::{Error, Result};

/// A 1x1 convolution's settings: stride along T (the strided residual convs) and the
/// activation applied after bias and residual.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pointwise {
    pub t_stride: usize,
    pub act: Activation,
}

impl Default for Pointwise {
    fn default() -> Self {
        Self {
            t_stride: 1,
            act: Activation::None,
        }
    }
}

/// A K x 1 convolution's settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Temporal {
    pub stride: usize,
    pub dilation: usize,
    pub padding: usize,
    pub groups: usize,
    pub act: Activation,
}

impl Default for Temporal {
    fn default() -> Self {
        Self {
            stride: 1,
            dilation: 1,
            padding: 0,
            groups: 1,
            act: Activation::None,
        }
    }
}

/// Output shape of [`Backend::pointwise_conv`](crate::backend::Backend::pointwise_conv): x (N, Cin, T, V), w (Cout, Cin), bias (Cout),
/// residual (N, Cout, ceil(T / stride), V).
pub fn pointwise_shape(
    x: &[usize],
    w: &[usize],
    bias: Option<&[usize]>,
    residual: Option<&[usize]>,
    p: Pointwise,
) -> Result<[usize; 4]> {
    const OP: &str = "pointwise_conv";
    let [n, cin, t, v] = nctv(OP, "x", x)?;
    let &[cout, wcin] = w else {
        return Err(Error::shape(
            OP,
            format!("w of shape (Cout, {cin})"),
            format!("{w:?}"),
        ));
    };
    if wcin != cin || cout == 0 {
        return Err(Error::shape(
            OP,
            format!("w of shape (Cout, {cin}) for x {x:?}"),
            format!("{w:?}"),
        ));
    }
    if p.t_stride == 0 {
        return Err(Error::param(OP, "t_stride must be at least 1"));
    }
    let out = [n, cout, t.div_ceil(p.t_stride), v];
    expect_shape(OP, "bias", bias, &[cout])?;
    expect_shape(OP, "residual", residual, &out)?;
    Ok(out)
}

/// Output shape of [`Backend::temporal_conv`](crate::backend::Backend::temporal_conv): x (N, Cin, Tin, V), w (Cout, Cin/groups, K),
/// Tout = (Tin + 2*padding - dilation*(K-1) - 1) / stride + 1.
pub fn temporal_shape(
    x: &[usize],
    w: &[usize],
    bias: Option<&[usize]>,
    residual: Option<&[usize]>,
    p: Temporal,
) -> Result<[usize; 4]> {
    const OP: &str = "temporal_conv";
    let [n, cin, t, v] = nctv(OP, "x", x)?;
    if p.stride == 0 || p.dilation == 0 || p.groups == 0 {
        return Err(Error::param(
            OP,
            format!(
                "stride {}, dilation {} and groups {} must all be at least 1",
                p.stride, p.dilation, p.groups
            ),
        ));
    }
    if cin % p.groups != 0 {
        return Err(Error::param(
            OP,
            format!(
                "groups {} does not divide the {cin} input channels",
                p.groups
            ),
        ));
    }
    let &[cout, cin_g, k] = w else {
        return Err(Error::shape(
            OP,
            format!("w of shape (Cout, {}, K)", cin / p.groups),
            format!("{w:?}"),
        ));
    };
    if cin_g != cin / p.groups || k == 0 || cout == 0 {
        return Err(Error::shape(
            OP,
            format!(
                "w of shape (Cout, {}, K) for x {x:?} and {} groups",
                cin / p.groups,
                p.groups
            ),
            format!("{w:?}"),
        ));
    }
    if cout % p.groups != 0 {
        return Err(Error::param(
            OP,
            format!(
                "groups {} does not divide the {cout} output channels",
                p.groups
            ),
        ));
    }
    let span = p.dilation * (k - 1) + 1;
    if t + 2 * p.padding < span {
        return Err(Error::shape(
            OP,
            format!(
                "at least {} frames for kernel {k}, dilation {}, padding {}",
                span - 2 * p.padding,
                p.dilation,
                p.padding
            ),
            format!("T = {t}"),
        ));
    }
    let out = [n, cout, (t + 2 * p.padding - span) / p.stride + 1, v];
    expect_shape(OP, "bias", bias, &[cout])?;
    expect_shape(OP, "residual", residual, &out)?;
    Ok(out)
}

/// FLOPs of a pointwise conv (2 per multiply-add), for benchmarks.
pub fn pointwise_flops(out: [usize; 4], cin: usize) -> f64 {
    2.0 * (out[0] * out[1] * out[2] * out[3]) as f64 * cin as f64
}

/// A K x V conv that spans every node and collapses V to 1 (PGCN's (1 x 26) convs, TFGCN's
/// depthwise (3 x 26)); zero padding along T only.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NodeConv {
    pub stride: usize,
    pub padding: usize,
    pub groups: usize,
    pub act: Activation,
}

impl Default for NodeConv {
    fn default() -> Self {
        Self {
            stride: 1,
            padding: 0,
            groups: 1,
            act: Activation::None,
        }
    }
}

/// Shape rule of [`Backend::node_conv`](crate::backend::Backend::node_conv): x (N, Cin, T, V), w (Cout, Cin/groups, K, V), bias (Cout) ->
/// (N, Cout, (T + 2p - K) / s + 1, 1).
pub fn node_conv_shape(
    x: &[usize],
    w: &[usize],
    bias: Option<&[usize]>,
    p: NodeConv,
) -> Result<[usize; 4]> {
    const OP: &str = "node_conv";
    let [n, cin, t, v] = nctv(OP, "x", x)?;
    if p.stride == 0 || p.groups == 0 || cin % p.groups != 0 {
        return Err(Error::param(
            OP,
            format!(
                "stride {} and groups {} must be >= 1, groups dividing {cin}",
                p.stride, p.groups
            ),
        ));
    }
    let &[cout, cg, k, wv] = w else {
        return Err(Error::shape(
            OP,
            format!("w of shape (Cout, {}, K, {v})", cin / p.groups),
            format!("{w:?}"),
        ));
    };
    if cg != cin / p.groups || wv != v || k == 0 || cout == 0 || cout % p.groups != 0 {
        return Err(Error::shape(
            OP,
            format!(
                "w of shape (Cout, {}, K, {v}) with groups {} dividing Cout",
                cin / p.groups,
                p.groups
            ),
            format!("{w:?}"),
        ));
    }
    if t + 2 * p.padding < k {
        return Err(Error::shape(
            OP,
            format!("at least {} frames", k - 2 * p.padding),
            format!("T = {t}"),
        ));
    }
    expect_shape(OP, "bias", bias, &[cout])?;
    Ok([n, cout, (t + 2 * p.padding - k) / p.stride + 1, 1])
}

/// Which conv reads a weight tensor ([`crate::backend::Backend::upload_conv_weights`]): an
/// executor may keep it in that conv's kernel layout alone.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvWeights {
    /// A 1x1 conv's (Cout, Cin).
    Pointwise,
    /// A conv3d's (Cout, Cin, KD, KH, KW).
    Volume,
}
