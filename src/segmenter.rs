//! Recordings of any length: a sequence run as windows of W frames with hop H, the per-frame
//! logits of the windows that cover a frame averaged (the mean of logits, in window order),
//! and [`Segmenter`], the same computation fed frame by frame for online use.
//!
//! Windows start at 0, H, 2H, ... while they fit inside the sequence; when the last of them
//! ends before the sequence does, one more window ends exactly at the last frame (so every
//! frame is covered and no window is padded). A sequence shorter than W is one window of all
//! its frames. [`segment_windowed`] (offline) and [`Segmenter`] (online) run the same windows
//! in the same order through the same blend, so their labels are the same to the frame.
//!
//! MMGCN's camera frames come at 1 fps: image `i` of a recording is motion frame `15 + 30 i`
//! (see [`crate::io::frames`]). A window starting at frame `s` takes the `Ti` images from
//! `round(s / 30)` on, which are exactly the frames it would sample when `s` is a multiple
//! of 30 and the nearest ones otherwise; a window near the end whose last image the recording
//! does not have takes the last `Ti` images instead.

use mmgcn_reference::HostTensor;

use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::io::frames::{MOTION_FPS, sampled_frames};
use crate::model::{Model, check_motion};

/// Windows of `window` frames, one every `hop` frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Windows {
    pub window: usize,
    pub hop: usize,
}

impl Windows {
    /// What the models were trained on (120-frame windows) with the hop chosen from docs/usage.md's
    /// windowing table.
    pub const DEFAULT: Windows = Windows {
        window: 120,
        hop: 30,
    };

    /// Windows of `window` frames every `hop` frames: 1 <= hop <= window.
    pub fn new(window: usize, hop: usize) -> Result<Self> {
        if window == 0 || hop == 0 || hop > window {
            return Err(Error::param(
                "windows",
                format!(
                    "a window of at least 1 frame and a hop of 1 ..= window frames; found window \
                     {window}, hop {hop}"
                ),
            ));
        }
        Ok(Self { window, hop })
    }

    /// The start of every window over `t` frames, in the order they run.
    pub fn starts(&self, t: usize) -> Vec<usize> {
        if t <= self.window {
            return vec![0];
        }
        // The training windows' rule (window_starts): the same cut as training used.
        window_starts(t, self.window, self.hop)
    }

    /// Frames of each window over `t` frames.
    fn len(&self, t: usize) -> usize {
        self.window.min(t)
    }
}

/// Per-frame sums of window logits and how many windows covered each frame, from frame
/// `first` on (frames before it were released).
struct Blend {
    classes: usize,
    first: usize,
    /// (frame - first) * classes + class.
    sum: Vec<f64>,
    count: Vec<u32>,
}

impl Blend {
    fn new(classes: usize) -> Self {
        Self {
            classes,
            first: 0,
            sum: Vec::new(),
            count: Vec::new(),
        }
    }

    /// Adds one window's logits (classes, len) starting at frame `start`.
    fn add(&mut self, start: usize, logits: &[f32], len: usize) {
        let end = start + len - self.first;
        if self.count.len() < end {
            self.count.resize(end, 0);
            self.sum.resize(end * self.classes, 0.0);
        }
        for f in 0..len {
            let at = start + f - self.first;
            self.count[at] += 1;
            for c in 0..self.classes {
                self.sum[at * self.classes + c] += logits[c * len + f] as f64;
            }
        }
    }

    /// The mean logits of frames `first .. until`, as (frames, classes), and forgets them.
    fn release(&mut self, until: usize) -> Vec<f32> {
        let n = until.saturating_sub(self.first).min(self.count.len());
        let mut out = Vec::with_capacity(n * self.classes);
        for f in 0..n {
            let k = self.count[f].max(1) as f64;
            let row = &self.sum[f * self.classes..][..self.classes];
            out.extend(row.iter().map(|s| (s / k) as f32));
        }
        self.count.drain(..n);
        self.sum.drain(..n * self.classes);
        self.first += n;
        out
    }
}

/// Argmax per frame of (frames, classes) scores.
fn labels_of(scores: &[f32], classes: usize) -> Vec<i64> {
    scores
        .chunks_exact(classes)
        .map(|row| {
            (0..classes)
                .max_by(|&a, &b| row[a].total_cmp(&row[b]))
                .unwrap_or(0) as i64
        })
        .collect()
}

