//! The image encoder's 3D ops over `(N, C, D, H, W)` (D = sampled frames), as PyTorch's
//! `Conv3d` and `MaxPool3d` define them.

use crate::HostTensor;
use crate::conv::conv_out_len;

/// Stride and zero padding of a 3D conv or pool, each (along D, along H, along W).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window3d {
    pub kernel: [usize; 3],
    pub stride: [usize; 3],
    pub padding: [usize; 3],
}

impl Window3d {
    /// Output extent for an input extent (PyTorch's formula, floor mode).
    pub fn out_dims(&self, input: [usize; 3]) -> [usize; 3] {
        std::array::from_fn(|a| {
            conv_out_len(input[a], self.kernel[a], self.stride[a], self.padding[a], 1)
        })
    }
}

fn dims5(x: &HostTensor<f64>, what: &str) -> [usize; 5] {
    match *x.shape() {
        [n, c, d, h, w] => [n, c, d, h, w],
        _ => panic!("{what}: expected (N, C, D, H, W), got {:?}", x.shape()),
    }
}

/// `y[n, o, d, h, w] = bias[o] + sum_{c, a, b, e} wt[o, c, a, b, e] * x[n, c, d*sd - pd + a, ...]`,
/// zero outside the input. x: (N, Cin, D, H, W); wt: (Cout, Cin, KD, KH, KW); bias: (Cout).
pub fn conv3d(
    x: &HostTensor<f64>,
    wt: &HostTensor<f64>,
    bias: Option<&HostTensor<f64>>,
    stride: [usize; 3],
    padding: [usize; 3],
) -> HostTensor<f64> {
    let [n, cin, d, h, w] = dims5(x, "conv3d x");
    let [cout, wcin, kd, kh, kw] = dims5(wt, "conv3d weight");
    assert_eq!(wcin, cin, "conv3d: weight input channels");
    let win = Window3d {
        kernel: [kd, kh, kw],
        stride,
        padding,
    };
    let [od, oh, ow] = win.out_dims([d, h, w]);
    let (xd, wd) = (x.data(), wt.data());
    let inside = |o: usize, k: usize, axis: usize, len: usize| {
        let s = (o * stride[axis] + k) as isize - padding[axis] as isize;
        (s >= 0 && (s as usize) < len).then_some(s as usize)
    };
    HostTensor::from_fn([n, cout, od, oh, ow], |idx| {
        let j = idx % ow;
        let i = (idx / ow) % oh;
        let z = (idx / (ow * oh)) % od;
        let o = (idx / (ow * oh * od)) % cout;
        let b = idx / (ow * oh * od * cout);
        let mut acc = bias.map_or(0.0, |bb| bb.data()[o]);
        for c in 0..cin {
            for a in 0..kd {
                let Some(zs) = inside(z, a, 0, d) else {
                    continue;
                };
                for p in 0..kh {
                    let Some(is) = inside(i, p, 1, h) else {
                        continue;
                    };
                    for q in 0..kw {
                        let Some(js) = inside(j, q, 2, w) else {
                            continue;
                        };
                        let xv = xd[(((b * cin + c) * d + zs) * h + is) * w + js];
                        let wv = wd[(((o * cin + c) * kd + a) * kh + p) * kw + q];
                        acc += xv * wv;
                    }
                }
            }
        }
        acc
    })
}

/// Max pooling over (D, H, W) with stride and padding; padded cells never win (PyTorch pads
/// with -inf). x: (N, C, D, H, W).
pub fn max_pool3d(x: &HostTensor<f64>, win: Window3d) -> HostTensor<f64> {
    let [n, c, d, h, w] = dims5(x, "max_pool3d");
    let [od, oh, ow] = win.out_dims([d, h, w]);
    let src = |o: usize, k: usize, axis: usize, len: usize| {
        let s = (o * win.stride[axis] + k) as isize - win.padding[axis] as isize;
        (s >= 0 && (s as usize) < len).then_some(s as usize)
    };
    HostTensor::from_fn([n, c, od, oh, ow], |idx| {
        let j = idx % ow;
        let i = (idx / ow) % oh;
        let z = (idx / (ow * oh)) % od;
        let plane = idx / (ow * oh * od);
        let mut best = f64::NEG_INFINITY;
        for a in 0..win.kernel[0] {
            let Some(zs) = src(z, a, 0, d) else { continue };
            for p in 0..win.kernel[1] {
                let Some(is) = src(i, p, 1, h) else { continue };
                for q in 0..win.kernel[2] {
                    let Some(js) = src(j, q, 2, w) else { continue };
                    best = best.max(x.data()[((plane * d + zs) * h + is) * w + js]);
                }
            }
        }
        best
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layer_norm;

    #[test]
    fn conv3d_equals_a_sum_by_hand() {
        // One channel, a 2x2x2 kernel of ones, no padding: sums of 2x2x2 cubes.
        let x = HostTensor::from_fn([1, 1, 2, 3, 3], |i| i as f64);
        let w = HostTensor::from_fn([1, 1, 2, 2, 2], |_| 1.0);
        let y = conv3d(&x, &w, None, [1, 1, 1], [0, 0, 0]);
        assert_eq!(y.shape(), &[1, 1, 1, 2, 2]);
        // cube at (0,0,0): 0+1+3+4 + 9+10+12+13 = 52
        assert_eq!(y.data(), &[52.0, 60.0, 76.0, 84.0]);
        // With padding 1 and stride 2 the corner sees only x[0,0,0] ... x[0,1,1] block.
        let y = conv3d(&x, &w, None, [2, 2, 2], [1, 1, 1]);
        assert_eq!(y.shape(), &[1, 1, 2, 2, 2]);
        assert_eq!(y.data()[0], 0.0);
    }

    #[test]
    fn max_pool3d_ignores_padding() {
        let x = HostTensor::from_fn([1, 1, 1, 2, 2], |i| -(i as f64) - 1.0);
        let win = Window3d {
            kernel: [1, 3, 3],
            stride: [1, 2, 2],
            padding: [0, 1, 1],
        };
        let y = max_pool3d(&x, win);
        assert_eq!(y.shape(), &[1, 1, 1, 1, 1]);
        assert_eq!(y.data(), &[-1.0]);
    }

    #[test]
    fn layer_norm_has_zero_mean_unit_variance() {
        let x = HostTensor::from_fn([2, 3, 5, 1], |i| (i * i % 7) as f64 + i as f64 * 0.5);
        let y = layer_norm(&x, 1e-5);
        for s in y.data().chunks(15) {
            let m: f64 = s.iter().sum::<f64>() / 15.0;
            let v: f64 = s.iter().map(|&v| (v - m).powi(2)).sum::<f64>() / 15.0;
            assert!(m.abs() < 1e-6 && (v - 1.0).abs() < 1e-4, "{m} {v}");
        }
    }
}
