//! A checkpoint loaded on an executor chosen at run time, behind one type: what a program
//! that picks its device by name holds, and what the Python package and the C ABI are thin
//! layers over (neither restates a shape check or a dispatch of its own).
//!
//! ```no_run
//! use mmgcn::session::{Session, SessionOptions};
//! use mmgcn::io::safetensors::WeightFile;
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

use std::sync::Arc;

use crate::backend::{Backend, CpuKernels, Executor, Visit};
use crate::device::{DeviceOptions, Precision};
use crate::error::Result;
use crate::io::safetensors::WeightFile;
use crate::layout::Layout;
use crate::metrics::argmax_frames;
use crate::model::{Model, ModelKind};
use crate::segmenter::{self, Labels, Provisional, Pushed, Segmenter, Windows};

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
    pub cpu_kernels: Option<CpuKernels>,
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

/// A model loaded on one executor, behind an object so that the session has no per-executor
/// match: [`Opened::visit`] (the executor registry) makes it.
trait Served: Send + Sync + std::fmt::Debug {
    fn model_info(&self) -> (ModelKind, &Layout, usize, bool);
    fn precision(&self) -> Precision;
    fn forward(&self, motion: &HostTensor, image: Option<&HostTensor>) -> Result<HostTensor>;
    fn windowed(
        &self,
        motion: &HostTensor,
        image: Option<&HostTensor>,
        windows: Windows,
        batch: usize,
    ) -> Result<HostTensor>;
    fn segmenter(&self, w: Windows, p: Option<Provisional>) -> Result<Box<dyn Streaming>>;
}

#[derive(Debug)]
struct Loaded<B: Backend> {
    b: B,
    model: Model<B>,
}

impl<B: Backend> Served for Loaded<B> {
    fn model_info(&self) -> (ModelKind, &Layout, usize, bool) {
        let m = &self.model;
        (m.kind(), m.layout(), m.classes(), m.takes_images())
    }

    fn precision(&self) -> Precision {
        self.b.precision()
    }

    fn forward(&self, motion: &HostTensor, image: Option<&HostTensor>) -> Result<HostTensor> {
        self.model.run(&self.b, motion, image)
    }

    fn windowed(
        &self,
        motion: &HostTensor,
        image: Option<&HostTensor>,
        windows: Windows,
        batch: usize,
    ) -> Result<HostTensor> {
        segmenter::segment_windowed(&self.b, &self.model, motion, image, windows, batch)
    }

    fn segmenter(&self, w: Windows, p: Option<Provisional>) -> Result<Box<dyn Streaming>> {
        let seg = Segmenter::new(&self.b, &self.model, w)?;
        Ok(Box::new(match p {
            Some(p) => seg.with_provisional(p)?,
            None => seg,
        }))
    }
}

/// Loads a checkpoint on whichever executor was opened.
struct LoadOn<'a> {
    file: &'a WeightFile,
    layout: &'a Layout,
}

impl Visit for LoadOn<'_> {
    type Output = Result<Arc<dyn Served>>;

    fn visit<B: Backend + 'static>(self, b: &B) -> Self::Output {
        let model = Model::load(self.file, b, Some(self.layout), None)?;
        Ok(Arc::new(Loaded {
            b: b.clone(),
            model,
        }))
    }
}

/// A PGCN, TFGCN or MMGCN checkpoint under the authors' names, loaded on an executor.
#[derive(Clone, Debug)]
pub struct Session {
    served: Arc<dyn Served>,
    device: String,
}

impl Session {
    /// Opens the executor `options` names and loads `file` on it.
    pub fn open(file: &WeightFile, options: &SessionOptions) -> Result<Self> {
        let executor = Executor::parse(&options.device, options.threads)?;
        let layout = Layout::for_checkpoint(file, options.layout.as_ref())?;
        let (opened, device) = crate::auto::open_for_model(
            &executor,
            options.device_options,
            options.cpu_kernels,
            (file, &layout),
        )?;
        let served = opened.visit(LoadOn {
            file,
            layout: &layout,
        })?;
        Ok(Self { served, device })
    }

    pub fn kind(&self) -> ModelKind {
        self.served.model_info().0
    }

    /// The layout the model reads and scores: nodes, channels, class names.
    pub fn layout(&self) -> &Layout {
        self.served.model_info().1
    }

    pub fn classes(&self) -> usize {
        self.served.model_info().2
    }

    pub fn nodes(&self) -> usize {
        self.layout().num_nodes()
    }

    pub fn channels(&self) -> usize {
        self.layout().channels()
    }

    /// Whether the forward takes camera frames (MMGCN) as well as motion.
    pub fn takes_images(&self) -> bool {
        self.served.model_info().3
    }

    /// What was opened and why (the executor's line).
    pub fn device(&self) -> &str {
        &self.device
    }

    /// The executor's storage precision.
    pub fn precision(&self) -> Precision {
        self.served.precision()
    }

    /// motion (N, C, T, V, 1), and for MMGCN image (N, 3, Ti, H, W) -> logits
    /// (N, classes, T), checked as [`Model::run`] checks them.
    pub fn forward(&self, motion: &HostTensor, image: Option<&HostTensor>) -> Result<HostTensor> {
        self.served.forward(motion, image)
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
            Some(w) => self.served.windowed(motion, image, w, batch),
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
        let streaming = self.served.segmenter(windows, provisional)?;
        Ok(SessionSegmenter {
            streaming,
            classes: self.classes(),
        })
    }
}

/// The streaming [`Segmenter`] on one executor.
trait Streaming: Send {
    fn push(&mut self, frames: &HostTensor, images: Option<&HostTensor>) -> Result<Pushed>;
    fn finish(&mut self) -> Result<Labels>;
    fn latency_frames(&self) -> usize;
    fn frames(&self) -> usize;
}

impl<B: Backend> Streaming for Segmenter<B> {
    fn push(&mut self, frames: &HostTensor, images: Option<&HostTensor>) -> Result<Pushed> {
        Segmenter::push(self, frames, images)
    }

    fn finish(&mut self) -> Result<Labels> {
        Segmenter::finish(self)
    }

    fn latency_frames(&self) -> usize {
        Segmenter::latency_frames(self)
    }

    fn frames(&self) -> usize {
        Segmenter::frames(self)
    }
}

/// A [`Session`]'s streaming segmenter: frames pushed as they arrive, labels returned as
/// they become final (and provisional ones, when asked).
pub struct SessionSegmenter {
    streaming: Box<dyn Streaming>,
    classes: usize,
}

impl SessionSegmenter {
    /// frames (F, C, V) and, for MMGCN, the 1 fps images (K, 3, H, W) they bring; see
    /// [`Segmenter::push`].
    pub fn push(&mut self, frames: &HostTensor, images: Option<&HostTensor>) -> Result<Pushed> {
        self.streaming.push(frames, images)
    }

    /// The labels of every frame not yet returned; see [`Segmenter::finish`].
    pub fn finish(&mut self) -> Result<Labels> {
        self.streaming.finish()
    }

    /// Frames from a frame's arrival to its final label (the window).
    pub fn latency_frames(&self) -> usize {
        self.streaming.latency_frames()
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> usize {
        self.streaming.frames()
    }

    /// Scores per labelled frame ([`Labels::scores`] holds frames x classes).
    pub fn classes(&self) -> usize {
        self.classes
    }
}