/// The first of the images a window starting at motion frame `start` takes: the 1 fps image
/// nearest to the first frame it samples.
fn nearest_image(start: usize) -> usize {
    (start + MOTION_FPS / 2) / MOTION_FPS
}

/// The first of `ti` images a window at `start` takes from a recording of `count` images: the
/// nearest, or the last `ti` when the recording ends first. None when it has fewer than `ti`.
fn first_image(start: usize, ti: usize, count: usize) -> Option<usize> {
    (count >= ti).then(|| nearest_image(start).min(count - ti))
}

/// One sequence, motion (1, C, T, V, 1) and for MMGCN image (1, 3, Ti, H, W) at 1 fps, run as
/// `windows` (`batch` windows per forward) -> mean logits (1, classes, T).
pub fn segment_windowed<B: Backend>(
    b: &B,
    model: &Model<B>,
    motion: &HostTensor,
    image: Option<&HostTensor>,
    windows: Windows,
    batch: usize,
) -> Result<HostTensor> {
    segment_windowed_observed(b, model, motion, image, (windows, batch), |_| {})
}

/// [`segment_windowed`], calling `covered` after each forward with how many of the sequence's
/// frames the windows run so far reach (the last call gives T): a long recording's progress.
pub fn segment_windowed_observed<B: Backend>(
    b: &B,
    model: &Model<B>,
    motion: &HostTensor,
    image: Option<&HostTensor>,
    (windows, batch): (Windows, usize),
    mut covered: impl FnMut(usize),
) -> Result<HostTensor> {
    // Before any window is cut: windows built by hand (the fields are public) and a sequence
    // of another layout (channels, nodes) must be refused, not indexed.
    let windows = Windows::new(windows.window, windows.hop)?;
    let motion = &check_motion(motion, model.layout())?;
    let s = motion.shape();
    if s[0] != 1 {
        return Err(Error::Invalid {
            what: "motion".into(),
            message: format!(
                "expected one sequence (1, {}, T, {}, 1); found shape {s:?}",
                model.channels(),
                model.nodes()
            ),
        });
    }
    let t = s[2];
    let starts = windows.starts(t);
    let len = windows.len(t);
    let mut blend = Blend::new(model.classes());
    for group in starts.chunks(batch.max(1)) {
        let m = stack(group.iter().map(|&st| frames_of(motion, st, len)));
        let i = match image {
            Some(img) => Some(stack_images(img, group, len)?),
            None => None,
        };
        let logits = model.run(b, &m, i.as_ref())?;
        let per = model.classes() * len;
        for (k, &st) in group.iter().enumerate() {
            blend.add(st, &logits.data()[k * per..][..per], len);
        }
        covered(group.last().map_or(t, |&st| (st + len).min(t)));
    }
    let scores = blend.release(t);
    Ok(transpose_scores(&scores, model.classes(), t))
}

/// (frames, classes) -> (1, classes, frames).
fn transpose_scores(scores: &[f32], classes: usize, t: usize) -> HostTensor {
    HostTensor::from_fn([1, classes, t], |i| scores[(i % t) * classes + i / t])
}

/// Motion frames `start .. start + len` of a (1, C, T, V, 1) sequence, as (1, C, len, V, 1).
fn frames_of(motion: &HostTensor, start: usize, len: usize) -> HostTensor {
    let (c, t, v) = (motion.shape()[1], motion.shape()[2], motion.shape()[3]);
    HostTensor::from_fn([1, c, len, v, 1], |i| {
        let (c, rest) = (i / (len * v), i % (len * v));
        motion.data()[c * t * v + start * v + rest]
    })
}

/// Windows (1, ...) stacked along N.
fn stack(parts: impl Iterator<Item = HostTensor>) -> HostTensor {
    let parts: Vec<HostTensor> = parts.collect();
    let mut shape = parts[0].shape().to_vec();
    shape[0] = parts.len();
    let data = parts
        .iter()
        .flat_map(|p| p.data().iter().copied())
        .collect();
    HostTensor::new(shape, data)
}

