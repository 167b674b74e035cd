//! `mmgcn segment`: runs a model over sequences, prints per-frame labels as segments, writes
//! JSON and a timeline plot, and scores against the ground truth when the input has it.
//! Without arguments it runs the built-in demo sequence.

use crate::progress::Progress;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use mmgcn::backend::{Backend, BackendImpl};
use mmgcn::error::LimitKind;
use mmgcn::io::frames::{load_frames, select_frames};
use mmgcn::io::safetensors::WeightFile;
use mmgcn::io::sequences::{Sequence, read_sequences};
use mmgcn::io::write_atomic;
use mmgcn::layout::Layout;
use mmgcn::metrics::{Report, Variant, segments};
use mmgcn::model::{DEMO_WEIGHTS, Model, ModelKind};
use mmgcn::scenes::camera::Camera;
use mmgcn::scenes::{DEMO_SEED, demo_scene};
use mmgcn::segmenter::{Provisional, Segmenter, Windows, segment_windowed_observed};
use mmgcn::{Error, HostTensor};
use serde_json::json;

use crate::eval::print_report;
use crate::segmented::Segmented;
use crate::timeline::timeline_svg;
use crate::{DeviceArgs, with_backend};

/// What the output calls the built-in weights.
const DEMO_WEIGHTS_SAID: &str = "built-in demo model: TFGCN at widths / 8 (248k parameters), \
     trained with SmoothLabelMix on 200 generated scenes (models/demo_tfgcn.safetensors; \
     docs/training.md gives its held-out scores). It knows the generator's scenes, not real recordings";

/// The checkpoint and the sequences a command runs, each with its built-in default
/// (`segment` and `robustness`).
#[derive(clap::Args)]
pub struct Source {
    /// A safetensors checkpoint under the authors' names. Without it: the built-in demo
    /// model (TFGCN at widths / 8 trained on generated scenes by `training/`).
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// Sequences in the model's layout: the authors' per-sequence .json (`nodes`, `label`,
    /// `color_path`), NumPy .npz (`data` (N, T, V, K), `label` (N, T)), the authors' IKEA
    /// .npy (N, C, T, V, M) (labels with --labels), .safetensors (`motion` (N, C, T, V, 1),
    /// optional `image`, `label`) or .bvh motion capture (joint positions, resampled to the
    /// model's frame rate). Without it: the built-in demo scene.
    #[arg(long, value_name = "FILE", num_args = 1..)]
    pub input: Vec<PathBuf>,
    /// Per-frame labels of a .npy input: a .npy of (N, T) or (T,), or a JSON label file.
    #[arg(long, value_name = "FILE")]
    pub labels: Option<PathBuf>,
    #[command(flatten)]
    pub graph: crate::GraphArg,
}

impl Source {
    /// The checkpoint (the built-in demo weights without one), what to call it, its layout,
    /// and the sequences in that layout (the built-in demo scene without any; for an MMGCN
    /// checkpoint with its camera's 1 fps frames at `frame_size`, by default the training
    /// size 120x160). Motion capture is resampled to [`model_fps`] of `fps`.
    pub fn open(
        &self,
        frame_size: Option<(usize, usize)>,
        fps: Option<f64>,
    ) -> mmgcn::Result<(WeightFile, String, Layout, Vec<Sequence>)> {
        let (file, said) = match &self.weights {
            Some(p) => (WeightFile::open(p)?, p.display().to_string()),
            None => (
                WeightFile::from_bytes(DEMO_WEIGHTS, "built-in demo weights")?,
                DEMO_WEIGHTS_SAID.to_string(),
            ),
        };
        let layout = Layout::for_checkpoint(&file, self.graph.layout()?.as_ref())?;
        if self.labels.is_some() && self.input.len() != 1 {
            return Err(Error::Invalid {
                what: "--labels".into(),
                message: format!("labels one .npy --input; found {} inputs", self.input.len()),
            });
        }
        let seqs = if self.input.is_empty() {
            let mut demo = demo_scene();
            if layout == mmgcn::scenes::ikea::layout() {
                demo.motion = mmgcn::scenes::ikea::ikea_style(&demo.motion);
            } else if layout != Layout::bimacs() {
                return Err(Error::Invalid {
                    what: "the built-in demo scene".into(),
                    message: format!(
                        "comes in the bimacs and ikea_scenes layouts, but the model reads `{}`; \
                         give --input sequences in its layout",
                        layout.name()
                    ),
                });
            }
            // Rendered once, from the clean motion, and only for a model that reads frames.
            if ModelKind::recognise(&file)? == ModelKind::Mmgcn {
                let camera = match frame_size {
                    Some((height, width)) => Camera::new(height, width)?,
                    None => Camera::TRAINING,
                };
                demo.image = Some(camera.sampled(DEMO_SEED, &demo.motion));
            }
            vec![demo]
        } else {
            let mut all = Vec::new();
            let fps = Some(model_fps(fps, &layout));
            for p in &self.input {
                all.extend(read_sequences(p, &layout, self.labels.as_deref(), fps)?);
            }
            all
        };
        Ok((file, said, layout, seqs))
    }
}

