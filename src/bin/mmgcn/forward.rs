//! `mmgcn forward`: one checkpoint on one input file, logits out; the parity command for any
//! checkpoint, with a debug mode that compares every layer with the CPU reference.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use mmgcn::backend::{Backend, BackendImpl, Reference};
use mmgcn::device::Precision;
use mmgcn::io::frames::{check_frame_count, load_frames};
use mmgcn::io::safetensors::{WeightFile, save_f32};
use mmgcn::layout::Layout;
use mmgcn::model::debug::{Tolerance, compare_backends};
use mmgcn::model::{Model, ModelKind, check_image, check_motion};
use mmgcn::parity::Bound;
use mmgcn::{Error, ErrorStats, HostTensor};

use crate::{DeviceArgs, Opened, with_backend};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum KindArg {
    Pgcn,
    Tfgcn,
    Mmgcn,
}

impl From<KindArg> for ModelKind {
    fn from(k: KindArg) -> Self {
        match k {
            KindArg::Pgcn => ModelKind::Pgcn,
            KindArg::Tfgcn => ModelKind::Tfgcn,
            KindArg::Mmgcn => ModelKind::Mmgcn,
        }
    }
}

#[derive(clap::Args)]
pub struct ForwardArgs {
    #[command(flatten)]
    device: DeviceArgs,
    /// A safetensors checkpoint under the authors' state-dict names.
    #[arg(long, value_name = "FILE")]
    weights: PathBuf,
    #[command(flatten)]
    graph: crate::GraphArg,
    /// A safetensors file with `motion` (N, C, T, V, 1) in the checkpoint's layout, any
    /// N >= 1 and T >= 1, and for MMGCN
    /// `image` (N, 3, Ti, H, W) in [0, 1]. Other tensors are ignored, except `logits` (a golden
    /// fixture's), which the output is compared with.
    #[arg(long, value_name = "FILE")]
    input: PathBuf,
    /// Where to write `logits` (N, classes, T) as float32 safetensors.
    #[arg(long, value_name = "FILE")]
    output: Option<PathBuf>,
    /// MMGCN: camera frames as PNG / JPEG files, in order, for an input of one window (N = 1)
    /// without an `image` tensor; as many as 1 fps sampling gives for its T (15, 45, 75, ...).
    #[arg(long, value_name = "FILE", num_args = 1..)]
    frames: Vec<PathBuf>,
    /// Resize every frame to HxW (e.g. 480x640); without it, frames must share one size.
    #[arg(long, value_name = "HxW", value_parser = parse_size)]
    resize: Option<(usize, usize)>,
    /// Refuse a checkpoint of any other kind.
    #[arg(long, value_enum)]
    model: Option<KindArg>,
    /// Run the forward this many times and report the steady-state time and allocations.
    #[arg(long, default_value_t = 1, value_name = "N", value_parser = crate::parse_positive)]
    repeat: usize,
    /// After the timed forwards, run one more with every op timed on its own (on a wgpu
    /// adapter, every dispatch submitted and waited for alone) and print each one's share of
    /// the time; on the CPU executor also each conv's and graph op's GFLOP/s.
    #[arg(long)]
    profile: bool,
    /// Run the chosen adapter and the CPU reference, compare every layer, name the first
    /// beyond tolerance; exit 1 if there is one.
    #[arg(long)]
    debug: bool,
    /// Debug mode's tolerance: max abs difference <= 1e-6 + REL x max|reference| per layer
    /// (default 1e-4, or 1e-2 with --precision f16).
    #[arg(long, value_name = "REL")]
    tolerance: Option<f64>,
}

pub fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let (h, w) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected HxW such as 480x640, found `{s}`"))?;
    // The scene camera's limit bounds every frame size the CLI allocates (--resize, --frames).
    let most = mmgcn::scenes::camera::Camera::MAX_SIDE;
    let parse = |v: &str| {
        v.trim()
            .parse::<usize>()
            .ok()
            .filter(|&n| n > 0 && n <= most)
            .ok_or_else(|| format!("expected HxW with each side 1 to {most} pixels, found `{s}`"))
    };
    Ok((parse(h)?, parse(w)?))
}

