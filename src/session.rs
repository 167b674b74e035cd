//! A checkpoint loaded on an executor chosen at run time, behind one type: what a program
//! that picks its device by name holds, and what the Python package and the C ABI are thin
//! layers over (neither restates a shape check or a dispatch of its own).
//!
//! ```no_run
//! use mmgcn::session::{Session, SessionOptions};
//! use mmgcn::weights::WeightFile;
//!
//! let file = WeightFile::open("tfgcn.safetensors")?;
//! let session = Session::open(&file, &SessionOptions::default())?; // device "auto"
//! println!("{} on {}", session.kind(), session.device());
//! # Ok::<(), mmgcn::Error>(())
//! ```
//!
//! A [`Session`] is `Send + Sync`: one may serve forwards from several threads at once. A
//! [`SessionSegmenter`] is `Send` (it may move between threads) and takes `&mut self`.

use mmgcn_reference::HostTensor;

#[cfg(feature = "gpu")]
use crate::backend::Gpu;
use crate::backend::{Backend, Cpu, Executor, Opened, Reference, Simd};
use crate::device::{DeviceOptions, Precision};
use crate::error::Result;
use crate::layout::Layout;
use crate::metrics::argmax_frames;
use crate::model::{Model, ModelKind};
use crate::segmenter::{self, Labels, Provisional, Pushed, Segmenter, Windows};
use crate::weights::WeightFile;

/// How to open a [`Session`]: the executor by name, its threads and kernels, and the layout
/// of a checkpoint that carries none.
#[derive(Clone, Debug)]
pub struct SessionOptions {
    /// `auto`, `gpu`, `fallback`, `cpu`, `reference` or an adapter's name
    /// ([`Executor::parse`]).
    pub device: String,
    /// The native CPU executor's threads (all cores, or `RAYON_NUM_THREADS`, when None).
    pub threads: Option<usize>,
    /// The native CPU executor's SIMD level (`MMGCN_CPU_KERNELS`, else native, when None).
    pub cpu_kernels: Option<Simd>,
    /// A wgpu adapter's kernel family and storage precision.
    pub device_options: DeviceOptions,
    /// The layout of a checkpoint that carries none (see [`Layout::for_checkpoint`]).
    pub layout: Option<Layout>,
}

impl Default for SessionOptions {
    fn default() -> Self {
        Self {
            device: "auto".into(),
            threads: None,
            cpu_kernels: None,
            device_options: DeviceOptions::default(),
            layout: None,
        }
    }
}

/// A model on one executor (one per session, never moved in a hot path: boxing the larger
/// variant buys nothing).
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
enum Loaded {
    #[cfg(feature = "gpu")]
    Gpu(Gpu, Model<Gpu>),
    Cpu(Cpu, Model<Cpu>),
    Reference(Reference, Model<Reference>),
}

/// Runs `$body` with `$b` the executor and `$m` the model of a [`Loaded`].
macro_rules! with_model {
    ($loaded:expr, ($b:ident, $m:ident) => $body:expr) => {
        match $loaded {
            #[cfg(feature = "gpu")]
            Loaded::Gpu($b, $m) => $body,
            Loaded::Cpu($b, $m) => $body,
            Loaded::Reference($b, $m) => $body,
        }
    };
}

/// A PGCN, TFGCN or MMGCN checkpoint under the authors' names, loaded on an executor.
#[derive(Clone, Debug)]
pub struct Session {
    loaded: Loaded,
    device: String,
}

impl Session {
    /// Opens the executor `options` names and loads `file` on it.
    pub fn open(file: &WeightFile, options: &SessionOptions) -> Result<Self> {
        let (opened, device) =
            Executor::parse(&options.device, options.threads)?.open_with(options.device_options)?;
        let layout = Layout::for_checkpoint(file, options.layout.as_ref())?;
        let layout = Some(&layout);
        let loaded = match opened {
            #[cfg(feature = "gpu")]
            Opened::Gpu(b, _) => Loaded::Gpu(b.clone(), Model::load(file, &b, layout, None)?),
            Opened::Cpu(b) => {
                let b = match options.cpu_kernels {
                    Some(level) => b.with_simd(level),
                    None => b,
                };
                Loaded::Cpu(b.clone(), Model::load(file, &b, layout, None)?)
            }
            Opened::Reference(b) => Loaded::Reference(b, Model::load(file, &b, layout, None)?),
        };
        Ok(Self { loaded, device })
    }

    pub fn kind(&self) -> ModelKind {
        with_model!(&self.loaded, (_b, m) => m.kind())
    }

    /// The layout the model reads and scores: nodes, channels, class names.
    pub fn layout(&self) -> &Layout {
        with_model!(&self.loaded, (_b, m) => m.layout())
    }

    pub fn classes(&self) -> usize {
        with_model!(&self.loaded, (_b, m) => m.classes())
    }

    pub fn nodes(&self) -> usize {
        self.layout().num_nodes()
    }

