//! Pooling over (T, V).

use crate::HostTensor;

/// K x 1 max pooling along T with stride and padding; padded frames never win (PyTorch pads
/// max pooling with -inf). x: (N, C, T, V) -> (N, C, (T + 2p - K) / s + 1, V).
pub fn max_pool_temporal(
    x: &HostTensor<f64>,
    kernel: usize,
    stride: usize,
    padding: usize,
) -> HostTensor<f64> {
    let [n, c, t, v] = x.dims4("max_pool_temporal");
    let to = (t + 2 * padding - kernel) / stride + 1;
    HostTensor::from_fn([n, c, to, v], |idx| {
        let vv = idx % v;
        let o = (idx / v) % to;
        let plane = idx / (v * to);
        let mut best = f64::NEG_INFINITY;
        for k in 0..kernel {
            let src = (o * stride + k) as isize - padding as isize;
            if src >= 0 && (src as usize) < t {
                best = best.max(x.data()[(plane * t + src as usize) * v + vv]);
            }
        }
        best
    })
}

/// PyTorch's adaptive bin `i` of `o` over `n` inputs: `[floor(i*n/o), ceil((i+1)*n/o))`.
pub fn adaptive_bin(i: usize, o: usize, n: usize) -> (usize, usize) {
    (i * n / o, ((i + 1) * n).div_ceil(o))
}

/// Adaptive average pooling over (T, V) to (To, Vo), bins as [`adaptive_bin`] (they overlap
/// when the output does not divide the input; outputs larger than inputs repeat inputs).
pub fn adaptive_avg_pool(x: &HostTensor<f64>, out_t: usize, out_v: usize) -> HostTensor<f64> {
    let [n, c, t, v] = x.dims4("adaptive_avg_pool");
    HostTensor::from_fn([n, c, out_t, out_v], |idx| {
        let ov = idx % out_v;
        let ot = (idx / out_v) % out_t;
        let plane = idx / (out_v * out_t);
        let (t0, t1) = adaptive_bin(ot, out_t, t);
        let (v0, v1) = adaptive_bin(ov, out_v, v);
        let mut acc = 0.0f64;
        for tt in t0..t1 {
            for vv in v0..v1 {
                acc += x.data()[(plane * t + tt) * v + vv];
            }
        }
        acc / ((t1 - t0) * (v1 - v0)) as f64
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::narrow_channels;

    #[test]
    fn adaptive_bins_follow_pytorch() {
        // 5 inputs into 3 bins: [0,2) [1,4) [3,5); 2 inputs into 3 bins: [0,1) [0,2) [1,2).
        assert_eq!(
            (0..3).map(|i| adaptive_bin(i, 3, 5)).collect::<Vec<_>>(),
            [(0, 2), (1, 4), (3, 5)]
        );
        assert_eq!(
            (0..3).map(|i| adaptive_bin(i, 3, 2)).collect::<Vec<_>>(),
            [(0, 1), (0, 2), (1, 2)]
        );
    }

    #[test]
    fn max_pool_ignores_padding() {
        let x = HostTensor::new([1, 1, 4, 1], vec![-1.0, -5.0, -2.0, -3.0]);
        // kernel 3, stride 2, padding 1: windows {pad,-1,-5} {-5,-2,-3}.
        assert_eq!(max_pool_temporal(&x, 3, 2, 1).data(), &[-1.0, -2.0]);
    }

    #[test]
    fn narrow_takes_a_channel_window() {
        let x = HostTensor::from_fn([2, 3, 2], |i| i as f64);
        assert_eq!(
            narrow_channels(&x, 1, 2).data(),
            &[2.0, 3.0, 4.0, 5.0, 8.0, 9.0, 10.0, 11.0]
        );
    }
}
