//! [`Model`]: whichever of the authors' models a checkpoint holds, behind one load and one
//! forward, so the CLI, the bench and the debug mode need not know which it is.

use mmgcn_reference::HostTensor;

use super::encoder::{DataNorm, Encoder};
use super::input::{check_image, check_motion};
use super::{Mmgcn, ModelKind, Pgcn, Taps, Tfgcn};
use crate::backend::Backend;
use crate::error::{Error, LimitKind, Result};
use crate::graph::Graph;
use crate::weights::WeightFile;

/// A whole model, loaded from every name of a checkpoint.
// One per process, never moved in a hot path: boxing the larger variants buys nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum Model<B: Backend> {
    Pgcn(Pgcn<B>),
    Tfgcn(Tfgcn<B>),
    Mmgcn(Mmgcn<B>),
}

impl<B: Backend> Model<B> {
    /// Loads the model `file` holds. With `want`, a checkpoint of another kind is an error
    /// naming both.
    pub fn load(file: &WeightFile, b: &B, graph: &Graph, want: Option<ModelKind>) -> Result<Self> {
        let kind = ModelKind::recognise(file)?;
        if let Some(want) = want.filter(|w| *w != kind) {
            return Err(Error::Invalid {
                what: file.origin().to_string(),
                message: format!("holds a {kind} checkpoint, but {want} was asked for"),
            });
        }
        Ok(match kind {
            ModelKind::Pgcn => Self::Pgcn(Pgcn::load(file, b, graph)?),
            ModelKind::Tfgcn => Self::Tfgcn(Tfgcn::load(file, b, graph)?),
            ModelKind::Mmgcn => Self::Mmgcn(Mmgcn::load(file, b, graph)?),
        })
    }

    pub fn kind(&self) -> ModelKind {
        match self {
            Self::Pgcn(_) => ModelKind::Pgcn,
            Self::Tfgcn(_) => ModelKind::Tfgcn,
            Self::Mmgcn(_) => ModelKind::Mmgcn,
        }
    }

    /// Whether the forward takes camera frames as well as motion.
    pub fn takes_images(&self) -> bool {
        matches!(self, Self::Mmgcn(_))
    }

    /// data_bn, which every model has.
    pub fn data_bn(&self) -> &DataNorm<B> {
        match self {
            Self::Pgcn(m) => &m.motion.data_bn,
            Self::Tfgcn(m) => &m.motion.data_bn,
            Self::Mmgcn(m) => &m.data_bn,
        }
    }

    /// The ten-unit graph encoder (an MMGCN with early fusion has none).
    pub fn encoder(&self) -> Option<&Encoder<B>> {
        match self {
            Self::Pgcn(m) => Some(&m.motion.encoder),
            Self::Tfgcn(m) => Some(&m.motion.encoder),
            Self::Mmgcn(m) => m.encoder.as_ref(),
        }
    }

    /// Graph nodes the checkpoint was trained on (from `data_bn`).
    pub fn nodes(&self) -> usize {
        self.data_bn().nodes
    }

    /// Output classes.
    pub fn classes(&self) -> usize {
        match self {
            Self::Pgcn(m) => m.head.classes,
            Self::Tfgcn(m) => m.classifier.classes,
            Self::Mmgcn(m) => m.classifier.classes,
        }
    }

    /// motion (N, 3, T, V, 1), and for MMGCN image (N, 3, Ti, H, W), already on the backend
    /// -> logits (N, classes, T). Taps get every named intermediate, in forward order.
    pub fn forward(
        &self,
        b: &B,
        motion: &B::Tensor,
        image: Option<&B::Tensor>,
        taps: &mut Taps<B::Tensor>,
    ) -> Result<B::Tensor> {
        b.scoped(|| self.forward_here(b, motion, image, taps))
    }

    fn forward_here(
        &self,
        b: &B,
        motion: &B::Tensor,
        image: Option<&B::Tensor>,
        taps: &mut Taps<B::Tensor>,
    ) -> Result<B::Tensor> {
        match (self, image) {
            (Self::Pgcn(m), None) => m.forward(b, motion, taps),
            (Self::Tfgcn(m), None) => m.forward(b, motion, taps),
            (Self::Mmgcn(m), Some(image)) => m.forward(b, motion, image, taps),
            (Self::Mmgcn(_), None) => Err(Error::Invalid {
                what: "image".into(),
                message: "MMGCN needs camera frames (N, 3, Ti, H, W) as well as motion".into(),
            }),
            (_, Some(_)) => Err(Error::Invalid {
                what: "image".into(),
                message: format!("given, but {} takes motion only", self.kind()),
            }),
        }
    }

    /// Checks host windows (shapes, node count, finiteness), uploads them, runs the forward
    /// and downloads the logits (N, classes, T). Windows whose tensors would not fit one
    /// storage binding together go through in smaller groups.
    pub fn run(
        &self,
        b: &B,
        motion: &HostTensor,
        image: Option<&HostTensor>,
    ) -> Result<HostTensor> {
        let motion = check_motion(motion, self.nodes())?;
        let n = motion.shape()[0];
        if let Some(image) = image {
            check_image(image, n)?;
        }
        if let (Self::Mmgcn(m), Some(image), Some(limit)) = (self, image, b.max_binding_bytes()) {
            let s = image.shape();
            let (peak, at, _) = m.image.peak([s[2], s[3], s[4]])?;
            let per = peak as u64 * 4;
            if per > limit {
                return Err(Error::Invalid {
                    what: "image".into(),
                    message: format!(
                        "one window of {} frames of {}x{} makes a tensor of {per} bytes at {at}, \
                         over the adapter's storage-binding limit of {limit} bytes; use fewer \
                         or smaller frames, or an adapter with a larger limit",
                        s[2], s[3], s[4]
                    ),
                });
            }
        }
        self.run_grouped(b, &motion, image)
    }

    /// Runs the windows together, or, when some tensor would not fit one storage binding,
    /// in halves (recursively): windows are independent, so the logits are the same.
    fn run_grouped(
        &self,
        b: &B,
        motion: &HostTensor,
        image: Option<&HostTensor>,
    ) -> Result<HostTensor> {
        let n = motion.shape()[0];
        match self.run_checked(b, motion, image) {
            Err(Error::Limit {
                kind: LimitKind::StorageBinding,
                ..
            }) if n > 1 => {
                b.flush_recorded()?;
                let half = n / 2;
                let mut parts = Vec::with_capacity(2);
                for (start, len) in [(0, half), (half, n - half)] {
                    let m = motion.batch(start, len);
                    let i = image.map(|i| i.batch(start, len));
                    parts.push(self.run_grouped(b, &m, i.as_ref())?);
                }
                Ok(concat_windows(&parts))
            }
            other => other,
        }
    }

    fn run_checked(
        &self,
        b: &B,
        motion: &HostTensor,
        image: Option<&HostTensor>,
    ) -> Result<HostTensor> {
        // Coordinates in f32 whatever the executor stores (see `DataNorm::forward`).
        let motion = b.upload_f32(motion)?;
        let image = image.map(|i| b.upload(i)).transpose()?;
        let logits = self.forward(b, &motion, image.as_ref(), &mut Taps::none())?;
        b.download(&logits)
    }
}

/// Tensors of equal trailing shape, one after the other along N.
fn concat_windows(parts: &[HostTensor]) -> HostTensor {
    let mut shape = parts[0].shape().to_vec();
    shape[0] = parts.iter().map(|p| p.shape()[0]).sum();
    HostTensor::new(
        shape,
        parts
            .iter()
            .flat_map(|p| p.data().iter().copied())
            .collect(),
    )
}
