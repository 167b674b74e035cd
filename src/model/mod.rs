//! The models, built from shared blocks the way the paper draws them: a motion encoder
//! ([`encoder`]: data_bn + ten units of [`gcn`] and [`temporal`] blocks), then (in later
//! stages) decoders, refinement, image encoder and classifier.
//!
//! Every block is generic over [`Backend`], so one model description runs on the GPU kernels
//! and on the CPU reference, and loads from the authors' state-dict names through a
//! [`WeightReader`] that reports every missing, misshapen or unused name at once.

pub mod any;
pub mod classifier;
pub mod debug;
pub mod decoder;
pub mod encoder;
pub mod gcn;
pub mod image;
pub mod input;
pub mod layers;
pub mod mmgcn;
pub mod pgcn;
pub mod temporal;
pub mod tfgcn;

use std::collections::BTreeSet;
use std::fmt;

use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::io::safetensors::{WeightFile, WeightReader};
use crate::layout::Layout;

pub use any::Model;
pub use encoder::{DataNorm, Encoder, EncoderOutputs, EncoderUnit};
pub use input::{check_image, check_motion, check_motion_shape};
pub use mmgcn::Mmgcn;
pub use pgcn::Pgcn;
pub use tfgcn::Tfgcn;

/// The built-in demo checkpoint (`models/demo_tfgcn.safetensors`, 1.2 MB): the authors' TFGCN
/// at widths / 8, trained by `training/` with SmoothLabelMix on 200 generated scenes
/// ([`crate::scenes`]). It knows the generator's scenes, not real recordings.
pub const DEMO_WEIGHTS: &[u8] = include_bytes!("../../models/demo_tfgcn.safetensors");

/// Which of the authors' models a checkpoint holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ModelKind {
    /// `model/pgcn.py`: attention GCN units, pyramid fusion, PSP head.
    Pgcn,
    /// `model/tfgcn.py`: CTR-GC units with multi-scale temporal convs, decoder, classifier.
    Tfgcn,
    /// `model/mmgcn.py`: TFGCN's motion branch plus the image branch and refinement.
    Mmgcn,
}

impl fmt::Display for ModelKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Pgcn => "PGCN",
            Self::Tfgcn => "TFGCN",
            Self::Mmgcn => "MMGCN",
        })
    }
}

impl ModelKind {
    /// Recognises the model from its names: MMGCN has `motion_encoder.*` / `image_encoder.*`,
    /// TFGCN `encoder.l1.gcn1.convs.*`, PGCN `l1.gcn1.conv_a.*`.
    pub fn recognise(file: &WeightFile) -> Result<Self> {
        let has = |p: &str| file.names().any(|n| n.starts_with(p));
        if has("motion_encoder.") || has("image_encoder.") {
            Ok(Self::Mmgcn)
        } else if has("encoder.l1.gcn1.convs.") {
            Ok(Self::Tfgcn)
        } else if has("l1.gcn1.conv_a.") {
            Ok(Self::Pgcn)
        } else {
            let sample: Vec<&str> = file.names().take(5).collect();
            Err(Error::Invalid {
                what: file.origin().to_string(),
                message: format!(
                    "not a PGCN, TFGCN or MMGCN checkpoint: expected names like \
                     `l1.gcn1.conv_a.0.weight` (PGCN), `encoder.l1.gcn1.convs.0.conv1.weight` \
                     (TFGCN) or `motion_encoder.l1...` (MMGCN); found {} names, e.g. {sample:?}",
                    file.names().count()
                ),
            })
        }
    }

    /// Whether `name` belongs to `data_bn` or to one of the ten encoder units.
    pub fn in_encoder(self, name: &str) -> bool {
        let prefix = self.encoder_prefix();
        name.starts_with("data_bn.") || name.strip_prefix(prefix).is_some_and(is_unit_name)
    }

    /// Where the ten encoder units live in the state dict.
    pub fn encoder_prefix(self) -> &'static str {
        match self {
            Self::Pgcn => "",
            Self::Tfgcn => "encoder.",
            Self::Mmgcn => "motion_encoder.",
        }
    }
}

/// Intermediate outputs a forward offers by module path (`l5`, `encoder.l5`, ...): the
/// layer-by-layer parity tests and the debug mode keep them; a plain forward keeps none.
#[derive(Debug)]
pub struct Taps<T> {
    filter: TapFilter,
    pub tensors: Vec<(String, T)>,
}