    pub fn channels(&self) -> usize {
        self.layout().channels()
    }

    /// Whether the forward takes camera frames (MMGCN) as well as motion.
    pub fn takes_images(&self) -> bool {
        with_model!(&self.loaded, (_b, m) => m.takes_images())
    }

    /// What was opened and why (the executor's line).
    pub fn device(&self) -> &str {
        &self.device
    }

    /// The executor's storage precision.
    pub fn precision(&self) -> Precision {
        with_model!(&self.loaded, (b, _m) => b.precision())
    }

    /// motion (N, C, T, V, 1), and for MMGCN image (N, 3, Ti, H, W) -> logits
    /// (N, classes, T), checked as [`Model::run`] checks them.
    pub fn forward(&self, motion: &HostTensor, image: Option<&HostTensor>) -> Result<HostTensor> {
        with_model!(&self.loaded, (b, m) => m.run(b, motion, image))
    }

    /// One sequence, motion (1, C, T, V, 1) and for MMGCN image (1, 3, Ti, H, W), as
    /// `windows` (`batch` windows per forward; see [`segmenter::segment_windowed`]), or whole
    /// when None -> mean logits (1, classes, T).
    pub fn segment_logits(
        &self,
        motion: &HostTensor,
        image: Option<&HostTensor>,
        windows: Option<Windows>,
        batch: usize,
    ) -> Result<HostTensor> {
        match windows {
            Some(w) => with_model!(&self.loaded, (b, m) => {
                segmenter::segment_windowed(b, m, motion, image, w, batch)
            }),
            None => self.forward(motion, image),
        }
    }

    /// [`Session::segment_logits`] and each frame's label (the argmax over classes).
    pub fn segment(
        &self,
        motion: &HostTensor,
        image: Option<&HostTensor>,
        windows: Option<Windows>,
        batch: usize,
    ) -> Result<(HostTensor, Vec<i64>)> {
        let logits = self.segment_logits(motion, image, windows, batch)?;
        let labels = argmax_frames(&logits)?;
        Ok((logits, labels))
    }

    /// A streaming segmenter over this model's weights (shared, not copied), giving
    /// provisional labels too with `provisional`.
    pub fn segmenter(
        &self,
        windows: Windows,
        provisional: Option<Provisional>,
    ) -> Result<SessionSegmenter> {
        fn made<B: Backend + Clone>(
            b: &B,
            m: &Model<B>,
            w: Windows,
            p: Option<Provisional>,
        ) -> Result<Segmenter<B>> {
            let seg = Segmenter::new(b, m, w)?;
            match p {
                Some(p) => seg.with_provisional(p),
                None => Ok(seg),
            }
        }
        let streaming = match &self.loaded {
            #[cfg(feature = "gpu")]
            Loaded::Gpu(b, m) => Streaming::Gpu(made(b, m, windows, provisional)?),
            Loaded::Cpu(b, m) => Streaming::Cpu(made(b, m, windows, provisional)?),
            Loaded::Reference(b, m) => Streaming::Reference(made(b, m, windows, provisional)?),
        };
        Ok(SessionSegmenter {
            streaming,
            classes: self.classes(),
        })
    }
}

/// The streaming [`Segmenter`] on one executor.
enum Streaming {
    #[cfg(feature = "gpu")]
    Gpu(Segmenter<Gpu>),
    Cpu(Segmenter<Cpu>),
    Reference(Segmenter<Reference>),
}

macro_rules! with_segmenter {
    ($s:expr, $seg:ident => $body:expr) => {
        match $s {
            #[cfg(feature = "gpu")]
            Streaming::Gpu($seg) => $body,
            Streaming::Cpu($seg) => $body,
            Streaming::Reference($seg) => $body,
        }
    };
}

/// A [`Session`]'s streaming segmenter: frames pushed as they arrive, labels returned as
/// they become final (and provisional ones, when asked).
pub struct SessionSegmenter {
    streaming: Streaming,
    classes: usize,
}

impl SessionSegmenter {
    /// frames (F, C, V) and, for MMGCN, the 1 fps images (K, 3, H, W) they bring; see
    /// [`Segmenter::push`].
    pub fn push(&mut self, frames: &HostTensor, images: Option<&HostTensor>) -> Result<Pushed> {
        with_segmenter!(&mut self.streaming, seg => seg.push(frames, images))
    }

    /// The labels of every frame not yet returned; see [`Segmenter::finish`].
    pub fn finish(&mut self) -> Result<Labels> {
        with_segmenter!(&mut self.streaming, seg => seg.finish())
    }

    /// Frames from a frame's arrival to its final label (the window).
    pub fn latency_frames(&self) -> usize {
        with_segmenter!(&self.streaming, seg => seg.latency_frames())
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> usize {
        with_segmenter!(&self.streaming, seg => seg.frames())
    }

    /// Scores per labelled frame ([`Labels::scores`] holds frames x classes).
    pub fn classes(&self) -> usize {
        self.classes
    }
}
