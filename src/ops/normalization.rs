//! Normalisation: BatchNorm folded into the conv before it (host side, at load time), and a
//! per-channel affine kernel for the places where nothing precedes it (`data_bn`).

use mmgcn_reference::{BatchNorm, HostTensor};

use super::nctv;
use crate::error::{Error, Result};

fn check_bn(op: &'static str, bn: &BatchNorm, channels: usize) -> Result<()> {
    let lens = [
        bn.weight.len(),
        bn.bias.len(),
        bn.running_mean.len(),
        bn.running_var.len(),
    ];
    if lens.iter().any(|&l| l != channels) {
        return Err(Error::shape(
            op,
            format!(
                "BatchNorm weight, bias, running_mean, running_var of {channels} channels each"
            ),
            format!("{lens:?}"),
        ));
    }
    if let Some(c) = bn
        .running_var
        .iter()
        .position(|&v| (v + bn.eps).partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater))
    {
        return Err(Error::param(
            op,
            format!(
                "running_var[{c}] + eps = {} is not positive",
                bn.running_var[c] + bn.eps
            ),
        ));
    }
    Ok(())
}

/// Per-channel `(scale, shift)` with `bn(x) = x * scale + shift`, in f64.
pub fn batch_norm_affine(bn: &BatchNorm) -> Result<(Vec<f64>, Vec<f64>)> {
    check_bn("batch_norm_affine", bn, bn.channels())?;
    Ok((0..bn.channels())
        .map(|c| {
            let s = bn_scale(bn, c);
            (s, bn.bias[c] - bn.running_mean[c] * s)
        })
        .unzip())
}

/// `gamma / sqrt(var + eps)` of channel `c`.
fn bn_scale(bn: &BatchNorm, c: usize) -> f64 {
    bn.weight[c] / (bn.running_var[c] + bn.eps).sqrt()
}

/// Folds an eval-mode BatchNorm into the conv before it: `bn(conv(x; w, b)) = conv(x; w', b')`
/// with `w'[o, ...] = w[o, ...] * s[o]` and `b'[o] = (b[o] - mean[o]) * s[o] + beta[o]`,
/// `s = gamma / sqrt(var + eps)`, all in f64 (nothing rounded: an f32 executor rounds each
/// folded value once, at upload). w: (Cout, ...); bias: (Cout) or none.
pub fn fold_batch_norm(
    w: &HostTensor<f64>,
    bias: Option<&HostTensor<f64>>,
    bn: &BatchNorm,
) -> Result<(HostTensor<f64>, HostTensor<f64>)> {
    const OP: &str = "fold_batch_norm";
    let cout = *w
        .shape()
        .first()
        .ok_or_else(|| Error::shape(OP, "a conv weight (Cout, ...)", "a scalar"))?;
    check_bn(OP, bn, cout)?;
    if let Some(b) = bias
        && b.shape() != [cout]
    {
        return Err(Error::shape(
            OP,
            format!("bias of shape [{cout}]"),
            format!("{:?}", b.shape()),
        ));
    }
    let per_out = w.numel() / cout;
    let scale: Vec<f64> = (0..cout).map(|c| bn_scale(bn, c)).collect();
    let w2 = HostTensor::from_fn(w.shape().to_vec(), |i| w.data()[i] * scale[i / per_out]);
    let b2 = HostTensor::from_fn([cout], |c| {
        let b = bias.map_or(0.0, |b| b.data()[c]);
        (b - bn.running_mean[c]) * scale[c] + bn.bias[c]
    });
    Ok((w2, b2))
}

/// An eval-mode BatchNorm as PyTorch computes it on a raw input, `(x - centre) * scale +
/// shift` per channel: centre the running mean, scale `gamma / sqrt(var + eps)`, shift beta.
/// (Subtracting first keeps the cancellation of a large input against its mean exact; see
/// [`Backend::channel_affine`](crate::backend::Backend::channel_affine).) Returns (centre,
/// scale, shift), in f64.
pub fn batch_norm_centred(bn: &BatchNorm) -> Result<[Vec<f64>; 3]> {
    check_bn("batch_norm_centred", bn, bn.channels())?;
    let scale = (0..bn.channels()).map(|c| bn_scale(bn, c)).collect();
    Ok([bn.running_mean.clone(), scale, bn.bias.clone()])
}

/// `data_bn` as a (C, V) centred affine over the encoders' (N, C, T, V) input: the
/// BatchNorm1d's channel v*C + c (M = 1) becomes entry (c, v). Returns (centre, scale, shift)
/// of [`batch_norm_centred`], each (C, V).
pub fn data_bn_affine(bn: &BatchNorm, c: usize, v: usize) -> Result<[HostTensor<f64>; 3]> {
    const OP: &str = "data_bn";
    if bn.channels() != c * v {
        return Err(Error::shape(
            OP,
            format!("a BatchNorm1d of V*C = {v}*{c} = {} channels", c * v),
            format!("{} channels", bn.channels()),
        ));
    }
    let reorder = |src: &[f64]| HostTensor::from_fn([c, v], |i| src[(i % v) * c + i / v]);
    Ok(batch_norm_centred(bn)?.map(|p| reorder(&p)))
}

