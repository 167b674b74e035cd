//! TFGCN (`Model` of `model/tfgcn.py`): data_bn -> encoder -> decoder at (T, V) -> classifier.

use super::classifier::Classifier;
use super::decoder::Decoder;
use super::{ModelKind, MotionEncoder, Taps, built, reader_for};
use crate::backend::Backend;
use crate::error::Result;
use crate::io::safetensors::WeightFile;
use crate::layout::Layout;

#[derive(Clone, Debug)]
pub struct Tfgcn<B: Backend> {
    pub motion: MotionEncoder<B>,
    pub decoder: Decoder<B>,
    pub classifier: Classifier<B>,
}

impl<B: Backend> Tfgcn<B> {
    /// Loads every name of a TFGCN checkpoint; anything missing, misshapen or unused is an
    /// error listing all of them.
    pub fn load(file: &WeightFile, b: &B, layout: &Layout) -> Result<Self> {
        let mut r = reader_for(file, ModelKind::Tfgcn)?;
        let motion = MotionEncoder::read(&mut r, b, ModelKind::Tfgcn, layout)?;
        let decoder = Decoder::load(&mut r, b, "decoder")?;
        let classifier = Classifier::load(&mut r, b, "classifier")?;
        r.finish()?;
        let parts = motion.zip(decoder).zip(classifier);
        built(
            file,
            parts.map(|((motion, decoder), classifier)| Self {
                motion,
                decoder,
                classifier,
            }),
        )
    }

    /// motion (N, C, T, V, 1) -> logits (N, classes, T).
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
