//! The sinusoidal encoding of coordinates (MMGCN's `PosE_Initial`).

use crate::HostTensor;

/// x: (N, C, T, V) -> (N, out_dim, T, V) with F = out_dim / (2C) frequencies per coordinate:
/// `y[n, c*2F + 2k + 0] = sin(beta * x_c / alpha^(k/F))`, `... + 1] = cos(...)`.
/// Panics unless out_dim is a positive multiple of 2C.
pub fn sinusoidal_encoding(x: &HostTensor, out_dim: usize, alpha: f64, beta: f64) -> HostTensor {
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
                let freq = alpha.powf(k as f64 / f as f64);
                for ti in 0..t {
                    for vi in 0..v {
                        let arg = beta * x.at(&[b, ci, ti, vi]) as f64 / freq;
                        let ch = ci * 2 * f + 2 * k;
                        let s = y.offset(&[b, ch, ti, vi]);
                        let co = y.offset(&[b, ch + 1, ti, vi]);
                        y.data_mut()[s] = arg.sin() as f32;
                        y.data_mut()[co] = arg.cos() as f32;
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
        let want = [1f64.sin(), 1f64.cos(), 0.1f64.sin(), 0.1f64.cos()];
        for (g, w) in y.data().iter().zip(want) {
            assert!((*g as f64 - w).abs() < 1e-7, "{g} vs {w}");
        }
    }
}
