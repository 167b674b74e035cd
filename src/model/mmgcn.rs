//! MMGCN (`Model` of `model/mmgcn.py`): the paper's model. Motion at 30 fps through TFGCN's
//! encoder and decoder (resized to (T, 1)); camera frames at 1 fps through the image encoder;
//! the temporal feature refinement (sinusoidal encoding of the coordinates pooled onto the
//! image cells, concatenated with the image features, bottlenecks and pyramid pooling out to
//! (T, 1), an untrained LayerNorm); late fusion by concatenation; the classifier; the fixed
//! Gaussian smoothing.
//!
//! The paper's variants, which the authors' code lacks, are recognised from the checkpoint
//! (`training/mmgcn.py` defines them under the same names):
//! - the encoding: a `pose_projection` 1x1 conv (Cp, Ce, 1, 1) with bias maps the Ce-wide
//!   encoding (768 in the paper, 384 in the authors' code, which has no such conv) to Cp
//!   (512) channels before the refinement;
//! - the fusion ([`Fusion`]): no `decoder1.*` means one stream, the refinement's, into the
//!   classifier, fed the graph encoder's features (mid, `motion_encoder.*` present) or the
//!   raw coordinates (early, no graph network at all) instead of the sinusoidal encoding.

use super::classifier::{Classifier, GaussianSmoothing};
use super::decoder::{Decoder, GlobalFeatureExtractor, TFGCN_BINS};
use super::encoder::{DataNorm, Encoder};
use super::image::ImageEncoder;
use super::layers::{Conv, load_stored};
use super::{ModelKind, Taps, built, reader_for};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::io::safetensors::{WeightFile, WeightReader};
use crate::layout::Layout;
use crate::ops::Activation;
use crate::ops::encoding::Sinusoidal;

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

/// Where the motion meets the camera frames: the paper's three strategies as
/// `training/mmgcn.py` reads them (docs/training.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fusion {
    /// The authors' code, the paper's best row ("sinusoidal (middle) + late"): the sinusoidal
    /// encoding fused with the image features in the refinement, and the graph
    /// encoder-decoder's features concatenated with the refinement's before the classifier.
    Late,
    /// The graph encoder's features fused with the image features in the refinement, which
    /// alone feeds the classifier.
    Mid,
    /// The normalised coordinates themselves fused there; no graph network.
    Early,
}

impl std::fmt::Display for Fusion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Fusion::Late => "late (sinusoidal encoding + motion stream)",
            Fusion::Mid => "mid (graph-encoder features)",
            Fusion::Early => "early (raw coordinates)",
        })
    }
}

/// What of the motion the refinement pools onto the image cells.
#[derive(Clone, Debug)]
pub enum MotionInput<B: Backend> {
    /// The sinusoidal encoding, optionally through the paper's 1x1 conv.
    Sinusoidal {
        pose: Sinusoidal,
        scales: B::Tensor,
        projection: Option<Conv<B>>,
    },
    /// The graph encoder's last output (mid fusion).
    Encoded,
    /// data_bn's output (early fusion).
    Raw,
}

/// The refinement branch: motion features + image features -> (N, C, T, 1), normalised.
#[derive(Clone, Debug)]
pub struct Refinement<B: Backend> {
    pub motion: MotionInput<B>,
    extractor: GlobalFeatureExtractor<B>,
}

