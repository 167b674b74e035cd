//! MMGCN (`Model` of `model/mmgcn.py`): the paper's model. Motion at 30 fps through TFGCN's
//! encoder and decoder (resized to (T, 1)); camera frames at 1 fps through the image encoder;
//! the temporal feature refinement (sinusoidal encoding of the coordinates pooled onto the
//! image cells, concatenated with the image features, bottlenecks and pyramid pooling out to
//! (T, 1), an untrained LayerNorm); late fusion by concatenation; the classifier; the fixed
//! Gaussian smoothing.
//!
//! The paper's encoding variant is recognised from the checkpoint: a `pose_projection`
//! 1x1 conv (Cp, Ce, 1, 1) with bias maps the Ce-wide encoding (768 in the paper, 384 in the
//! authors' code, which has no such conv) to Cp (512) channels before the refinement.

use super::classifier::{Classifier, GaussianSmoothing};
use super::decoder::{Decoder, GlobalFeatureExtractor, TFGCN_BINS};
use super::image::ImageEncoder;
use super::layers::{Conv, load_stored};
use super::{ModelKind, MotionEncoder, Taps, built, reader_for};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::graph::Graph;
use crate::ops::Activation;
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
    /// The paper's 1x1 conv from the encoding's width to the refinement's pose channels.
    pub projection: Option<Conv<B>>,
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
        // Pooling and the 1x1 conv are both linear (and each pooling bin's weights sum to 1,
        // so the bias passes through): projecting the Ti x cells pooled columns equals the
        // paper's projecting all T x V, at a fraction of the work.
        let pose = match &self.projection {
            Some(p) => p.forward(b, &pose, None)?,
            None => pose,
        };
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
        let projection = if r.contains("pose_projection.weight") {
            load_stored(
                &mut r,
                b,
                ("pose_projection", true, None),
                1,
                Activation::None,
            )?
        } else {
            None
        };
        // The pose encoding's width is not stored: it is what the extractor's input has
        // beyond the image features, or what the projection takes.
        let mut pose = None;
        if let (Some(image), Some(extractor)) = (&image, &extractor) {
            let (total, img) = (extractor.in_channels(), image.out_channels);
            let rest = total.checked_sub(img).filter(|&d| d > 0);
            let (name, width, want) = match &projection {
                Some(p) => {
                    let (cin, cout) = p.widths();
                    if rest != Some(cout) {
                        r.invalid(
                            "pose_projection.weight",
                            format!(
                                "gives {cout} channels, but image_extractor.res.weight takes \
                                 {total}, of which the image encoder gives {img}"
                            ),
                        );
                    }
                    ("pose_projection.weight", Some(cin), "takes")
                }
                None => (
                    "image_extractor.res.weight",
                    rest,
                    "leaves beyond the image's",
                ),
            };
            match width {
                Some(d) if d % 6 == 0 => {
                    pose = Some(Sinusoidal {
                        out_dim: d,
                        ..Sinusoidal::default()
                    })
                }
                _ => r.invalid(
                    name,
                    format!(
                        "{want} {width:?} channels: the sinusoidal encoding's width must be a \
                         positive multiple of 6 (the image encoder gives {img}, the extractor \
                         takes {total})"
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
                projection,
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