/// The images of each window of `starts` (each `len` frames) from a sequence's 1 fps images
/// (1, 3, I, H, W), stacked to (N, 3, Ti, H, W).
fn stack_images(image: &HostTensor, starts: &[usize], len: usize) -> Result<HostTensor> {
    let s = image.shape();
    if s.len() != 5 || s[0] != 1 || s[1] != 3 {
        return Err(Error::Invalid {
            what: "image".into(),
            message: format!("expected one sequence's frames (1, 3, I, H, W); found {s:?}"),
        });
    }
    let (count, plane) = (s[2], s[3] * s[4]);
    let ti = sampled_frames(len).len();
    let mut data = Vec::with_capacity(starts.len() * 3 * ti * plane);
    for &start in starts {
        let Some(i0) = first_image(start, ti, count) else {
            return Err(Error::Invalid {
                what: "image".into(),
                message: format!(
                    "a window of {len} frames takes {ti} camera frames, but the sequence has \
                     {count}"
                ),
            });
        };
        for c in 0..3 {
            let from = (c * count + i0) * plane;
            data.extend_from_slice(&image.data()[from..from + ti * plane]);
        }
    }
    Ok(HostTensor::new(vec![starts.len(), 3, ti, s[3], s[4]], data))
}

/// Labels of frames `start .. start + labels.len()`, with their mean logits (frames, classes).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Labels {
    pub start: usize,
    pub labels: Vec<i64>,
    pub scores: Vec<f32>,
}

/// The labels that became final (the name [`Segmenter::finish`] returns them under).
pub type Finalized = Labels;

/// What one [`Segmenter::push`] returns.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Pushed {
    /// The labels that became final with this push, as the offline run gives them.
    pub finalized: Labels,
    /// Every frame not yet final that has [`Provisional::lag`] newer frames inside the newest
    /// window run, from the first not-final frame on: the mean logits of every window run so
    /// far that covers it, the newest included. Revised by each push until final. Empty when
    /// provisional labels are off, or while no window has run.
    pub provisional: Labels,
}

/// Provisional labels, for frames that are not final yet (a final label waits for every
/// window that covers its frame, W frames). A window that ends at the newest frame gives
/// them, unpadded: padding it on the right (zeros, or the last frame repeated) would show the
/// model frames it never saw in training, a person at the origin or frozen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Provisional {
    /// A frame's provisional label is given once this many newer frames have arrived, so that
    /// its window sees that much of what follows (0: the newest frame's label too). Below W.
    pub lag: usize,
    /// Run a window ending at the newest frame on every push that brings frames, unless a
    /// regular window just did (at most one extra forward per push). False: only the regular
    /// windows (no extra forward): none before the first W frames have come, so the first
    /// W - 1 pushes give no provisional label; after that one ends at the newest frame once
    /// every `hop` frames, and a frame waits up to `hop` frames more than `lag`.
    pub every_push: bool,
}

/// The newest provisional window's logits (1, classes, len) from frame `start`.
struct NewestWindow {
    start: usize,
    len: usize,
    logits: HostTensor,
}

/// Online segmentation: frames pushed as they arrive, a window run whenever H new frames
/// complete one, and each frame's label returned once every window that covers it has run.
/// Its labels equal [`segment_windowed`]'s for the same windows (tested).
///
/// ```no_run
/// # use mmgcn::{backend::Cpu, model::Model, weights::WeightFile, HostTensor};
/// # use mmgcn::segmenter::{Segmenter, Windows};
/// let cpu = Cpu::new();
/// let file = WeightFile::open("tfgcn.safetensors")?;
/// let model = Model::load(&file, &cpu, None, None)?; // the layout the checkpoint carries
/// let mut seg = Segmenter::new(&cpu, &model, Windows::DEFAULT)?;
/// let (c, v) = (model.channels(), model.nodes());
/// let frame = HostTensor::from_fn([1, c, v], |_| 0.0); // (frames, channels, nodes)
/// for _ in 0..300 {
///     let done = seg.push(&frame, None)?.finalized;
///     for (i, l) in done.labels.iter().enumerate() {
///         println!("frame {}: class {l}", done.start + i);
///     }
/// }
/// let rest = seg.finish()?;
/// # Ok::<(), mmgcn::Error>(())
/// ```
pub struct Segmenter<B: Backend> {
    // Its own handles (executors and models are cheap to clone: they share their buffers),
    // so a Segmenter can live as long as a stream does.
    backend: B,
    model: Model<B>,
    windows: Windows,
    /// Motion frames from `kept` on, (frame, channel, node).
    motion: Vec<f32>,
    kept: usize,
    /// Frames pushed so far.
    pushed: usize,
    /// Where the next regular window starts.
    next_start: usize,
    /// 1 fps images from `images_kept` on, each (3, H, W), and how many were pushed.
    images: Vec<f32>,
    image_size: Option<(usize, usize)>,
    images_kept: usize,
    images_pushed: usize,
    blend: Blend,
    /// Frames before this have been returned.
    released: usize,
    provisional: Option<Provisional>,
    /// The newest provisional window, while no regular window has ended later.
    newest: Option<NewestWindow>,
}