/// An input-file error names the file.
fn in_file(path: &Path, e: Error) -> Error {
    match e {
        Error::Invalid { what, message } => Error::Invalid {
            what: format!("{}: {what}", path.display()),
            message,
        },
        other => other,
    }
}

fn read_motion(path: &Path, input: &WeightFile, layout: &Layout) -> mmgcn::Result<HostTensor> {
    let Some(stored) = input.get("motion")? else {
        let names: Vec<&str> = input.names().take(8).collect();
        return Err(Error::Invalid {
            what: path.display().to_string(),
            message: format!(
                "no `motion` tensor (expected (N, {}, T, {}, 1)); found {names:?}",
                layout.channels(),
                layout.num_nodes()
            ),
        });
    };
    check_motion(&stored.tensor, layout).map_err(|e| in_file(path, e))
}

pub fn run(args: &ForwardArgs) -> mmgcn::Result<ExitCode> {
    if let Some(out) = &args.output {
        mmgcn::io::check_writable(out)?;
    }
    let file = WeightFile::open(&args.weights)?;
    let layout = Layout::for_checkpoint(&file, args.graph.layout()?.as_ref())?;
    let input = WeightFile::open(&args.input)?;
    let motion = read_motion(&args.input, &input, &layout)?;
    let kind = ModelKind::recognise(&file)?;
    if let Some(want) = args.model.map(ModelKind::from).filter(|w| *w != kind) {
        return Err(Error::Invalid {
            what: args.weights.display().to_string(),
            message: format!("holds a {kind} checkpoint, but --model asked for {want}"),
        });
    }
    let image = camera_frames(args, &input, &motion, kind)?;
    let inputs = (&motion, image.as_ref());
    let s = motion.shape();
    print!(
        "{kind} from {}; motion (N {}, T {}, V {})",
        args.weights.display(),
        s[0],
        s[2],
        s[3]
    );
    match &image {
        Some(i) => println!(
            ", image ({} frames of {}x{})",
            i.shape()[2],
            i.shape()[3],
            i.shape()[4]
        ),
        None => println!(),
    }
    let (opened, said) = match args.debug {
        true => args.device.open()?,
        false => args.device.open_for(&file, &layout)?,
    };
    if args.debug {
        return debug(args, (&file, &layout), inputs, &opened, &said);
    }
    println!("device: {said}");
    if let Opened::Gpu(g) = &opened {
        let ctx = g.context();
        crate::print_kernels(ctx);
    }
    let logits = with_backend!(&opened, b => forward_on(b, &file, &layout, inputs, args)?);
    let device = match &opened {
        Opened::Gpu(g) => g.context().adapter().to_string(),
        Opened::Cpu(c) => c.describe(),
        Opened::Reference(_) => "cpu reference".to_string(),
    };
    let precision = opened.precision();
    let verdict = compare_with_stored(&args.input, &input, &logits, precision)?;
    if let Some(out) = &args.output {
        let meta = BTreeMap::from([
            ("model".to_string(), kind.to_string()),
            ("weights".to_string(), args.weights.display().to_string()),
            ("device".to_string(), device),
        ]);
        save_f32(out, &[("logits", &logits)], &meta)?;
        println!("wrote logits {:?} to {}", logits.shape(), out.display());
    }
    Ok(verdict)
}