impl<B: Backend> Refinement<B> {
    /// x (N, C, T, V) after data_bn, the graph encoder's last output (N, Ce, T', V) when
    /// the fusion is mid, features (N, Ci, Ti, H, W) -> (N, C, T, 1).
    pub fn forward(
        &self,
        b: &B,
        x: &B::Tensor,
        encoded: Option<&B::Tensor>,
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
        // Past the pooling everything is Ti x cells positions small, and it is kept in f32
        // whatever the executor stores: the extractor's batch norms rescale pooled
        // averages by their own small spread, which multiplies the rounding of an f16 store.
        let wide = b.widened();
        let pose = match &self.motion {
            MotionInput::Sinusoidal {
                pose,
                scales,
                projection,
            } => {
                // x and the scales are f32 in an f16 context (the argument x * scale needs
                // it); the encoding, within [-1, 1], is then stored as the context stores.
                let enc = b.to_storage(&b.sinusoidal_encoding(x, scales, *pose)?)?;
                taps.record("pose_encoder", &enc);
                let enc = b.to_f32(&b.adaptive_avg_pool(&enc, ti, cells)?)?;
                // Pooling and the 1x1 conv are both linear (and each pooling bin's weights
                // sum to 1, so the bias passes through): projecting the Ti x cells pooled
                // columns equals the paper's projecting all T x V, at a fraction of the work.
                match projection {
                    Some(p) => p.forward(&wide, &enc, None)?,
                    None => enc,
                }
            }
            MotionInput::Encoded => {
                let e = encoded.ok_or_else(|| Error::Invalid {
                    what: "refinement".into(),
                    message: "mid fusion needs the graph encoder's output".into(),
                })?;
                b.to_f32(&b.adaptive_avg_pool(e, ti, cells)?)?
            }
            // data_bn's coordinates are f32 already.
            MotionInput::Raw => b.adaptive_avg_pool(x, ti, cells)?,
        };
        let image = b.to_f32(&b.reshape(features, &[n, ci, ti, cells])?)?;
        let y = wide.concat_channels(&[&image, &pose])?;
        let y = self.extractor.forward(&wide, &y, Some((t, 1)), taps)?;
        b.to_storage(&wide.layer_norm(&y, LAYER_NORM_EPS)?)
    }
}

#[derive(Clone, Debug)]
pub struct Mmgcn<B: Backend> {
    pub fusion: Fusion,
    pub data_bn: DataNorm<B>,
    /// The graph encoder (late and mid fusion).
    pub encoder: Option<Encoder<B>>,
    /// The graph decoder, resized to (T, 1) (late fusion).
    pub decoder: Option<Decoder<B>>,
    pub image: ImageEncoder<B>,
    pub refinement: Refinement<B>,
    pub classifier: Classifier<B>,
    pub smoothing: GaussianSmoothing<B>,
}

