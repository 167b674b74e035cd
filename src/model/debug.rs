//! The debug mode: one checkpoint and one input through two backends, every named
//! intermediate compared in forward order, and the first layer beyond tolerance named. A
//! mismatch anywhere in the model is then found in one run instead of by bisection.

use std::fmt;

use mmgcn_reference::{ErrorStats, HostTensor};

use super::{Model, Taps, check_image, check_motion};
use crate::backend::Backend;
use crate::error::Result;
use crate::io::safetensors::WeightFile;
use crate::layout::Layout;

/// A layer is beyond tolerance when its max-abs difference exceeds
/// `abs + rel * max|reference|` (or any value is non-finite where the reference is not).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tolerance {
    pub abs: f64,
    pub rel: f64,
}

impl Default for Tolerance {
    /// f32 against the f64-accumulating reference through ~40 layers stays below 1e-5 of each
    /// layer's largest value on the golden fixtures; 1e-4 leaves a margin of ten, and a real
    /// defect (a wrong tap, index or padding) is off by far more.
    fn default() -> Self {
        Self {
            abs: 1e-6,
            rel: 1e-4,
        }
    }
}

impl Tolerance {
    /// The default for an executor that stores `precision`: [`Tolerance::default`] for f32;
    /// for f16, 1e-2 of each layer's largest value, the bound the f16 path's logits are held
    /// to (each stored value is off by up to 4.9e-4, and ~40 layers add and amplify that).
    pub fn for_precision(precision: crate::device::Precision) -> Self {
        match precision {
            crate::device::Precision::F32 => Self::default(),
            crate::device::Precision::F16 => Self {
                abs: 1e-6,
                rel: 1e-2,
            },
        }
    }

    pub fn allows(&self, e: &ErrorStats) -> bool {
        e.non_finite == 0 && e.max_abs <= self.abs + self.rel * e.ref_max_abs
    }
}

/// One compared intermediate.
#[derive(Clone, Debug)]
pub struct LayerDiff {
    pub name: String,
    pub shape: Vec<usize>,
    pub error: ErrorStats,
    pub within: bool,
}

/// Every tapped layer plus the logits, in forward order.
#[derive(Clone, Debug)]
pub struct Comparison {
    pub tested: String,
    pub reference: String,
    pub tolerance: Tolerance,
    pub layers: Vec<LayerDiff>,
}

impl Comparison {
    /// The first layer beyond tolerance: where to look.
    pub fn first_beyond(&self) -> Option<&LayerDiff> {
        self.layers.iter().find(|l| !l.within)
    }
}

impl fmt::Display for Comparison {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{} against {} (tolerance: max abs <= {:.1e} + {:.1e} x max|ref|)",
            self.tested, self.reference, self.tolerance.abs, self.tolerance.rel
        )?;
        writeln!(
            f,
            "  {:<36} {:>20} {:>10} {:>10} {:>10}",
            "layer", "shape", "max abs", "max|ref|", "rel"
        )?;
        for l in &self.layers {
            writeln!(
                f,
                "  {:<36} {:>20} {:>10.3e} {:>10.3e} {:>10.3e}{}",
                l.name,
                format!("{:?}", l.shape),
                l.error.max_abs,
                l.error.ref_max_abs,
                l.error.rel,
                if l.within { "" } else { "  <- beyond" }
            )?;
        }
        match self.first_beyond() {
            Some(l) => write!(
                f,
                "first layer beyond tolerance: `{}` ({}); the layers before it agree",
                l.name, l.error
            ),
            None => write!(f, "every layer within tolerance"),
        }
    }
}

/// Loads `file` on `tested` and on `reference`, runs `motion` through both, and compares
/// every intermediate the model taps (and the logits, last).
pub fn compare_backends<T: Backend, R: Backend>(
    file: &WeightFile,
    layout: Option<&Layout>,
    (motion, image): (&HostTensor, Option<&HostTensor>),
    tested: &T,
    reference: &R,
    tolerance: Tolerance,
) -> Result<Comparison> {
    let a = Model::load(file, tested, layout, None)?;
    let b = Model::load(file, reference, layout, None)?;
    compare_models((&a, tested), (&b, reference), (motion, image), tolerance)
}

/// [`compare_backends`] for models already loaded (they may differ: that is how a test shows
/// the first differing layer is the one named).
pub fn compare_models<T: Backend, R: Backend>(
    (a, tested): (&Model<T>, &T),
    (b, reference): (&Model<R>, &R),
    (motion, image): (&HostTensor, Option<&HostTensor>),
    tolerance: Tolerance,
) -> Result<Comparison> {
    let motion = check_motion(motion, a.layout())?;
    if let Some(image) = image {
        check_image(image, motion.shape()[0])?;
    }
    let (mut ta, mut tb) = (Taps::all(), Taps::all());
    let (ia, ib) = (
        image.map(|i| tested.upload(i)).transpose()?,
        image.map(|i| reference.upload(i)).transpose()?,
    );
    let la = a.forward(tested, &tested.upload_f32(&motion)?, ia.as_ref(), &mut ta)?;
    let lb = b.forward(
        reference,
        &reference.upload_f32(&motion)?,
        ib.as_ref(),
        &mut tb,
    )?;
    ta.tensors.push(("logits".into(), la));
    tb.tensors.push(("logits".into(), lb));
    let mut layers = Vec::with_capacity(ta.tensors.len());
    for (name, t) in &ta.tensors {
        // Both run the same model code, so every tap exists on both sides.
        let Some(r) = tb.get(name) else { continue };
        let (got, want) = (tested.download(t)?, reference.download(r)?);
        // Same code on both sides gives the same shapes; if not, that is the defect.
        let error = if got.shape() == want.shape() {
            ErrorStats::between(got.data(), want.data())
        } else {
            ErrorStats {
                max_abs: f64::INFINITY,
                rel: f64::INFINITY,
                worst_index: 0,
                ref_max_abs: 0.0,
                non_finite: 0,
            }
        };
        layers.push(LayerDiff {
            name: name.clone(),
            shape: got.shape().to_vec(),
            within: tolerance.allows(&error),
            error,
        });
    }
    Ok(Comparison {
        tested: tested.describe(),
        reference: reference.describe(),
        tolerance,
        layers,
    })
}