/// The frame rate the CLI takes a model to run at: `--fps`, else its layout's
/// `motion_capture.fps`, else 30 (the authors' recordings' rate).
pub fn model_fps(given: Option<f64>, layout: &Layout) -> f64 {
    given.or(layout.motion_capture().fps).unwrap_or(30.0)
}

#[derive(clap::Args)]
pub struct SegmentArgs {
    #[command(flatten)]
    device: DeviceArgs,
    #[command(flatten)]
    source: Source,
    /// Write labels, segments (and with --scores the per-class scores) as JSON.
    #[arg(long, value_name = "FILE")]
    output: Option<PathBuf>,
    /// Draw ground truth above prediction, one colour per class, as SVG.
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    /// The model's frame rate (frames per second, above 0): .bvh inputs are resampled to it,
    /// and the plot's time axis and the streaming figures use it. Default: the layout's
    /// `motion_capture.fps`, else 30.
    #[arg(long, value_parser = crate::parse_fps)]
    fps: Option<f64>,
    /// Include each frame's class scores (the logits) in the JSON.
    #[arg(long)]
    scores: bool,
    /// MMGCN with `color_path` frames: resize each frame to HxW (e.g. 480x640). On the
    /// built-in scene: render its frames at HxW (default 120x160, the demo model's size).
    #[arg(long, value_name = "HxW", value_parser = crate::forward::parse_size)]
    resize: Option<(usize, usize)>,
    #[command(flatten)]
    windows: WindowArgs,
    /// Feed each sequence to the streaming Segmenter one frame at a time (MMGCN's images as
    /// their frame arrives), printing each label as it becomes final, then frames/s and the
    /// latency. Uses windows (--window, --hop; not 0).
    #[arg(long)]
    stream: bool,
    /// With --stream: also a provisional label for each frame LAG frames after it arrives
    /// (0: at once), from a window ending at the newest frame run on every push; prints a
    /// line each time the provisional action changes. Below the window length.
    #[arg(long, value_name = "LAG", requires = "stream")]
    provisional: Option<usize>,
}

/// How a sequence is cut into windows (`segment`, `robustness`).
#[derive(clap::Args, Clone, Copy)]
pub struct WindowArgs {
    /// Run each sequence as windows of W frames, the logits of overlapping windows averaged
    /// per frame; 0: the whole sequence in one forward. Default: 120-frame windows (what the
    /// models were trained on), with the hop below.
    #[arg(long, value_name = "W")]
    window: Option<usize>,
    /// Frames between window starts (1 ..= W). Default: 30 (docs/usage.md's windowing table).
    #[arg(long, value_name = "H")]
    hop: Option<usize>,
    /// Windows per forward.
    #[arg(long, value_name = "N", default_value_t = 4)]
    batch: usize,
}

