//! TFGCN (`Model` of `model/tfgcn.py`): data_bn -> encoder -> decoder at (T, V) -> classifier.

use super::classifier::Classifier;
use super::decoder::Decoder;
use super::{ModelKind, MotionEncoder, Taps};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::graph::Graph;
use crate::weights::{WeightFile, WeightReader};

#[derive(Clone, Debug)]
pub struct Tfgcn<B: Backend> {
    pub motion: MotionEncoder<B>,
    pub decoder: Decoder<B>,
    pub classifier: Classifier<B>,
}

impl<B: Backend> Tfgcn<B> {
    /// Loads every name of a TFGCN checkpoint; anything missing, misshapen or unused is an
    /// error listing all of them.
    pub fn load(file: &WeightFile, b: &B, graph: &Graph) -> Result<Self> {
        let kind = ModelKind::recognise(file)?;
        if kind != ModelKind::Tfgcn {
            return Err(Error::Invalid {
                what: file.origin().to_string(),
                message: format!("holds a {kind} checkpoint, not TFGCN"),
            });
        }
        let mut r = WeightReader::new(file);
        let motion = MotionEncoder::read(&mut r, b, kind, graph)?;
        let decoder = Decoder::load(&mut r, b, "decoder")?;
        let classifier = Classifier::load(&mut r, b, "classifier")?;
        r.finish()?;
        match (motion, decoder, classifier) {
            (Some(motion), Some(decoder), Some(classifier)) => Ok(Self {
                motion,
                decoder,
                classifier,
            }),
            _ => Err(Error::Invalid {
                what: file.origin().to_string(),
                message: "the model could not be built".into(),
            }),
        }
    }

    /// motion (N, 3, T, V, 1) -> logits (N, classes, T).
    pub fn forward(
        &self,
        b: &B,
        motion: &B::Tensor,
        taps: &mut Taps<B::Tensor>,
    ) -> Result<B::Tensor> {
        let s = b.shape(motion).to_vec();
        let out = self.motion.forward(b, motion, taps)?;
        let (t, v) = (s[2], s[3]);
        let y = self.decoder.forward(b, &out.c3, (t, v), taps)?;
        let logits = self.classifier.forward(b, &y, taps)?;
        b.reshape(&logits, &[s[0], self.classifier.classes, t])
    }
}