/// MMGCN's camera frames, from the input's `image` or `--frames`; `None` for the motion-only
/// models, and an error where the model and the input disagree.
fn camera_frames(
    args: &ForwardArgs,
    input: &WeightFile,
    motion: &HostTensor,
    kind: ModelKind,
) -> mmgcn::Result<Option<HostTensor>> {
    let from_files = if args.frames.is_empty() {
        None
    } else {
        if input.contains("image") {
            return Err(Error::Invalid {
                what: "--frames".into(),
                message: format!("{} already has an `image` tensor", args.input.display()),
            });
        }
        if motion.shape()[0] != 1 {
            return Err(Error::Invalid {
                what: "--frames".into(),
                message: format!(
                    "gives the frames of one window, but the input has {} windows",
                    motion.shape()[0]
                ),
            });
        }
        check_frame_count(args.frames.len(), motion.shape()[2])?;
        Some(load_frames(&args.frames, args.resize)?)
    };
    let stored_image = input.get("image")?.map(|s| s.tensor);
    let stored_image = stored_image.as_ref().or(from_files.as_ref());
    Ok(match (stored_image, kind) {
        (Some(_), ModelKind::Pgcn | ModelKind::Tfgcn) => {
            return Err(Error::Invalid {
                what: args.input.display().to_string(),
                message: format!("has camera frames, but {kind} takes motion only"),
            });
        }
        (None, ModelKind::Mmgcn) => {
            return Err(Error::Invalid {
                what: args.input.display().to_string(),
                message: "no `image` tensor (or --frames): MMGCN needs camera frames \
                          (N, 3, Ti, H, W) as well as `motion`"
                    .into(),
            });
        }
        (Some(stored), _) => {
            check_image(stored, motion.shape()[0]).map_err(|e| in_file(&args.input, e))?;
            Some(stored.clone())
        }
        (None, _) => None,
    })
}