/// Whole sequences, or windows.
#[derive(Clone, Copy, Debug)]
pub enum Cut {
    Whole,
    Windows(Windows, usize),
}

impl WindowArgs {
    pub fn cut(&self) -> mmgcn::Result<Cut> {
        let window = self.window.unwrap_or(Windows::DEFAULT.window);
        if window == 0 {
            if self.hop.is_some() {
                return Err(Error::Invalid {
                    what: "--hop".into(),
                    message: "needs windows (--window W, not 0)".into(),
                });
            }
            return Ok(Cut::Whole);
        }
        let hop = self.hop.unwrap_or(Windows::DEFAULT.hop.min(window));
        if self.batch == 0 {
            return Err(Error::Invalid {
                what: "--batch".into(),
                message: "must be at least 1".into(),
            });
        }
        Ok(Cut::Windows(Windows::new(window, hop)?, self.batch))
    }
}

/// A label's class name in `layout` (`unlabelled` for -1).
fn class_name(layout: &Layout, l: i64) -> &str {
    if l < 0 {
        "unlabelled"
    } else {
        layout.class_name(l)
    }
}

/// MMGCN's frames for a sequence: the file's own, or its `color_path` files sampled at 1 fps.
fn frames_for(seq: &Sequence, resize: Option<(usize, usize)>) -> mmgcn::Result<HostTensor> {
    if let Some(img) = &seq.image {
        return Ok(img.clone());
    }
    if seq.frame_files.is_empty() {
        return Err(Error::Invalid {
            what: seq.name.clone(),
            message: "MMGCN needs camera frames: the input has no `image` tensor and no \
                      `color_path`"
                .into(),
        });
    }
    let picked = select_frames(&seq.frame_files, 0, seq.motion.shape()[2])?;
    load_frames(&picked, resize)
}

pub fn segment_all<B: Backend>(
    b: &B,
    model: &Model<B>,
    seqs: &[Sequence],
    resize: Option<(usize, usize)>,
    cut: Cut,
) -> mmgcn::Result<Vec<Segmented>> {
    let mut out = Vec::with_capacity(seqs.len());
    let frames = seqs.iter().map(|s| s.motion.shape()[2]).sum();
    let progress = Progress::new("segment", frames, "frames");
    for (i, seq) in seqs.iter().enumerate() {
        let t = seq.motion.shape()[2];
        let image = if model.takes_images() {
            Some(frames_for(seq, resize)?)
        } else {
            None
        };
        progress.suspend(|| println!("[{}/{}] {} ({t} frames) ...", i + 1, seqs.len(), seq.name));
        let t0 = Instant::now();
        let mut reached = 0;
        let mut covered = |frames: usize| {
            progress.inc(frames.saturating_sub(reached));
            reached = reached.max(frames);
        };
        let logits = run_cut(b, model, (&seq.motion, image.as_ref()), cut, &mut covered);
        let logits = logits.map_err(|e| match e {
            Error::Invalid { what, message } => Error::Invalid {
                what: format!("{}: {what}", seq.name),
                message,
            },
            other => other,
        })?;
        let seconds = t0.elapsed().as_secs_f64();
        covered(t);
        progress.suspend(|| println!("[{}/{}] done in {seconds:.2} s", i + 1, seqs.len()));
        out.push(Segmented {
            name: seq.name.clone(),
            labels: mmgcn::metrics::argmax_frames(&logits)?,
            truth: seq.labels.clone(),
            logits,
            seconds,
        });
    }
    Ok(out)
}

