//! The sinusoidal encoding of coordinates (MMGCN's `PosE_Initial`).

use crate::HostTensor;

/// The divisor of frequency `k` of `f`, `alpha^(k/F)`, as the authors' `PosE_Initial` makes
/// it even in a float64 run: `torch.arange(F).float()` keeps k / F and the power in float32,
/// so the divisor is `alpha^(k/F)` with k / F rounded to f32 and the power rounded to f32.
/// (PyTorch's float32 `pow` is within one ulp of the correctly rounded power this gives; it
/// is one ulp below it at F = 128, k = 29 and at F = 256, k = 57 and 58, and equal at every k
/// of F = 4 ... 64.)
pub fn sinusoidal_frequency(alpha: f64, k: usize, f: usize) -> f64 {
    let q = k as f32 / f as f32;
    alpha.powf(q as f64) as f32 as f64
}

/// x: (N, C, T, V) -> (N, out_dim, T, V) with F = out_dim / (2C) frequencies per coordinate:
/// `y[n, c*2F + 2k + 0] = sin(beta * x_c / d_k)`, `... + 1] = cos(...)`, the divisor `d_k`
/// from [`sinusoidal_frequency`]. Panics unless out_dim is a positive multiple of 2C.
pub fn sinusoidal_encoding(
    x: &HostTensor<f64>,
    out_dim: usize,
    alpha: f64,
    beta: f64,
) -> HostTensor<f64> {
    let &[n, c, t, v] = x.shape() else {
        panic!(
            "sinusoidal_encoding: x must be (N, C, T, V), got {:?}",
            x.shape()
        )
    };
    assert!(
        out_dim > 0 && out_dim.is_multiple_of(2 * c),
        "sinusoidal_encoding: out_dim {out_dim} is not a multiple of 2*{c}"
    );
    let f = out_dim / (2 * c);
    let mut y = HostTensor::zeros([n, out_dim, t, v]);
    for b in 0..n {
        for ci in 0..c {
            for k in 0..f {
                let freq = sinusoidal_frequency(alpha, k, f);
                for ti in 0..t {
                    for vi in 0..v {
                        let arg = beta * x.at(&[b, ci, ti, vi]) / freq;
                        let ch = ci * 2 * f + 2 * k;
                        let s = y.offset(&[b, ch, ti, vi]);
                        let co = y.offset(&[b, ch + 1, ti, vi]);
                        y.data_mut()[s] = arg.sin();
                        y.data_mut()[co] = arg.cos();
                    }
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
    fn layout_and_values_by_hand() {
        // C = 1, out_dim = 4 -> F = 2: channels sin(b x), cos(b x), sin(b x / sqrt(a)), cos(...)
        let x = HostTensor::new([1, 1, 1, 1], vec![0.5]);
        let y = sinusoidal_encoding(&x, 4, 100.0, 2.0);
        // 1/sqrt(100) = 0.1 with k / F = 0.5 exact: the divisor rounds 10 to f32, exactly 10.
        let want = [1f64.sin(), 1f64.cos(), 0.1f64.sin(), 0.1f64.cos()];
        for (g, w) in y.data().iter().zip(want) {
            assert!((g - w).abs() < 1e-15, "{g} vs {w}");
        }
    }

    #[test]
    fn frequencies_are_rounded_to_f32_as_the_authors_code_rounds_them() {
        // 1000^(1/3): k / F = 1/3 rounds to 0.333333343 in f32, the power to 10.0000019...
        let d = sinusoidal_frequency(1000.0, 1, 3);
        assert_eq!(d, 1000f64.powf((1f32 / 3f32) as f64) as f32 as f64);
        assert_ne!(d, 1000f64.powf(1.0 / 3.0));
        assert_eq!(d as f32 as f64, d);
    }
}