#[derive(Debug)]
enum TapFilter {
    None,
    All,
    Names(BTreeSet<String>),
}

impl<T: Clone> Taps<T> {
    pub fn none() -> Self {
        Self {
            filter: TapFilter::None,
            tensors: Vec::new(),
        }
    }

    pub fn all() -> Self {
        Self {
            filter: TapFilter::All,
            tensors: Vec::new(),
        }
    }

    pub fn names<I: IntoIterator<Item = S>, S: Into<String>>(names: I) -> Self {
        Self {
            filter: TapFilter::Names(names.into_iter().map(Into::into).collect()),
            tensors: Vec::new(),
        }
    }

    /// Whether `record(name, ..)` keeps its tensor (a block may then run unfused, to have it).
    pub fn wants(&self, name: &str) -> bool {
        match &self.filter {
            TapFilter::None => false,
            TapFilter::All => true,
            TapFilter::Names(n) => n.contains(name),
        }
    }

    pub fn record(&mut self, name: &str, t: &T) {
        if self.wants(name) {
            self.tensors.push((name.to_string(), t.clone()));
        }
    }

    pub fn get(&self, name: &str) -> Option<&T> {
        self.tensors.iter().find(|(n, _)| n == name).map(|(_, t)| t)
    }
}

/// data_bn and the ten-unit encoder of any of the three models: the part of the motion
/// branch they share.
#[derive(Clone, Debug)]
pub struct MotionEncoder<B: Backend> {
    pub kind: ModelKind,
    pub data_bn: DataNorm<B>,
    pub encoder: Encoder<B>,
}

impl<B: Backend> MotionEncoder<B> {
    /// Reads `data_bn.*` and the encoder units from `r` (other names are left for the rest of
    /// the model). Problems are recorded in `r`; `None` when a unit could not be built.
    pub fn read(
        r: &mut WeightReader,
        b: &B,
        kind: ModelKind,
        layout: &Layout,
    ) -> Result<Option<Self>> {
        let adjacency = layout.graph().adjacency();
        let data_bn = DataNorm::load(r, b, layout.channels(), layout.num_nodes())?;
        let encoder = Encoder::load(r, b, kind, kind.encoder_prefix(), &adjacency)?;
        Ok(encoder.map(|encoder| Self {
            kind,
            data_bn,
            encoder,
        }))
    }

    /// Loads only the encoder of a checkpoint: names outside `data_bn` and the encoder are
    /// not checked (the whole-model loaders check every name).
    pub fn load_encoder_only(file: &WeightFile, b: &B, layout: &Layout) -> Result<Self> {
        let kind = ModelKind::recognise(file)?;
        let mut r = WeightReader::new(file);
        let m = Self::read(&mut r, b, kind, layout)?;
        r.finish_within(|n| kind.in_encoder(n))?;
        built(file, m)
    }

    /// motion (N, C, T, V, 1) -> the encoder outputs; taps get `data_bn` (as (N, C, T, V)) and
    /// every unit.
    pub fn forward(
        &self,
        b: &B,
        motion: &B::Tensor,
        taps: &mut Taps<B::Tensor>,
    ) -> Result<EncoderOutputs<B::Tensor>> {
        let x = self.data_bn.forward(b, motion)?;
        taps.record("data_bn", &x);
        self.encoder.forward(b, &x, taps)
    }
}

/// A reader for `file`, which must hold a `want` checkpoint (else an error naming both).
pub(crate) fn reader_for(file: &WeightFile, want: ModelKind) -> Result<WeightReader<'_>> {
    let kind = ModelKind::recognise(file)?;
    if kind != want {
        return Err(Error::Invalid {
            what: file.origin().to_string(),
            message: format!("holds a {kind} checkpoint, not {want}"),
        });
    }
    Ok(WeightReader::new(file))
}

/// What a loader built, after its reader finished without problems: every part is then
/// present (a part is `None` only when a name it needs is missing, which `finish` reports).
pub(crate) fn built<T>(file: &WeightFile, parts: Option<T>) -> Result<T> {
    parts.ok_or_else(|| Error::Invalid {
        what: file.origin().to_string(),
        message: "the model could not be built".into(),
    })
}

/// `l1.` .. `l10.` at the start of a name.
fn is_unit_name(rest: &str) -> bool {
    rest.strip_prefix('l')
        .and_then(|r| r.split_once('.'))
        .and_then(|(n, _)| n.parse::<usize>().ok())
        .is_some_and(|n| (1..=10).contains(&n))
}
