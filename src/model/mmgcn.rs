//! MMGCN (`Model` of `model/mmgcn.py`): the paper's model. Motion at 30 fps through TFGCN's
//! encoder and decoder (resized to (T, 1)); camera frames at 1 fps through the image encoder;
//! the temporal feature refinement (sinusoidal encoding of the coordinates pooled onto the
//! image cells, concatenated with the image features, bottlenecks and pyramid pooling out to
//! (T, 1), an untrained LayerNorm); late fusion by concatenation; the classifier; the fixed
//! Gaussian smoothing.

use super::classifier::{Classifier, GaussianSmoothing};
use super::decoder::{Decoder, GlobalFeatureExtractor, TFGCN_BINS};
use super::image::ImageEncoder;
use super::{ModelKind, MotionEncoder, Taps, built, reader_for};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::graph::Graph;
use crate::ops::encoding::Sinusoidal;
use crate::weights::WeightFile;

/// The refinement upsamples from Ti frames to T: more frames than that has no meaning there.
fn too_many_frames(ti: usize, t: usize) -> Error {
    Error::Invalid {
        what: "image".into(),
        message: format!(
            "{ti} sampled frames for a window of T = {t}: the refinement needs fewer frames \
             than T (1 fps against 30 fps)"
        ),
    }
}

/// LayerNorm's eps (PyTorch's default; the layer is built inside forward).
pub const LAYER_NORM_EPS: f64 = 1e-5;

/// The refinement branch: pose encoding + image features -> (N, C, T, 1), normalised.
#[derive(Clone, Debug)]
pub struct Refinement<B: Backend> {
    pub pose: Sinusoidal,
    scales: B::Tensor,
    extractor: GlobalFeatureExtractor<B>,
}

impl<B: Backend> Refinement<B> {
    /// x (N, 3, T, V) after data_bn, features (N, Ci, Ti, H, W) -> (N, C, T, 1).
    pub fn forward(
        &self,
        b: &B,
        x: &B::Tensor,
        features: &B::Tensor,
        taps: &mut Taps<B::Tensor>,
    ) -> Result<B::Tensor> {
        let xs = b.shape(x).to_vec();
        let fs = b.shape(features).to_vec();
        let (n, t) = (xs[0], xs[2]);
        let (ci, ti, cells) = (fs[1], fs[2], fs[3] * fs[4]);
        // The authors add the residual after upsampling it from Ti to T; Ti >= T has no
        // meaning there (it would not even broadcast).
        if ti >= t && !(ti == t && cells == 1) {
            return Err(too_many_frames(ti, t));
        }
        // x and the scales are f32 in an f16 context (the argument x * scale needs it); the
        // encoding, within [-1, 1], is then stored as the context stores.
        let pose = b.to_storage(&b.sinusoidal_encoding(x, &self.scales, self.pose)?)?;
        taps.record("pose_encoder", &pose);
        let pose = b.adaptive_avg_pool(&pose, ti, cells)?;
        let image = b.reshape(features, &[n, ci, ti, cells])?;
        let y = b.concat_channels(&[&image, &pose])?;
        let y = self.extractor.forward(b, &y, Some((t, 1)), taps)?;
        b.layer_norm(&y, LAYER_NORM_EPS)
    }
}

#[derive(Clone, Debug)]
pub struct Mmgcn<B: Backend> {
    pub motion: MotionEncoder<B>,
    pub decoder: Decoder<B>,
    pub image: ImageEncoder<B>,
    pub refinement: Refinement<B>,
    pub classifier: Classifier<B>,
    pub smoothing: GaussianSmoothing<B>,
}

impl<B: Backend> Mmgcn<B> {
    /// Loads every name of an MMGCN checkpoint except `task_head.*`, the auxiliary task
    /// classifier, which is not part of the segmentation output and is not run.
    pub fn load(file: &WeightFile, b: &B, graph: &Graph) -> Result<Self> {
        let mut r = reader_for(file, ModelKind::Mmgcn)?;
        let motion = MotionEncoder::read(&mut r, b, ModelKind::Mmgcn, graph)?;
        let decoder = Decoder::load(&mut r, b, "decoder1")?;
        let image = ImageEncoder::load(&mut r, b, "image_encoder")?;
        // The refinement pools its image cells to one column (`num_point = 1`).
        let extractor =
            GlobalFeatureExtractor::load(&mut r, b, "image_extractor", &TFGCN_BINS, Some(1))?;
        let classifier = Classifier::load(&mut r, b, "classifier")?;
        r.skip_prefix("task_head");
        // The pose encoding's width is not stored: it is what the extractor's input has
        // beyond the image features.
        let mut pose = None;
        if let (Some(image), Some(extractor)) = (&image, &extractor) {
            let (total, img) = (extractor.in_channels(), image.out_channels);
            match total.checked_sub(img) {
                Some(d) if d > 0 && d % 6 == 0 => {
                    pose = Some(Sinusoidal {
                        out_dim: d,
                        ..Sinusoidal::default()
                    })
                }
                _ => r.invalid(
                    "image_extractor.res.weight",
                    format!(
                        "takes {total} channels, the image encoder gives {img}: the rest must be \
                         the sinusoidal encoding's width, a positive multiple of 6"
                    ),
                ),
            }
        }
        r.finish()?;
        let classes = classifier.as_ref().map_or(0, |c| c.classes);
        let parts = (|| Some((motion?, decoder?, image?, extractor?, classifier?, pose?)))();
        let (motion, decoder, image, extractor, classifier, pose) = built(file, parts)?;
        Ok(Self {
            refinement: Refinement {
                scales: b.upload_f32(&pose.scales(3))?,
                pose,
                extractor,
            },
            smoothing: GaussianSmoothing::new(b, classes)?,
            motion,
            decoder,
            image,
            classifier,
        })
    }

    /// motion (N, 3, T, V, 1), image (N, 3, Ti, H, W) -> logits (N, classes, T), smoothed.
    pub fn forward(
        &self,
        b: &B,
        motion: &B::Tensor,
        image: &B::Tensor,
        taps: &mut Taps<B::Tensor>,
    ) -> Result<B::Tensor> {
        let s = b.shape(motion).to_vec();
        let (n, t) = (s[0], s[2]);
        // More frames than T fails in the refinement anyway: say so before the image encoder.
        if let Some(&ti) = b.shape(image).get(2).filter(|&&ti| ti > t) {
            return Err(too_many_frames(ti, t));
        }
        let x = self.motion.data_bn.forward(b, motion)?;
        taps.record("data_bn", &x);
        let features = self.image.forward(b, image, taps)?;
        let refined = self.refinement.forward(b, &x, &features, taps)?;
        let encoded = self.motion.encoder.forward(b, &x, taps)?;
        let decoded = self.decoder.forward(b, &encoded.c3, (t, 1), taps)?;
        let fused = b.concat_channels(&[&decoded, &refined])?;
        taps.record("in.classifier", &fused);
        let y = self.classifier.forward(b, &fused, taps)?;
        let logits = self.smoothing.forward(b, &y)?;
        b.reshape(&logits, &[n, self.classifier.classes, t])
    }
}