impl<B: Backend + Clone> Segmenter<B> {
    pub fn new(backend: &B, model: &Model<B>, windows: Windows) -> Result<Self> {
        let windows = Windows::new(windows.window, windows.hop)?;
        if model.takes_images() && sampled_frames(windows.window).is_empty() {
            return Err(Error::param(
                "windows",
                format!(
                    "MMGCN needs windows of at least {} frames (one camera frame); found {}",
                    MOTION_FPS / 2 + 1,
                    windows.window
                ),
            ));
        }
        Ok(Self {
            backend: backend.clone(),
            model: model.clone(),
            windows,
            motion: Vec::new(),
            kept: 0,
            pushed: 0,
            next_start: 0,
            images: Vec::new(),
            image_size: None,
            images_kept: 0,
            images_pushed: 0,
            blend: Blend::new(model.classes()),
            released: 0,
            provisional: None,
            newest: None,
        })
    }

    /// The same segmenter, also giving provisional labels with every push.
    pub fn with_provisional(mut self, p: Provisional) -> Result<Self> {
        if p.lag >= self.windows.window {
            return Err(Error::param(
                "provisional",
                format!(
                    "a lag below the window ({} frames), where labels are final; found {}",
                    self.windows.window, p.lag
                ),
            ));
        }
        self.provisional = Some(p);
        Ok(self)
    }

    /// How provisional labels are given, if they are.
    pub fn provisional(&self) -> Option<Provisional> {
        self.provisional
    }

    /// At most this many frames arrive between a frame and its label: frame f's label is
    /// returned by the push that brings frame f + W (or by `finish`).
    pub fn latency_frames(&self) -> usize {
        self.windows.window
    }