/// `--debug`: the chosen executor and the reference layer by layer; exit 1 at a layer beyond
/// the tolerance.
fn debug(
    args: &ForwardArgs,
    (file, layout): (&WeightFile, &Layout),
    inputs: (&HostTensor, Option<&HostTensor>),
    opened: &Opened,
    said: &str,
) -> mmgcn::Result<ExitCode> {
    let precision = opened.precision();
    let default = Tolerance::for_precision(precision);
    let tolerance = Tolerance {
        rel: args.tolerance.unwrap_or(default.rel),
        ..default
    };
    if matches!(opened, Opened::Reference(_)) {
        return Err(Error::Invalid {
            what: "--debug".into(),
            message: "compares an executor with the CPU reference: choose an adapter or \
                      --device cpu, not --device reference"
                .into(),
        });
    }
    let t0 = Instant::now();
    let cmp = with_backend!(opened, b => compare_backends(file, Some(layout), inputs, b, &Reference, tolerance))?;
    println!("device: {said}");
    if let Opened::Gpu(g) = opened {
        let ctx = g.context();
        crate::print_kernels(ctx);
    }
    println!("{cmp}");
    println!("({:.2} s)", t0.elapsed().as_secs_f64());
    Ok(if cmp.first_beyond().is_some() {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// Compares `logits` with the input's stored `logits`, when it has them, under the golden
/// tests' bound (or the relative one without a golden record beside the input). Exit code 1
/// when they part by more, saying by how much; an input without `logits` is not compared.
fn compare_with_stored(
    path: &Path,
    input: &WeightFile,
    logits: &HostTensor,
    precision: Precision,
) -> mmgcn::Result<ExitCode> {
    let Some(stored) = input.get("logits")? else {
        return Ok(ExitCode::SUCCESS);
    };
    if stored.tensor.shape() != logits.shape() {
        return Err(Error::Invalid {
            what: format!("{}: `logits`", path.display()),
            message: format!(
                "expected the output's shape {:?} to compare with, found {:?}",
                logits.shape(),
                stored.tensor.shape()
            ),
        });
    }
    let e = ErrorStats::between(logits.data(), stored.tensor.data());
    let (same, frames) = mmgcn::metrics::same_argmax(logits, &stored.tensor)?;
    println!(
        "against the input's `logits`: {e}; the same argmax class on {same} of {frames} frames \
         ({:.2}%)",
        100.0 * same as f64 / frames.max(1) as f64
    );
    let bound = Bound::for_logits_of(path, precision);
    match bound.excess(&e) {
        None => {
            println!("within tolerance ({precision}): {bound}");
            Ok(ExitCode::SUCCESS)
        }
        Some(times) => {
            println!("BEYOND TOLERANCE ({precision}): {times:.2} x the bound; {bound}");
            Ok(ExitCode::from(1))
        }
    }
}

pub fn mib(bytes: u64) -> f64 {
    bytes as f64 / (1024.0 * 1024.0)
}

/// The times of `repeat - 1` more forwards, sorted.
fn repeat_forwards<B: Backend>(
    b: &B,
    model: &Model<B>,
    (motion, image): (&HostTensor, Option<&HostTensor>),
    repeat: usize,
) -> mmgcn::Result<Vec<Duration>> {
    let mut times = Vec::new();
    for _ in 1..repeat.max(1) {
        let t = Instant::now();
        model.run(b, motion, image)?;
        times.push(t.elapsed());
    }
    times.sort();
    Ok(times)
}

/// One more forward with each op timed on its own, printed by op.
fn print_profile<B: Backend>(
    b: &B,
    model: &Model<B>,
    (motion, image): (&HostTensor, Option<&HostTensor>),
) -> mmgcn::Result<()> {
    b.set_profiling(true)?;
    model.run(b, motion, image)?;
    let mut profile = b.profile();
    b.set_profiling(false)?;
    profile.sort_by(|x, y| y.1.seconds.total_cmp(&x.1.seconds));
    let total: f64 = profile.iter().map(|(_, t)| t.seconds).sum();
    println!("profile of one forward, each op on its own ({total:.3} s in all):");
    for (name, t) in profile {
        // The CPU executor counts its convs' and graph ops' FLOPs (the direct form's).
        let rate = if t.flops > 0 && t.seconds > 0.0 {
            format!(
                " {:>8.3} GFLOP {:>7.1} GFLOP/s",
                t.flops as f64 * 1e-9,
                t.flops as f64 * 1e-9 / t.seconds
            )
        } else {
            String::new()
        };
        println!(
            "  {name:<24} {:>5} dispatches {:>9.4} s {:>5.1}%{rate}",
            t.dispatches,
            t.seconds,
            100.0 * t.seconds / total
        );
    }
    Ok(())
}

fn forward_on<B: Backend>(
    b: &B,
    file: &WeightFile,
    layout: &Layout,
    (motion, image): (&HostTensor, Option<&HostTensor>),
    args: &ForwardArgs,
) -> mmgcn::Result<HostTensor> {
    let t0 = Instant::now();
    let model = Model::load(file, b, Some(layout), None)?;
    let loaded = b.buffer_stats();
    println!(
        "loaded in {:.3} s ({} classes)",
        t0.elapsed().as_secs_f64(),
        model.classes()
    );
    let t1 = Instant::now();
    let before = b.device_stats();
    let logits = model.run(b, motion, image)?;
    let first = t1.elapsed();
    let after_first = b.buffer_stats();
    if let (Some(s0), Some(s1)) = (before, b.device_stats()) {
        println!(
            "per forward: {} dispatches, {} submits, {:.1} MiB bound by the kernels (read and \
             written; an upper bound of the bytes they move), {:.2} GFLOP in the conv and graph \
             kernels",
            s1.dispatches - s0.dispatches,
            s1.submits - s0.submits,
            mib(s1.bytes_bound - s0.bytes_bound),
            (s1.flops - s0.flops) as f64 * 1e-9
        );
    }
    let times = repeat_forwards(b, &model, (motion, image), args.repeat)?;
    println!(
        "first forward {:.3} s (includes compiling kernels on first use)",
        first.as_secs_f64()
    );
    if !times.is_empty() {
        let median = times[times.len() / 2].as_secs_f64();
        println!(
            "{} more forwards: median {:.4} s, best {:.4} s, {:.1} windows/s",
            times.len(),
            median,
            times[0].as_secs_f64(),
            motion.shape()[0] as f64 / median
        );
    }
    if args.profile {
        print_profile(b, &model, (motion, image))?;
    }
    if let (Some(loaded), Some(first), Some(end)) = (loaded, after_first, b.buffer_stats()) {
        let later = if times.is_empty() {
            String::new()
        } else {
            format!(
                "; by the {} after it: {}",
                times.len(),
                end.allocations - first.allocations
            )
        };
        println!(
            "memory: weights {:.1} MiB, forward plan {:.1} MiB (buffers made by the first \
             forward: {}{later})",
            mib(loaded.allocated_bytes),
            mib(first.allocated_bytes.saturating_sub(loaded.allocated_bytes)),
            first.allocations - loaded.allocations,
        );
    }
    Ok(logits)
}
