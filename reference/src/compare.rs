//! How far one tensor is from another.

use std::fmt;

use crate::Element;

/// Max-abs error, relative error `||a - b|| / ||b||`, and where the worst element is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorStats {
    pub max_abs: f64,
    pub rel: f64,
    pub worst_index: usize,
    /// Largest |b|: puts max_abs in scale.
    pub ref_max_abs: f64,
    /// Elements that are NaN or infinite in `a` where `b` is finite.
    pub non_finite: usize,
}

impl ErrorStats {
    /// Compares `got` with `want` (f32 or f64 each), which must have the same length.
    pub fn between<A: Element, B: Element>(got: &[A], want: &[B]) -> Self {
        assert_eq!(got.len(), want.len(), "ErrorStats: lengths differ");
        let (mut max_abs, mut worst_index, mut diff2, mut ref2, mut ref_max, mut non_finite) =
            (0.0f64, 0, 0.0f64, 0.0f64, 0.0f64, 0);
        for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
            let (g, w) = (g.to_f64(), w.to_f64());
            if !g.is_finite() && w.is_finite() {
                non_finite += 1;
                max_abs = f64::INFINITY;
                worst_index = i;
                continue;
            }
            let d = (g - w).abs();
            if d > max_abs {
                max_abs = d;
                worst_index = i;
            }
            diff2 += d * d;
            ref2 += w * w;
            ref_max = ref_max.max(w.abs());
        }
        let rel = if non_finite > 0 {
            f64::INFINITY
        } else if ref2 > 0.0 {
            (diff2 / ref2).sqrt()
        } else {
            diff2.sqrt()
        };
        Self {
            max_abs,
            rel,
            worst_index,
            ref_max_abs: ref_max,
            non_finite,
        }
    }
}

impl fmt::Display for ErrorStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "max abs {:.3e} (at {}, |ref| max {:.3e}), rel {:.3e}",
            self.max_abs, self.worst_index, self.ref_max_abs, self.rel
        )?;
        if self.non_finite > 0 {
            write!(f, ", {} non-finite", self.non_finite)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_by_hand() {
        let s = ErrorStats::between(&[1.0f32, 2.5, 3.0], &[1.0f32, 2.0, 3.0]);
        assert_eq!(s.max_abs, 0.5);
        assert_eq!(s.worst_index, 1);
        assert!((s.rel - 0.5 / 14f64.sqrt()).abs() < 1e-12);
        let s = ErrorStats::between(&[f32::NAN], &[1.0f64]);
        assert_eq!(s.non_finite, 1);
        assert!(s.max_abs.is_infinite());
    }
}
