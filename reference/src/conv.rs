//! Direct 2D convolution over `(N, C, H, W)`, as PyTorch's `Conv2d` defines it. Every conv of
//! the models is this with some kernel size: 1x1 (pointwise), k x 1 (temporal), k x V.

use crate::HostTensor;

/// Stride, zero padding, dilation (each as (along H, along W)) and channel groups.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dParams {
    pub stride: (usize, usize),
    pub padding: (usize, usize),
    pub dilation: (usize, usize),
    pub groups: usize,
}

impl Default for Conv2dParams {
    fn default() -> Self {
        Self {
            stride: (1, 1),
            padding: (0, 0),
            dilation: (1, 1),
            groups: 1,
        }
    }
}

/// Output length of a convolution along one axis (PyTorch's formula).
pub fn conv_out_len(
    input: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
    dilation: usize,
) -> usize {
    let span = dilation * (kernel - 1) + 1;
    (input + 2 * padding).saturating_sub(span) / stride + 1
}

/// `y[n, o, i, j] = bias[o] + sum_{c, a, b} w[o, c, a, b] * x[n, g*Cg + c, i*sh - ph + a*dh, j*sw - pw + b*dw]`
/// with `g = o / (Cout / groups)`, `Cg = Cin / groups`, and zero outside the input.
///
/// x: (N, Cin, H, W); w: (Cout, Cin/groups, KH, KW); bias: (Cout). Panics on inconsistent
/// shapes (the runtime validates user shapes before it gets here).
pub fn conv2d(
    x: &HostTensor<f64>,
    w: &HostTensor<f64>,
    bias: Option<&HostTensor<f64>>,
    p: Conv2dParams,
) -> HostTensor<f64> {
    let &[n, cin, h, wd] = x.shape() else {
        panic!("conv2d: x must be (N, C, H, W), got {:?}", x.shape())
    };
    let &[cout, cin_g, kh, kw] = w.shape() else {
        panic!(
            "conv2d: w must be (Cout, Cin/g, KH, KW), got {:?}",
            w.shape()
        )
    };
    assert!(
        p.groups > 0 && cin % p.groups == 0 && cout % p.groups == 0,
        "conv2d: groups {} do not divide {cin} -> {cout}",
        p.groups
    );
    assert_eq!(
        cin_g,
        cin / p.groups,
        "conv2d: weight has {cin_g} input channels per group, input gives {}",
        cin / p.groups
    );
    if let Some(b) = bias {
        assert_eq!(b.shape(), &[cout], "conv2d: bias shape");
    }
    let ho = conv_out_len(h, kh, p.stride.0, p.padding.0, p.dilation.0);
    let wo = conv_out_len(wd, kw, p.stride.1, p.padding.1, p.dilation.1);
    let cout_g = cout / p.groups;
    let mut y = HostTensor::zeros([n, cout, ho, wo]);
    let (xd, wdat) = (x.data(), w.data());
    let out = y.data_mut();
    for b in 0..n {
        for o in 0..cout {
            let g = o / cout_g;
            for i in 0..ho {
                for j in 0..wo {
                    let mut acc = bias.map_or(0.0, |bb| bb.data()[o]);
                    for c in 0..cin_g {
                        let ci = g * cin_g + c;
                        for a in 0..kh {
                            let hi =
                                (i * p.stride.0 + a * p.dilation.0) as isize - p.padding.0 as isize;
                            if hi < 0 || hi >= h as isize {
                                continue;
                            }
                            for bb in 0..kw {
                                let wi = (j * p.stride.1 + bb * p.dilation.1) as isize
                                    - p.padding.1 as isize;
                                if wi < 0 || wi >= wd as isize {
                                    continue;
                                }
                                let xv = xd[((b * cin + ci) * h + hi as usize) * wd + wi as usize];
                                let wv = wdat[((o * cin_g + c) * kh + a) * kw + bb];
                                acc += xv * wv;
                            }
                        }
                    }
                    out[((b * cout + o) * ho + i) * wo + j] = acc;
                }
            }
        }
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_by_one_is_a_matrix_product_plus_bias() {
        // x: (1, 2, 1, 2); w: (2, 2, 1, 1)
        let x = HostTensor::new([1, 2, 1, 2], vec![1.0, 2.0, 3.0, 4.0]);
        let w = HostTensor::new([2, 2, 1, 1], vec![1.0, 10.0, -1.0, 0.5]);
        let b = HostTensor::new([2], vec![0.5, -0.5]);
        let y = conv2d(&x, &w, Some(&b), Conv2dParams::default());
        // o0 = 1*x0 + 10*x1 + 0.5; o1 = -x0 + 0.5*x1 - 0.5
        assert_eq!(y.shape(), &[1, 2, 1, 2]);
        assert_eq!(y.data(), &[31.5, 42.5, 0.0, -0.5]);
    }

    #[test]
    fn temporal_stride_dilation_and_padding() {
        // One channel, T = 5, V = 1, kernel 3 with dilation 2, pad 2, stride 2.
        let x = HostTensor::new([1, 1, 5, 1], vec![1.0, 2.0, 3.0, 4.0, 5.0]);
        let w = HostTensor::new([1, 1, 3, 1], vec![1.0, 10.0, 100.0]);
        let p = Conv2dParams {
            stride: (2, 1),
            padding: (2, 0),
            dilation: (2, 1),
            groups: 1,
        };
        let y = conv2d(&x, &w, None, p);
        // out len = (5 + 4 - 5)/2 + 1 = 3; taps at t*2 - 2 + {0, 2, 4}
        // t0: x[-2]*1 + x[0]*10 + x[2]*100 = 10 + 300
        // t1: x[0]*1 + x[2]*10 + x[4]*100 = 1 + 30 + 500
        // t2: x[2]*1 + x[4]*10 + x[6]*100 = 3 + 50
        assert_eq!(y.data(), &[310.0, 531.0, 53.0]);
    }

    #[test]
    fn groups_keep_channels_apart() {
        // Depthwise: 2 channels, 2 groups, kernel 1.
        let x = HostTensor::new([1, 2, 1, 1], vec![3.0, 5.0]);
        let w = HostTensor::new([2, 1, 1, 1], vec![2.0, -1.0]);
        let p = Conv2dParams {
            groups: 2,
            ..Default::default()
        };
        assert_eq!(conv2d(&x, &w, None, p).data(), &[6.0, -5.0]);
    }

    #[test]
    fn out_len_matches_pytorch() {
        assert_eq!(conv_out_len(97, 9, 2, 4, 1), 49);
        assert_eq!(conv_out_len(49, 9, 2, 4, 1), 25);
        assert_eq!(conv_out_len(64, 5, 1, 18, 9), 64);
    }
}
