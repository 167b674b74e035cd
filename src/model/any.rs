//! [`Model`]: whichever of the authors' models a checkpoint holds, behind one load and one
//! forward, so the CLI, the bench and the debug mode need not know which it is.

use mmgcn_reference::HostTensor;

use super::input::check_motion;
use super::{ModelKind, MotionEncoder, Pgcn, Taps, Tfgcn};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::graph::Graph;
use crate::weights::WeightFile;

/// A whole model, loaded from every name of a checkpoint.
// One per process, never moved in a hot path: boxing the larger variant buys nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum Model<B: Backend> {
    Pgcn(Pgcn<B>),
    Tfgcn(Tfgcn<B>),
}

impl<B: Backend> Model<B> {
    /// Loads the model `file` holds. With `want`, a checkpoint of another kind is an error
    /// naming both. MMGCN is refused for now: its image branch is not built yet.
    pub fn load(file: &WeightFile, b: &B, graph: &Graph, want: Option<ModelKind>) -> Result<Self> {
        let kind = ModelKind::recognise(file)?;
        if let Some(want) = want.filter(|w| *w != kind) {
            return Err(Error::Invalid {
                what: file.origin().to_string(),
                message: format!("holds a {kind} checkpoint, but {want} was asked for"),
            });
        }
        match kind {
            ModelKind::Pgcn => Ok(Self::Pgcn(Pgcn::load(file, b, graph)?)),
            ModelKind::Tfgcn => Ok(Self::Tfgcn(Tfgcn::load(file, b, graph)?)),
            ModelKind::Mmgcn => Err(Error::Invalid {
                what: file.origin().to_string(),
                message: "holds an MMGCN checkpoint: its whole forward (image encoder, \
                          refinement, fusion) is not implemented yet; `mmgcn info --weights` \
                          validates its motion encoder"
                    .into(),
            }),
        }
    }

    pub fn kind(&self) -> ModelKind {
        match self {
            Self::Pgcn(_) => ModelKind::Pgcn,
            Self::Tfgcn(_) => ModelKind::Tfgcn,
        }
    }

    fn motion(&self) -> &MotionEncoder<B> {
        match self {
            Self::Pgcn(m) => &m.motion,
            Self::Tfgcn(m) => &m.motion,
        }
    }

    /// Graph nodes the checkpoint was trained on (from `data_bn`).
    pub fn nodes(&self) -> usize {
        self.motion().data_bn.nodes
    }

    /// Output classes.
    pub fn classes(&self) -> usize {
        match self {
            Self::Pgcn(m) => m.head.classes,
            Self::Tfgcn(m) => m.classifier.classes,
        }
    }

    /// motion (N, 3, T, V, 1) already on the backend -> logits (N, classes, T). Taps get every
    /// named intermediate, in forward order.
    pub fn forward(
        &self,
        b: &B,
        motion: &B::Tensor,
        taps: &mut Taps<B::Tensor>,
    ) -> Result<B::Tensor> {
        match self {
            Self::Pgcn(m) => m.forward(b, motion, taps),
            Self::Tfgcn(m) => m.forward(b, motion, taps),
        }
    }

    /// Checks a host window (shape, node count, finiteness), uploads it, runs the forward and
    /// downloads the logits (N, classes, T).
    pub fn run(&self, b: &B, motion: &HostTensor) -> Result<HostTensor> {
        let motion = b.upload(&check_motion(motion, self.nodes())?)?;
        let logits = self.forward(b, &motion, &mut Taps::none())?;
        b.download(&logits)
    }
}