    pub fn windows(&self) -> Windows {
        self.windows
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> usize {
        self.pushed
    }

    /// Pushes `frames` (F, C, V) of coordinates (C and V the model's layout's) and, for MMGCN, the 1 fps camera images that
    /// arrived with them (I, 3, H, W): image i of the stream is motion frame 15 + 30 i. Runs
    /// every window they complete and returns the labels that are now final, and the
    /// provisional ones when asked for ([`Segmenter::with_provisional`]). A bad frame or
    /// image is an error naming its index; nothing of that push is kept, and the segmenter
    /// takes the next one as if it had not been made.
    pub fn push(&mut self, frames: &HostTensor, images: Option<&HostTensor>) -> Result<Pushed> {
        self.check_frames(frames)?;
        if let Some(img) = images {
            self.check_images(img)?;
        }
        if images.is_some() && !self.model.takes_images() {
            return Err(Error::Invalid {
                what: "images".into(),
                message: format!("given, but {} takes motion only", self.model.kind()),
            });
        }
        self.motion.extend_from_slice(frames.data());
        self.pushed += frames.shape()[0];
        if let Some(img) = images {
            self.image_size = Some((img.shape()[2], img.shape()[3]));
            self.images.extend_from_slice(img.data());
            self.images_pushed += img.shape()[0];
        }
        let w = self.windows.window;
        while self.next_start + w <= self.pushed && self.has_images(self.next_start, w) {
            self.run_window(self.next_start, self.windows.window)?;
            self.next_start += self.windows.hop;
        }
        // Frames before both the next regular window and the earliest possible closing window
        // (which ends at the last frame, so starts at or after pushed - W) are final.
        let until = self
            .next_start
            .min(self.pushed.saturating_sub(self.windows.window));
        let finalized = self.release(until);
        let provisional = self.provisional_labels()?;
        Ok(Pushed {
            finalized,
            provisional,
        })
    }

    /// The provisional labels after a push, running the newest window first when asked.
    fn provisional_labels(&mut self) -> Result<Labels> {
        let Some(p) = self.provisional else {
            return Ok(Labels {
                start: self.released,
                ..Labels::default()
            });
        };
        if p.every_push && self.covered() < self.pushed {
            let len = self.windows.len(self.pushed);
            let start = self.pushed - len;
            let runs = !self.model.takes_images() || !sampled_frames(len).is_empty();
            if runs && self.has_images(start, len) {
                let logits = self.window_logits(start, len)?;
                self.newest = Some(NewestWindow { start, len, logits });
            }
        }
        let end = self.covered().saturating_sub(p.lag);
        Ok(self.blended(self.released, end))
    }

    /// The end of the newest window run: the last regular one's, or the provisional one's
    /// that ran after it.
    fn covered(&self) -> usize {
        let regular = match self.next_start {
            0 => 0,
            next => next - self.windows.hop + self.windows.window,
        };
        self.newest
            .as_ref()
            .map_or(regular, |w| regular.max(w.start + w.len))
    }

    /// Frames `from .. end` (as far as some window covers them) scored by the mean logits of
    /// every window run so far that covers each, the newest provisional one included.
    fn blended(&self, from: usize, end: usize) -> Labels {
        let classes = self.model.classes();
        let mut scores = Vec::with_capacity(end.saturating_sub(from) * classes);
        for f in from..end {
            let at = f - self.blend.first;
            let (mut count, sum) = match self.blend.count.get(at) {
                Some(&k) => (k as f64, &self.blend.sum[at * classes..][..classes]),
                None => (0.0, &[][..]),
            };
            let newest = self
                .newest
                .as_ref()
                .filter(|w| (w.start..w.start + w.len).contains(&f));
            if newest.is_some() {
                count += 1.0;
            }
            if count == 0.0 {
                break;
            }
            for c in 0..classes {
                let mut s = sum.get(c).copied().unwrap_or(0.0);
                if let Some(w) = newest {
                    s += w.logits.data()[c * w.len + f - w.start] as f64;
                }
                scores.push((s / count) as f32);
            }
        }
        Labels {
            start: from,
            labels: labels_of(&scores, classes),
            scores,
        }
    }

    /// Runs what is left (a closing window ending at the last frame, or one window of every
    /// frame when fewer than W came) and returns every label not yet returned. The segmenter
    /// then starts over for a new stream.
    pub fn finish(&mut self) -> Result<Finalized> {
        let t = self.pushed;
        if t == 0 {
            return Ok(Finalized::default());
        }
        let (w, len) = (self.windows.window, self.windows.len(t));
        // Windows still waiting for their images, then the closing one.
        while self.next_start + w <= t {
            self.images_for(self.next_start, w)?;
            self.run_window(self.next_start, w)?;
            self.next_start += self.windows.hop;
        }
        let ran_last = self.next_start > 0 && self.next_start - self.windows.hop + len == t;
        if !ran_last {
            self.images_for(t - len, len)?;
            self.run_window(t - len, len)?;
        }
        let out = self.release(t);
        let provisional = self.provisional;
        *self = Self::new(&self.backend, &self.model, self.windows)?;
        self.provisional = provisional;
        Ok(out)
    }

    /// Whether the nearest images of a window of `len` frames at `start` have been pushed
    /// (while the stream goes on, a window waits for them).
    fn has_images(&self, start: usize, len: usize) -> bool {
        !self.model.takes_images()
            || nearest_image(start) + sampled_frames(len).len() <= self.images_pushed
    }

    /// At the end of the stream: the images a window takes must exist.
    fn images_for(&self, start: usize, len: usize) -> Result<()> {
        let ti = sampled_frames(len).len();
        if !self.model.takes_images() || self.images_pushed >= ti {
            return Ok(());
        }
        Err(Error::Invalid {
            what: "images".into(),
            message: format!(
                "the window of frames {start}..{} takes {ti} camera frames, but {} were pushed",
                start + len,
                self.images_pushed
            ),
        })
    }

    /// Runs the regular window of `len` frames at `start` into the blend.
    fn run_window(&mut self, start: usize, len: usize) -> Result<()> {
        let logits = self.window_logits(start, len)?;
        self.blend.add(start, logits.data(), len);
        self.newest = None;
        Ok(())
    }

    /// The logits (1, classes, len) of the window of `len` frames at `start`.
    fn window_logits(&self, start: usize, len: usize) -> Result<HostTensor> {
        let (v, channels) = (self.model.nodes(), self.model.channels());
        let at = (start - self.kept) * channels * v;
        let frames = &self.motion[at..at + len * channels * v];
        // (frame, channel, node) -> (1, C, len, V, 1)
        let motion = HostTensor::from_fn([1, channels, len, v, 1], |i| {
            let (c, rest) = (i / (len * v), i % (len * v));
            let (f, node) = (rest / v, rest % v);
            frames[(f * channels + c) * v + node]
        });
        let image = match self.image_size {
            Some((h, w)) if self.model.takes_images() => {
                let ti = sampled_frames(len).len();
                let first = first_image(start, ti, self.images_pushed).unwrap_or(0);
                let i0 = first - self.images_kept;
                let plane = h * w;
                let imgs = &self.images[i0 * 3 * plane..(i0 + ti) * 3 * plane];
                // (image, rgb, H, W) -> (1, 3, Ti, H, W)
                Some(HostTensor::from_fn([1, 3, ti, h, w], |i| {
                    let (c, rest) = (i / (ti * plane), i % (ti * plane));
                    let (k, p) = (rest / plane, rest % plane);
                    imgs[(k * 3 + c) * plane + p]
                }))
            }
            _ => None,
        };
        self.model.run(&self.backend, &motion, image.as_ref())
    }

    /// Returns frames `released .. until` and drops what no window will read again.
    fn release(&mut self, until: usize) -> Finalized {
        let start = self.released;
        let scores = if until > start {
            self.blend.release(until)
        } else {
            Vec::new()
        };
        self.released = start + scores.len() / self.model.classes().max(1);
        let keep_from = self
            .next_start
            .min(self.pushed.saturating_sub(self.windows.window));
        if keep_from > self.kept {
            let drop = keep_from - self.kept;
            self.motion
                .drain(..drop * self.model.channels() * self.model.nodes());
            self.kept = keep_from;
        }
        if let Some((h, w)) = self.image_size {
            // A window at the end may take the last Ti images instead of its nearest ones.
            let ti = sampled_frames(self.windows.window).len();
            let keep = nearest_image(keep_from).min(self.images_pushed.saturating_sub(ti));
            if keep > self.images_kept {
                self.images.drain(..(keep - self.images_kept) * 3 * h * w);
                self.images_kept = keep;
            }
        }
        Finalized {
            start,
            labels: labels_of(&scores, self.model.classes()),
            scores,
        }
    }

    fn check_frames(&self, frames: &HostTensor) -> Result<()> {
        let s = frames.shape();
        let (v, c) = (self.model.nodes(), self.model.channels());
        let layout = self.model.layout();
        if s.len() != 3 || s[1] != c || s[2] != v {
            return Err(Error::Invalid {
                what: format!("frame {}", self.pushed),
                message: format!(
                    "expected frames (F, {c}, {v}) ({} of {v} nodes each, the layout `{}`); \
                     found shape {s:?}",
                    layout.channel_names().join(", "),
                    layout.name()
                ),
            });
        }
        if let Some(i) = frames.data().iter().position(|x| !x.is_finite()) {
            return Err(Error::Invalid {
                what: format!("frame {}", self.pushed + i / (c * v)),
                message: format!(
                    "{} of node {} ({}) is {}: every value must be finite",
                    layout.channel_names()[(i / v) % c],
                    i % v,
                    layout.nodes()[i % v],
                    frames.data()[i]
                ),
            });
        }
        Ok(())
    }

    fn check_images(&self, img: &HostTensor) -> Result<()> {
        let s = img.shape();
        let index = self.images_pushed;
        let bad = |message: String| Error::Invalid {
            what: format!("image {index}"),
            message,
        };
        if s.len() != 4 || s[1] != 3 || s[2] * s[3] == 0 {
            return Err(bad(format!(
                "expected images (I, 3, H, W); found shape {s:?}"
            )));
        }
        if let Some((h, w)) = self.image_size.filter(|&hw| hw != (s[2], s[3])) {
            return Err(bad(format!(
                "{}x{} pixels, but the stream's images are {h}x{w}",
                s[2], s[3]
            )));
        }
        if let Some(i) = img.data().iter().position(|x| !x.is_finite()) {
            return Err(Error::Invalid {
                what: format!("image {}", index + i / (3 * s[2] * s[3])),
                message: "a pixel is not finite".into(),
            });
        }
        Ok(())
    }
}
/// Fixed-length training windows of a sequence: starts 0, stride, 2 stride, ... and one more
/// aligned to the end when the stride does not land there. A sequence shorter than `len`
/// gives none.
pub fn window_starts(frames: usize, len: usize, stride: usize) -> Vec<usize> {
    if frames < len || len == 0 || stride == 0 {
        return Vec::new();
    }
    let mut starts: Vec<usize> = (0..=frames - len).step_by(stride).collect();
    if starts.last() != Some(&(frames - len)) {
        starts.push(frames - len);
    }
    starts
}