/// One sequence as `cut` says. A whole sequence too large for the adapter's storage bindings
/// runs as the default windows instead, and says so.
fn run_cut<B: Backend>(
    b: &B,
    model: &Model<B>,
    (motion, image): (&HostTensor, Option<&HostTensor>),
    cut: Cut,
    covered: &mut dyn FnMut(usize),
) -> mmgcn::Result<HostTensor> {
    match cut {
        Cut::Windows(w, batch) => {
            segment_windowed_observed(b, model, motion, image, (w, batch), covered)
        }
        Cut::Whole => match model.run(b, motion, image) {
            Err(Error::Limit {
                kind: LimitKind::StorageBinding,
                what,
                needed,
                limit,
                ..
            }) => {
                b.flush_recorded()?;
                let w = Windows::DEFAULT;
                println!(
                    "  the whole sequence does not fit the adapter ({what}: {needed} bytes, the \
                     limit is {limit}); running it as windows of {} frames, hop {}",
                    w.window, w.hop
                );
                segment_windowed_observed(b, model, motion, image, (w, 1), covered)
            }
            other => other,
        },
    }
}

/// Each sequence through the streaming Segmenter, one frame (and each image with its frame)
/// at a time, printing labels as they become final.
fn stream_all<B: Backend + Clone>(
    b: &B,
    model: &Model<B>,
    seqs: &[Sequence],
    resize: Option<(usize, usize)>,
    (windows, provisional): (Windows, Option<usize>),
    fps: f64,
) -> mmgcn::Result<Vec<Segmented>> {
    let mut seg = Segmenter::new(b, model, windows)?;
    if let Some(lag) = provisional {
        seg = seg.with_provisional(Provisional {
            lag,
            every_push: true,
        })?;
    }
    seqs.iter()
        .map(|seq| stream_one(&mut seg, model, seq, resize, fps))
        .collect()
}

/// The final labels of a stream as they come, printed, and their scores.
struct Collected<'a> {
    layout: &'a Layout,
    labels: Vec<i64>,
    scores: Vec<f32>,
}

impl Collected<'_> {
    fn take(&mut self, done: mmgcn::segmenter::Labels) {
        for (i, &l) in done.labels.iter().enumerate() {
            println!(
                "  frame {:>6}  {}",
                done.start + i,
                class_name(self.layout, l)
            );
        }
        self.labels.extend(done.labels);
        self.scores.extend(done.scores);
    }
}

/// One sequence through `seg`, frame by frame; images as their frames arrive (image i of
/// the recording is motion frame 15 + 30 i), those left after the last frame at the end.
fn stream_one<B: Backend + Clone>(
    seg: &mut Segmenter<B>,
    model: &Model<B>,
    seq: &Sequence,
    resize: Option<(usize, usize)>,
    fps: f64,
) -> mmgcn::Result<Segmented> {
    let image = match model.takes_images() {
        true => Some(frames_for(seq, resize)?),
        false => None,
    };
    let w = seg.windows();
    println!(
        "\n{} streamed: windows of {} frames, hop {}; a label is final {} frames after its \
         frame",
        seq.name,
        w.window,
        w.hop,
        seg.latency_frames()
    );
    let shape = seq.motion.shape();
    let (c, t, v) = (shape[1], shape[2], shape[3]);
    let layout = model.layout();
    let mut got = Collected {
        layout,
        labels: Vec::with_capacity(t),
        scores: Vec::new(),
    };
    let mut changes = ProvisionalChanges::default();
    let t0 = Instant::now();
    let mut pushed_images = 0;
    for f in 0..t {
        let frame = HostTensor::from_fn([1, c, v], |i| {
            seq.motion.data()[(i / v) * t * v + f * v + i % v]
        });
        let img = image.as_ref().and_then(|img| {
            let due = (f + 1 + 14) / 30;
            (due > pushed_images && pushed_images < img.shape()[2]).then(|| {
                pushed_images += 1;
                one_image(img, pushed_images - 1)
            })
        });
        let done = seg.push(&frame, img.as_ref())?;
        changes.note(layout, &done.provisional, f);
        got.take(done.finalized);
    }
    for k in pushed_images..image.as_ref().map_or(0, |img| img.shape()[2]) {
        let none = HostTensor::new(vec![0, c, v], Vec::new());
        let img = one_image(image.as_ref().expect("images left"), k);
        got.take(seg.push(&none, Some(&img))?.finalized);
    }
    got.take(seg.finish()?);
    let seconds = t0.elapsed().as_secs_f64();
    print_stream_speed(t, seconds, seg.latency_frames(), fps);
    let (classes, scores) = (model.classes(), &got.scores);
    Ok(Segmented {
        name: seq.name.clone(),
        labels: got.labels,
        truth: seq.labels.clone(),
        logits: HostTensor::from_fn([1, classes, t], |i| scores[(i % t) * classes + i / t]),
        seconds,
    })
}

