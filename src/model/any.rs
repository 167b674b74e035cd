//! [`Model`]: whichever of the authors' models a checkpoint holds, behind one load and one
//! forward, so the CLI, the bench and the debug mode need not know which it is.

use mmgcn_reference::HostTensor;

use super::encoder::{DataNorm, Encoder};
use super::input::{check_image, check_motion};
use super::{Mmgcn, ModelKind, Pgcn, Taps, Tfgcn};
use crate::backend::Backend;
use crate::error::{Error, LimitKind, Result};
use crate::io::safetensors::WeightFile;
use crate::layout::Layout;

/// A whole model, loaded from every name of a checkpoint, with the layout it reads and
/// scores ([`Layout`]).
#[derive(Clone, Debug)]
pub struct Model<B: Backend> {
    layout: Layout,
    net: Net<B>,
}

/// Which network a [`Model`] is.
// One per process, never moved in a hot path: boxing the larger variants buys nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum Net<B: Backend> {
    Pgcn(Pgcn<B>),
    Tfgcn(Tfgcn<B>),
    Mmgcn(Mmgcn<B>),
}

impl<B: Backend> Model<B> {
    /// Loads the model `file` holds, for the layout it carries (else `layout`, else the
    /// authors' bimacs; see [`Layout::for_checkpoint`]). Shapes that contradict the layout
    /// (nodes in `data_bn` and `PA`, input channels in the first conv, classes in the
    /// classifier) are an error naming each. With `want`, a checkpoint of another kind is an
    /// error naming both.
    pub fn load(
        file: &WeightFile,
        b: &B,
        layout: Option<&Layout>,
        want: Option<ModelKind>,
    ) -> Result<Self> {
        let kind = ModelKind::recognise(file)?;
        if let Some(want) = want.filter(|w| *w != kind) {
            return Err(Error::Invalid {
                what: file.origin().to_string(),
                message: format!("holds a {kind} checkpoint, but {want} was asked for"),
            });
        }
        let layout = Layout::for_checkpoint(file, layout)?;
        let mut wrong = layout_contradictions(file, kind, &layout);
        if !wrong.is_empty() {
            return Err(contradiction(file, &layout, &wrong));
        }
        let net = match kind {
            ModelKind::Pgcn => Net::Pgcn(Pgcn::load(file, b, &layout)?),
            ModelKind::Tfgcn => Net::Tfgcn(Tfgcn::load(file, b, &layout)?),
            ModelKind::Mmgcn => Net::Mmgcn(Mmgcn::load(file, b, &layout)?),
        };
        let model = Self { layout, net };
        if model.classes() != model.layout.num_classes() {
            wrong.push(format!(
                "the classifier scores {} classes; the layout names {}",
                model.classes(),
                model.layout.num_classes()
            ));
            return Err(contradiction(file, &model.layout, &wrong));
        }
        Ok(model)
    }

    /// The layout the model reads and scores.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The network itself.
    pub fn net(&self) -> &Net<B> {
        &self.net
    }

    pub fn kind(&self) -> ModelKind {
        match &self.net {
            Net::Pgcn(_) => ModelKind::Pgcn,
            Net::Tfgcn(_) => ModelKind::Tfgcn,
            Net::Mmgcn(_) => ModelKind::Mmgcn,
        }
    }

    /// Whether the forward takes camera frames as well as motion.
    pub fn takes_images(&self) -> bool {
        matches!(self.net, Net::Mmgcn(_))
    }

    /// data_bn, which every model has.
    pub fn data_bn(&self) -> &DataNorm<B> {
        match &self.net {
            Net::Pgcn(m) => &m.motion.data_bn,
            Net::Tfgcn(m) => &m.motion.data_bn,
            Net::Mmgcn(m) => &m.data_bn,
        }
    }

    /// The ten-unit graph encoder (an MMGCN with early fusion has none).
    pub fn encoder(&self) -> Option<&Encoder<B>> {
        match &self.net {
            Net::Pgcn(m) => Some(&m.motion.encoder),
            Net::Tfgcn(m) => Some(&m.motion.encoder),
            Net::Mmgcn(m) => m.encoder.as_ref(),
        }
    }