impl<B: Backend> Mmgcn<B> {
    /// Loads every name of an MMGCN checkpoint except `task_head.*`, the auxiliary task
    /// classifier, which is not part of the segmentation output and is not run.
    pub fn load(file: &WeightFile, b: &B, layout: &Layout) -> Result<Self> {
        let mut r = reader_for(file, ModelKind::Mmgcn)?;
        let has = |p: &str| file.names().any(|n| n.starts_with(p));
        let fusion = match (has("decoder1."), has("motion_encoder.")) {
            (true, _) => Fusion::Late,
            (false, true) => Fusion::Mid,
            (false, false) => Fusion::Early,
        };
        let data_bn = DataNorm::load(&mut r, b, layout.channels(), layout.num_nodes())?;
        let encoder = match fusion {
            Fusion::Early => None,
            _ => Encoder::load(
                &mut r,
                b,
                ModelKind::Mmgcn,
                ModelKind::Mmgcn.encoder_prefix(),
                &layout.graph().adjacency(),
            )?,
        };
        let decoder = match fusion {
            Fusion::Late => Decoder::load(&mut r, b, "decoder1")?,
            _ => None,
        };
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
        let motion = match (&image, &extractor) {
            (Some(image), Some(extractor)) => {
                let (total, img) = (extractor.in_channels(), image.out_channels);
                let rest = total.checked_sub(img).filter(|&d| d > 0);
                let encoded = encoder.as_ref().map(|e| e.out_channels());
                let c = layout.channels();
                motion_input(
                    &mut r,
                    b,
                    fusion,
                    rest,
                    encoded,
                    projection,
                    (total, img, c),
                )?
            }
            _ => None,
        };
        r.finish()?;
        let classes = classifier.as_ref().map_or(0, |c| c.classes);
        // The graph parts this fusion has were all built (a missing one was recorded).
        let graph_built = (encoder.is_some() || fusion == Fusion::Early)
            && (decoder.is_some() || fusion != Fusion::Late);
        let parts = (|| Some((image?, extractor?, classifier?, motion?)))().filter(|_| graph_built);
        let (image, extractor, classifier, motion) = built(file, parts)?;
        Ok(Self {
            fusion,
            refinement: Refinement { motion, extractor },
            smoothing: GaussianSmoothing::new(b, classes)?,
            data_bn,
            encoder,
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
        let x = self.data_bn.forward(b, motion)?;
        taps.record("data_bn", &x);
        let features = self.image.forward(b, image, taps)?;
        let encoded = match &self.encoder {
            Some(e) => Some(e.forward(b, &x, taps)?.c3),
            None => None,
        };
        let refined = self
            .refinement
            .forward(b, &x, encoded.as_ref(), &features, taps)?;
        let fused = match (&self.decoder, &encoded) {
            (Some(decoder), Some(encoded)) => {
                let decoded = decoder.forward(b, encoded, (t, 1), taps)?;
                b.concat_channels(&[&decoded, &refined])?
            }
            _ => refined,
        };
        taps.record("in.classifier", &fused);
        let y = self.classifier.forward(b, &fused, taps)?;
        let logits = self.smoothing.forward(b, &y)?;
        b.reshape(&logits, &[n, self.classifier.classes, t])
    }
}

/// The refinement's motion input for `fusion`, checked against the widths the checkpoint
/// stores: `rest` channels of the extractor's input beyond the image's, the graph encoder's
/// output width `encoded`, the projection when there is one, for `channels` input channels;
/// problems are recorded in `r`.
fn motion_input<B: Backend>(
    r: &mut WeightReader,
    b: &B,
    fusion: Fusion,
    rest: Option<usize>,
    encoded: Option<usize>,
    projection: Option<Conv<B>>,
    (total, img, channels): (usize, usize, usize),
) -> Result<Option<MotionInput<B>>> {
    let extractor = "image_extractor.res.weight";
    let (want, input) = match fusion {
        Fusion::Mid => (encoded, MotionInput::Encoded),
        Fusion::Early => (Some(channels), MotionInput::Raw),
        Fusion::Late => return sinusoidal(r, b, rest, projection, (total, img, channels)),
    };
    if projection.is_some() {
        r.invalid(
            "pose_projection.weight",
            format!("belongs to the sinusoidal encoding, which {fusion} fusion does not have"),
        );
    }
    if want.is_some() && rest != want {
        r.invalid(
            extractor,
            format!(
                "takes {total} channels: {fusion} fusion gives {img} of the image and {} of \
                 the motion",
                want.unwrap_or(0)
            ),
        );
        return Ok(None);
    }
    Ok(want.map(|_| input))
}

/// The late fusion's sinusoidal encoding of `channels` coordinates: its width is not
/// stored; it is what the extractor's input has beyond the image features, or what the
/// projection takes (a multiple of 2 x channels: sin and cos of each frequency).
fn sinusoidal<B: Backend>(
    r: &mut WeightReader,
    b: &B,
    rest: Option<usize>,
    projection: Option<Conv<B>>,
    (total, img, channels): (usize, usize, usize),
) -> Result<Option<MotionInput<B>>> {
    let (name, width, want) = match &projection {
        Some(p) => {
            let (cin, cout) = p.widths();
            if rest != Some(cout) {
                r.invalid(
                    "pose_projection.weight",
                    format!(
                        "gives {cout} channels, but image_extractor.res.weight takes {total}, \
                         of which the image encoder gives {img}"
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
        Some(d) if d % (2 * channels) == 0 => {
            let pose = Sinusoidal {
                out_dim: d,
                ..Sinusoidal::default()
            };
            Ok(Some(MotionInput::Sinusoidal {
                scales: b.upload_f32(&pose.scales(channels))?,
                pose,
                projection,
            }))
        }
        _ => {
            r.invalid(
                name,
                format!(
                    "{want} {width:?} channels: the sinusoidal encoding's width must be a \
                     positive multiple of 2 x {channels} input channels (the image encoder \
                     gives {img}, the extractor takes {total})"
                ),
            );
            Ok(None)
        }
    }
}