/// Output shape of [`Backend::channel_affine`](crate::backend::Backend::channel_affine): x
/// (N, C, T, V) with centre, scale and shift all (C) or all (C, V).
pub fn affine_shape(x: &[usize], [centre, scale, shift]: [&[usize]; 3]) -> Result<[usize; 4]> {
    const OP: &str = "channel_affine";
    let [n, c, t, v] = nctv(OP, "x", x)?;
    if centre != scale || scale != shift || !(scale == [c] || scale == [c, v]) {
        return Err(Error::shape(
            OP,
            format!("centre, scale and shift all of shape [{c}] or [{c}, {v}]"),
            format!("{centre:?}, {scale:?} and {shift:?}"),
        ));
    }
    Ok([n, c, t, v])
}

/// Shape rule of [`Backend::layer_norm`](crate::backend::Backend::layer_norm): any x (N, ...) with a positive eps; the output has x's shape.
pub fn layer_norm_shape(x: &[usize], eps: f64) -> Result<Vec<usize>> {
    const OP: &str = "layer_norm";
    if x.len() < 2 || x.contains(&0) {
        return Err(Error::shape(
            OP,
            "x of shape (N, ...) with no zero dimension",
            format!("{x:?}"),
        ));
    }
    if !(eps > 0.0 && eps.is_finite()) {
        return Err(Error::param(OP, format!("eps must be positive, got {eps}")));
    }
    Ok(x.to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;
    use mmgcn_reference::{Conv2dParams, batch_norm, conv2d};

    #[test]
    fn folded_conv_equals_conv_then_batch_norm() {
        let x = HostTensor::from_fn([2, 3, 5, 2], |i| ((i * 37 % 11) as f64 - 5.0) * 0.3);
        let w = HostTensor::from_fn([4, 3, 3, 1], |i| ((i * 13 % 7) as f64 - 3.0) * 0.2);
        let b = HostTensor::from_fn([4], |i| i as f64 * 0.1 - 0.2);
        let bn = BatchNorm {
            weight: vec![0.5, 1.5, -1.0, 2.0],
            bias: vec![0.1, -0.2, 0.3, 0.0],
            running_mean: vec![0.2, -0.1, 0.0, 1.0],
            running_var: vec![0.5, 2.0, 1.0, 0.25],
            eps: 1e-5,
        };
        let p = Conv2dParams {
            padding: (1, 0),
            ..Default::default()
        };
        let want = batch_norm(&conv2d(&x, &w, Some(&b), p), &bn);
        let (w2, b2) = fold_batch_norm(&w, Some(&b), &bn).unwrap();
        let got = conv2d(&x, &w2, Some(&b2), p);
        let err = mmgcn_reference::ErrorStats::between(got.data(), want.data());
        assert!(err.max_abs < 1e-14, "{err}");
    }

    #[test]
    fn data_bn_affine_reorders_v_major_channels() {
        // C = 2, V = 3: BN channel v*2 + c carries bias 10*v + c.
        let bn = BatchNorm {
            weight: vec![1.0; 6],
            bias: (0..6).map(|i| (10 * (i / 2) + i % 2) as f64).collect(),
            running_mean: vec![0.0; 6],
            running_var: vec![1.0; 6],
            eps: 0.0,
        };
        let [_, _, shift] = data_bn_affine(&bn, 2, 3).unwrap();
        assert_eq!(shift.shape(), &[2, 3]);
        assert_eq!(shift.data(), &[0.0, 10.0, 20.0, 1.0, 11.0, 21.0]);
        let err = data_bn_affine(&bn, 3, 3).unwrap_err().to_string();
        assert!(
            err.contains("9 channels") && err.contains("6 channels"),
            "{err}"
        );
    }

    #[test]
    fn bad_batch_norm_is_refused() {
        let bn = BatchNorm {
            weight: vec![1.0; 2],
            bias: vec![0.0; 2],
            running_mean: vec![0.0; 2],
            running_var: vec![-1.0, 1.0],
            eps: 1e-5,
        };
        let w = HostTensor::from_fn([2, 1], |_| 1.0f64);
        assert!(
            fold_batch_norm(&w, None, &bn)
                .unwrap_err()
                .to_string()
                .contains("running_var[0]")
        );
        let w = HostTensor::from_fn([3, 1], |_| 1.0f64);
        assert!(
            fold_batch_norm(&w, None, &bn)
                .unwrap_err()
                .to_string()
                .contains("3 channels")
        );
    }
}