fn print_stream_speed(t: usize, seconds: f64, latency: usize, fps: f64) {
    println!(
        "  {t} frames in {seconds:.2} s: {:.0} frames/s ({:.1}x real time at {fps} fps); \
         latency {latency} frames ({:.1} s at {fps} fps) plus one window's compute",
        t as f64 / seconds,
        t as f64 / fps / seconds,
        latency as f64 / fps
    );
}

/// The newest provisional label of a stream, printed when it changes.
#[derive(Default)]
struct ProvisionalChanges {
    last: Option<i64>,
}

impl ProvisionalChanges {
    /// Prints a line when the newest frame's provisional label differs from the last one
    /// printed; `newest` is the frame the push brought.
    fn note(&mut self, layout: &Layout, provisional: &mmgcn::segmenter::Labels, newest: usize) {
        let Some(&label) = provisional.labels.last() else {
            return;
        };
        if self.last != Some(label) {
            let frame = provisional.start + provisional.labels.len() - 1;
            println!(
                "  frame {frame:>6}  provisional: {} (seen at frame {newest})",
                class_name(layout, label)
            );
            self.last = Some(label);
        }
    }
}

/// Image `k` of (1, 3, I, H, W) as (1, 3, H, W).
fn one_image(img: &HostTensor, k: usize) -> HostTensor {
    let s = img.shape();
    let plane = s[3] * s[4];
    HostTensor::from_fn([1, 3, s[3], s[4]], |i| {
        img.data()[((i / plane) * s[2] + k) * plane + i % plane]
    })
}