    /// Graph nodes the checkpoint was trained on.
    pub fn nodes(&self) -> usize {
        self.layout.num_nodes()
    }

    /// Input channels per node (the layout's coordinates, and its confidence if it has one).
    pub fn channels(&self) -> usize {
        self.layout.channels()
    }

    /// Output classes.
    pub fn classes(&self) -> usize {
        match &self.net {
            Net::Pgcn(m) => m.head.classes,
            Net::Tfgcn(m) => m.classifier.classes,
            Net::Mmgcn(m) => m.classifier.classes,
        }
    }

    /// motion (N, C, T, V, 1), and for MMGCN image (N, 3, Ti, H, W), already on the backend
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
        match (&self.net, image) {
            (Net::Pgcn(m), None) => m.forward(b, motion, taps),
            (Net::Tfgcn(m), None) => m.forward(b, motion, taps),
            (Net::Mmgcn(m), Some(image)) => m.forward(b, motion, image, taps),
            (Net::Mmgcn(_), None) => Err(Error::Invalid {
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
        let motion = check_motion(motion, &self.layout)?;
        let n = motion.shape()[0];
        if let Some(image) = image {
            check_image(image, n)?;
        }
        if let (Net::Mmgcn(m), Some(image), Some(limit)) = (&self.net, image, b.max_binding_bytes())
        {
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

/// Where `file`'s shapes contradict `layout`: nodes and channels in `data_bn`, nodes in the
/// first unit's `PA`, input channels in its first conv (each as a sentence).
fn layout_contradictions(file: &WeightFile, kind: ModelKind, layout: &Layout) -> Vec<String> {
    let (c, v) = (layout.channels(), layout.num_nodes());
    let shape = |name: &str| file.info(name).map(|t| t.shape.clone());
    let mut wrong = Vec::new();
    if let Some(s) = shape("data_bn.running_mean").filter(|s| s[..] != [c * v]) {
        let n = s.iter().product::<usize>();
        // What would fit: 2-D or 3-D, with or without a confidence.
        let fits: Vec<String> = (2..=4)
            .filter(|k| n % k == 0)
            .map(|k| format!("{k} channels x {} nodes", n / k))
            .collect();
        let hint = match fits.is_empty() {
            true => String::new(),
            false => format!("; {} would fit", fits.join(" or ")),
        };
        wrong.push(format!(
            "`data_bn` normalises {n} values (channels x nodes), not {c} x {v} = {}{hint}",
            c * v
        ));
    }
    let p = kind.encoder_prefix();
    let pa = format!("{p}l1.gcn1.PA");
    if let Some(s) = shape(&pa).filter(|s| s.len() != 3 || s[1..] != [v, v]) {
        wrong.push(format!("`{pa}` has shape {s:?}, not (3, {v}, {v})"));
    }
    let first = match kind {
        ModelKind::Pgcn => "l1.gcn1.conv_d.0.weight".to_string(),
        _ => format!("{p}l1.gcn1.convs.0.conv3.weight"),
    };
    if let Some(s) = shape(&first).filter(|s| s.get(1) != Some(&c)) {
        wrong.push(format!(
            "`{first}` has shape {s:?}: it takes {} input channels, not {c}",
            s.get(1).copied().unwrap_or(0)
        ));
    }
    wrong
}

fn contradiction(file: &WeightFile, layout: &Layout, wrong: &[String]) -> Error {
    let carried = file.metadata().contains_key(crate::layout::METADATA_KEY);
    let how = if carried {
        "the layout it carries"
    } else {
        "it carries no layout; pass the one it was trained on (--graph NAME|FILE, graph=)"
    };
    Error::Invalid {
        what: file.origin().to_string(),
        message: format!(
            "does not fit the layout {} ({how}):\n  - {}",
            layout.summary(),
            wrong.join("\n  - ")
        ),
    }
}
