//! The sinusoidal encoding of 3D coordinates (MMGCN's refinement branch input).

use mmgcn_reference::HostTensor;

use super::nctv;
use crate::error::{Error, Result};

/// Output width and the constants of `beta * x / alpha^(k/F)`. The authors' code uses
/// out_dim 384, alpha 1000, beta 100.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sinusoidal {
    pub out_dim: usize,
    pub alpha: f64,
    pub beta: f64,
}

impl Default for Sinusoidal {
    fn default() -> Self {
        Self {
            out_dim: 384,
            alpha: 1000.0,
            beta: 100.0,
        }
    }
}

impl Sinusoidal {
    /// Frequencies per coordinate, F = out_dim / (2C).
    pub fn frequencies(&self, channels: usize) -> usize {
        self.out_dim / (2 * channels)
    }

    /// The divisor `alpha^(k/F)` of frequency k as the authors' `PosE_Initial` makes it, in
    /// float32 even in a float64 run (`torch.arange(F).float()`): k / F rounded to f32, the
    /// power rounded to f32.
    pub fn divisor(&self, k: usize, f: usize) -> f64 {
        self.alpha.powf((k as f32 / f as f32) as f64) as f32 as f64
    }

    /// `beta / alpha^(k/F)` for each k as an f32 pair (hi, lo): hi keeps 12 significant bits
    /// (so the kernel's product of it with a 12-bit head of x is exact), lo the rest.
    /// Shape (F, 2).
    pub fn scales(&self, channels: usize) -> HostTensor {
        let f = self.frequencies(channels);
        HostTensor::from_fn([f, 2], |i| {
            let s = self.beta / self.divisor(i / 2, f);
            let hi = f32::from_bits((s as f32).to_bits() & 0xffff_f000);
            if i % 2 == 0 {
                hi
            } else {
                (s - hi as f64) as f32
            }
        })
    }
}

/// Output shape of [`Backend::sinusoidal_encoding`](crate::backend::Backend::sinusoidal_encoding): (N, out_dim, T, V) for x (N, C, T, V).
/// `scales` must be the (F, 2) table of [`Sinusoidal::scales`].
pub fn sinusoidal_shape(x: &[usize], scales: &[usize], p: Sinusoidal) -> Result<[usize; 4]> {
    const OP: &str = "sinusoidal_encoding";
    let [n, c, t, v] = nctv(OP, "x", x)?;
    if p.out_dim == 0 || !p.out_dim.is_multiple_of(2 * c) {
        return Err(Error::param(
            OP,
            format!(
                "out_dim {} is not a positive multiple of 2 * {c} input channels",
                p.out_dim
            ),
        ));
    }
    if !(p.alpha > 0.0 && p.alpha.is_finite() && p.beta.is_finite()) {
        return Err(Error::param(
            OP,
            format!(
                "alpha {} must be positive and beta {} finite",
                p.alpha, p.beta
            ),
        ));
    }
    let f = p.frequencies(c);
    if scales != [f, 2] {
        return Err(Error::shape(
            OP,
            format!("scales of shape [{f}, 2]"),
            format!("{scales:?}"),
        ));
    }
    Ok([n, p.out_dim, t, v])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_pairs_sum_to_beta_over_the_authors_divisor() {
        let p = Sinusoidal::default();
        let s = p.scales(3);
        assert_eq!(s.shape(), &[64, 2]);
        for k in 0..64 {
            // The reference's divisor (its own definition), which the table must agree with.
            let divisor = mmgcn_reference::sinusoidal_frequency(1000.0, k, 64);
            assert_eq!(p.divisor(k, 64), divisor);
            let want = 100.0 / divisor;
            let got = s.data()[2 * k] as f64 + s.data()[2 * k + 1] as f64;
            assert!((got - want).abs() <= want * 1e-10, "k={k}: {got} vs {want}");
            assert_eq!(s.data()[2 * k].to_bits() & 0xfff, 0, "hi keeps 12 bits");
        }
    }

    #[test]
    fn out_dim_must_fit_the_channels() {
        let err = sinusoidal_shape(
            &[1, 3, 4, 26],
            &[64, 2],
            Sinusoidal {
                out_dim: 100,
                ..Default::default()
            },
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("out_dim 100") && err.contains("3 input channels"),
            "{err}"
        );
    }

    #[test]
    fn a_scales_table_of_another_shape_is_refused() {
        let p = Sinusoidal::default();
        assert!(sinusoidal_shape(&[1, 3, 4, 26], &[64, 2], p).is_ok());
        let err = sinusoidal_shape(&[1, 3, 4, 26], &[32, 2], p)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("scales of shape [64, 2]") && err.contains("[32, 2]"),
            "{err}"
        );
    }
}