pub fn run(args: &SegmentArgs) -> mmgcn::Result<ExitCode> {
    let demo = args.source.input.is_empty();
    let plot = args
        .plot
        .clone()
        .or_else(|| demo.then(|| PathBuf::from("mmgcn_demo_timeline.svg")));
    // Everything that can be refused is refused before the run: the outputs, the cut.
    for out in args.output.iter().chain(&plot) {
        mmgcn::io::check_writable(out)?;
    }
    args.windows.cut()?;
    let (file, weights_said, layout, seqs) = args.source.open(args.resize, args.fps)?;
    let fps = model_fps(args.fps, &layout);
    println!("weights: {weights_said}");
    let (opened, said) = args.device.open_for(&file, &layout)?;
    let (results, device) = with_backend!(&opened, b => {
        let model = Model::load(&file, b, Some(&layout), None)?;
        let loaded = b.buffer_stats();
        println!("model: {}; device: {said}", model.kind());
        println!("layout: {}", layout.summary());
        let cut = args.windows.cut()?;
        match cut {
            Cut::Whole => println!("cut: each sequence whole, in one forward (--window 0)"),
            Cut::Windows(w, batch) => println!(
                "cut: windows of {} frames every {} frames, the logits of overlapping windows \
                 averaged per frame ({} per forward)",
                w.window,
                w.hop,
                if args.stream { "streamed, one window".to_string() } else { format!("{batch} windows") }
            ),
        }
        let results = match (args.stream, cut) {
            (false, cut) => segment_all(b, &model, &seqs, args.resize, cut)?,
            (true, Cut::Windows(w, _)) => stream_all(b, &model, &seqs, args.resize, (w, args.provisional), fps)?,
            (true, Cut::Whole) => {
                return Err(Error::Invalid {
                    what: "--stream".into(),
                    message: "needs windows (--window W, not 0)".into(),
                })
            }
        };
        if let (Some(l), Some(now)) = (loaded, b.buffer_stats()) {
            println!(
                "memory: weights {:.1} MiB, forward plan {:.1} MiB (the buffers every forward \
                 shares; with windows, one batch of windows' worth)",
                crate::forward::mib(l.allocated_bytes),
                crate::forward::mib(now.allocated_bytes.saturating_sub(l.allocated_bytes))
            );
        }
        (results, b.describe())
    });
    print_segments(&results, &layout);
    let metrics = score(&results, &layout)?;
    if let Some(out) = &args.output {
        let doc = labels_json(args, &results, &layout, (&weights_said, &device), metrics);
        write_atomic(
            out,
            serde_json::to_string_pretty(&doc)
                .unwrap_or_default()
                .as_bytes(),
        )?;
        println!("\nwrote {}", out.display());
    }
    if let Some(p) = plot {
        write_atomic(&p, timeline_svg(&results, &layout, fps).as_bytes())?;
        println!("wrote the timeline plot to {}", p.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// Each sequence's segments, as the terminal shows them.
fn print_segments(results: &[Segmented], layout: &Layout) {
    for r in results {
        println!(
            "\n{} ({} frames, {:.2} s, {:.0} frames/s):",
            r.name,
            r.labels.len(),
            r.seconds,
            r.labels.len() as f64 / r.seconds
        );
        println!("  {:>6} {:>6}  label", "start", "end");
        for s in segments(&r.labels, &[]) {
            println!(
                "  {:>6} {:>6}  {}",
                s.start,
                s.end,
                class_name(layout, s.label)
            );
        }
    }
}

/// Both kinds of metrics over the sequences that have ground truth, printed and as JSON.
fn score(
    results: &[Segmented],
    layout: &Layout,
) -> mmgcn::Result<serde_json::Map<String, serde_json::Value>> {
    let scored: Vec<(&[i64], &[i64])> = results
        .iter()
        .filter_map(|r| r.truth.as_deref().map(|t| (t, r.labels.as_slice())))
        .filter(|(t, _)| t.iter().any(|&l| l >= 0))
        .collect();
    let mut metrics = serde_json::Map::new();
    if !scored.is_empty() {
        println!();
        for variant in [Variant::Standard, Variant::Authors] {
            let rep = Report::new(variant, layout.num_classes(), &scored)?;
            print_report(&rep);
            metrics.insert(variant.to_string(), rep.to_json());
        }
    }
    Ok(metrics)
}

/// The `--output` label file: every sequence's labels and segments (and scores with
/// `--scores`), the metrics, and what ran them.
fn labels_json(
    args: &SegmentArgs,
    results: &[Segmented],
    layout: &Layout,
    (weights_said, device): (&str, &str),
    metrics: serde_json::Map<String, serde_json::Value>,
) -> serde_json::Value {
    let seqs_json: Vec<serde_json::Value> = results
        .iter()
        .map(|r| {
            let segs: Vec<serde_json::Value> = segments(&r.labels, &[])
                .iter()
                .map(|s| json!({"start": s.start, "end": s.end, "label": s.label, "name": class_name(layout, s.label)}))
                .collect();
            let mut o = json!({"name": r.name, "frames": r.labels.len(), "labels": r.labels, "segments": segs});
            if let Some(t) = &r.truth {
                o["truth"] = json!(t);
            }
            if args.scores {
                let (c, t) = (r.logits.shape()[1], r.logits.shape()[2]);
                let per_frame: Vec<Vec<f32>> = (0..t)
                    .map(|f| (0..c).map(|k| r.logits.data()[k * t + f]).collect())
                    .collect();
                o["scores"] = json!(per_frame);
            }
            o
        })
        .collect();
    json!({
        "weights": weights_said, "device": device, "layout": layout.name(),
        "classes": layout.classes(),
        "sequences": seqs_json, "metrics": metrics,
    })
}
