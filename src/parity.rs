//! How far an executor's output may be from the float64 reference: one source for the golden
//! tests, `mmgcn forward`'s check of an input's stored `logits`, and the benchmarks.

use std::path::Path;

pub use crate::io::golden::golden_record;
use crate::io::golden::torch_logits_error;

use crate::ErrorStats;
use crate::device::Precision;

/// On a golden case: the max-abs error of a tensor at most this many times PyTorch's own
/// float32 error on the same case and tensor (recorded in the JSON beside each fixture).
pub const GOLDEN_RATIO: f64 = 4.0;

/// [`GOLDEN_RATIO`] in f16's units: also times the ratio of the two formats' unit roundoffs,
/// 2^-11 / 2^-24 = 2^13. To first order a forward's rounding error is the sum of each
/// rounding's, amplified by the layers after it; the amplification is the case's own (its
/// conditioning, which PyTorch's f32 error measures), the roundings scale with the unit
/// roundoff.
pub const GOLDEN_RATIO_F16: f64 = GOLDEN_RATIO * 8192.0;

/// Without a golden case's record: the relative error (and max abs over the logits' largest
/// magnitude) an f32 executor's logits may have.
pub const LOGITS_REL_F32: f64 = 1e-3;

/// [`LOGITS_REL_F32`] for f16 storage (whole random-weight models, 120 frames deep).
pub const LOGITS_REL_F16: f64 = 5e-2;

/// The golden ratio for `precision`.
pub fn golden_ratio(precision: Precision) -> f64 {
    match precision {
        Precision::F32 => GOLDEN_RATIO,
        Precision::F16 => GOLDEN_RATIO_F16,
    }
}

/// The relative bound on logits for `precision` when no golden record exists.
pub fn logits_rel(precision: Precision) -> f64 {
    match precision {
        Precision::F32 => LOGITS_REL_F32,
        Precision::F16 => LOGITS_REL_F16,
    }
}

/// What a comparison is held to.
#[derive(Clone, Debug, PartialEq)]
pub enum Bound {
    /// Max abs at most `ratio` x PyTorch's float32 error `torch` (a golden case).
    Golden { torch: f64, ratio: f64 },
    /// Relative error at most `rel`, and max abs at most `rel` x the reference's largest
    /// magnitude.
    Relative { rel: f64 },
}

impl Bound {
    /// The golden bound from the JSON beside a fixture's `NAME.io.safetensors` (`NAME.json`,
    /// its `torch_float32_vs_reference_max_abs_per_tensor.logits`), else the relative one.
    pub fn for_logits_of(input: &Path, precision: Precision) -> Self {
        match golden_record(input).and_then(|json| torch_logits_error(&json)) {
            Some(torch) => Bound::Golden {
                torch,
                ratio: golden_ratio(precision),
            },
            None => Bound::Relative {
                rel: logits_rel(precision),
            },
        }
    }

    /// None when `e` is within the bound; else how many times the bound it is.
    pub fn excess(&self, e: &ErrorStats) -> Option<f64> {
        if e.non_finite > 0 {
            return Some(f64::INFINITY);
        }
        let times = match *self {
            Bound::Golden { torch, ratio } => e.max_abs / (ratio * torch),
            Bound::Relative { rel } => {
                (e.rel / rel).max(e.max_abs / (rel * e.ref_max_abs.max(1e-12)))
            }
        };
        (times > 1.0).then_some(times)
    }
}

impl std::fmt::Display for Bound {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Bound::Golden { torch, ratio } => write!(
                f,
                "max abs <= {ratio} x PyTorch's float32 error {torch:.3e} = {:.3e} (the golden \
                 tests' bound)",
                ratio * torch
            ),
            Bound::Relative { rel } => write!(
                f,
                "relative error <= {rel:.0e} and max abs <= {rel:.0e} x the logits' largest \
                 magnitude"
            ),
        }
    }
}
