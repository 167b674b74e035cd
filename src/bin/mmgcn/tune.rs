//! `mmgcn tune`: measure the tunable kernels' candidates at the models' shapes on a wgpu
//! adapter, each checked against the f64 reference first; keep the winners in the tuning
//! cache, and time each model with the rule's tiles against the tuned ones.

use crate::progress::Progress;
use std::collections::BTreeMap;
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use rayon::prelude::*;

use mmgcn::backend::tune::{self, Measured, Outcome, Timer, TuneOptions, TunedCall};
use mmgcn::backend::{BackendImpl, Gpu};
use mmgcn::device::TuneMode;
use mmgcn::device::tune_cache;
use mmgcn::io::frames::sampled_frames;
use mmgcn::io::safetensors::WeightFile;
use mmgcn::layout::Layout;
use mmgcn::model::{Model, ModelKind};
use mmgcn::parity::logits_rel;
use mmgcn::{Error, ErrorStats, HostTensor, synthetic};

use crate::forward::{KindArg, parse_size};
use crate::{DeviceArgs, Opened};

#[derive(clap::Args)]
pub struct TuneArgs {
    #[command(flatten)]
    device: DeviceArgs,
    /// The models whose shapes are tuned, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "pgcn,tfgcn,mmgcn"
    )]
    model: Vec<KindArg>,
    /// Batch sizes (windows per forward), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,8")]
    n: Vec<usize>,
    /// Frames per window.
    #[arg(long, default_value_t = 120)]
    t: usize,
    /// MMGCN's camera frames, HxW.
    #[arg(long, default_value = "480x640", value_parser = parse_size)]
    image: (usize, usize),
    /// Timed runs per candidate (the median is taken), after one warm-up.
    #[arg(long, default_value_t = 5, value_parser = crate::parse_positive)]
    runs: usize,
    /// How runs are timed: auto (GPU timestamps where the adapter has them, except CPU
    /// adapters such as lavapipe: the wall clock), timestamps or wall.
    #[arg(long, default_value = "auto", value_parser = ["auto", "timestamps", "wall"])]
    timer: String,
    /// Measure and report, but write no cache.
    #[arg(long)]
    no_write: bool,
    /// Skip timing each model with the rule's tiles against the tuned ones.
    #[arg(long)]
    no_compare: bool,
    /// The seed of the weights and inputs.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// One model's seeded checkpoint and inputs at N.
struct ModelCase {
    kind: ModelKind,
    file: WeightFile,
    motion: HostTensor,
    frames: Option<HostTensor>,
}

impl ModelCase {
    fn new(kind: ModelKind, args: &TuneArgs, n: usize) -> mmgcn::Result<Self> {
        let bytes = synthetic::checkpoint_bytes(kind, args.seed, synthetic::gain(kind))?;
        let file = WeightFile::from_bytes(&bytes, &format!("synthetic {kind}"))?;
        let motion = synthetic::motion(args.seed, n, args.t, Layout::bimacs().num_nodes());
        let frames = (kind == ModelKind::Mmgcn).then(|| {
            let count = sampled_frames(args.t).len().max(1);
            synthetic::frames(args.seed, n, count, args.image)
        });
        Ok(Self {
            kind,
            file,
            motion,
            frames,
        })
    }

    fn forward(&self, b: &Gpu, model: &Model<Gpu>) -> mmgcn::Result<HostTensor> {
        model.run(b, &self.motion, self.frames.as_ref())
    }
}

pub fn run(args: &TuneArgs) -> mmgcn::Result<ExitCode> {
    if args.n.contains(&0) || args.t == 0 {
        return Err(Error::Invalid {
            what: "--n / --t".into(),
            message: format!(
                "expected sizes of at least 1, found N {:?}, T {}",
                args.n, args.t
            ),
        });
    }
    let (opened, said) = args.device.open()?;
    let Opened::Gpu(gpu) = opened else {
        return Err(Error::Invalid {
            what: "--device".into(),
            message: format!(
                "expected a wgpu adapter to tune (gpu, fallback or a name); found {said}"
            ),
        });
    };
    let ctx = Arc::clone(gpu.context());
    // MMGCN_TUNE_CACHE, else the user's cache folder.
    let cache = tune::cache_path(&ctx);
    if let Some(path) = cache.as_ref().filter(|_| !args.no_write) {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|source| Error::Io {
                path: dir.to_path_buf(),
                source,
            })?;
        }
        mmgcn::io::check_writable(path)?;
    }
    let options = TuneOptions {
        runs: args.runs,
        timer: match args.timer.as_str() {
            "timestamps" if !ctx.has_timestamps() => {
                return Err(Error::Invalid {
                    what: "--timer timestamps".into(),
                    message: format!(
                        "expected an adapter with TIMESTAMP_QUERY; {} has none",
                        ctx.adapter().name
                    ),
                });
            }
            "timestamps" => Some(Timer::Timestamps),
            "wall" => Some(Timer::WallClock),
            _ => None,
        },
        ..Default::default()
    };
    println!("tuning on {said}");
    let calls = model_calls(&gpu, args)?;
    println!(
        "{} shape classes from {} model(s) at N {:?}, T {}",
        calls.len(),
        args.model.len(),
        args.n,
        args.t
    );
    let measured = measure_all(&gpu, &calls, options)?;
    let wrong: usize = measured.iter().map(wrong_count).sum();
    match (&cache, args.no_write) {
        (Some(path), false) => {
            let entries: Vec<_> = measured
                .iter()
                .map(|m| tune::cache_entry(&ctx, m))
                .collect();
            tune_cache::write_merged(path, &entries)?;
            println!("wrote {} choice(s) to {}", entries.len(), path.display());
        }
        (None, false) => println!(
            "no cache file (none of MMGCN_TUNE_CACHE, XDG_CACHE_HOME, HOME is set): the \
             choices were not kept"
        ),
        (_, true) => println!("--no-write: the cache was left as it was"),
    }
    if !args.no_compare {
        compare_models(&gpu, args)?;
    }
    if wrong > 0 {
        println!("{wrong} candidate(s) disagreed with the reference and were never chosen (above)");
    }
    Ok(ExitCode::SUCCESS)
}

/// Every tunable call one forward of each model makes at each N, one per shape class (the
/// first met).
fn model_calls(gpu: &Gpu, args: &TuneArgs) -> mmgcn::Result<Vec<TunedCall>> {
    let mut by_class: BTreeMap<String, TunedCall> = BTreeMap::new();
    // The forwards run at the rule's tiles: what they note is only their shapes.
    let mode = gpu.context().tuned().mode();
    gpu.context().tuned().set_mode(TuneMode::Off);
    for &kind in &args.model {
        for &n in &args.n {
            let case = ModelCase::new(kind.into(), args, n)?;
            let observed = Arc::new(Mutex::new(Vec::new()));
            let b = gpu.observing(Arc::clone(&observed));
            let model = Model::load(&case.file, &b, None, Some(case.kind))?;
            case.forward(&b, &model)?;
            for call in observed.lock().unwrap_or_else(|e| e.into_inner()).drain(..) {
                by_class.entry(call.class()).or_insert(call);
            }
        }
    }
    gpu.context().tuned().set_mode(mode);
    Ok(by_class.into_values().collect())
}

/// Measures each call, printing a row each and every candidate that was refused; each winner
/// becomes the context's choice.
fn measure_all(
    gpu: &Gpu,
    calls: &[TunedCall],
    options: TuneOptions,
) -> mmgcn::Result<Vec<Measured>> {
    println!(
        "{:<34} {:>24} {:>5} {:>5}  {:<22} {:<22} {:>8}",
        "shape class", "x -> y", "tried", "wrong", "rule (ms)", "tuned (ms)", "speedup"
    );
    // The f64 reference of every call first, on every core: the same for each candidate.
    let references: Vec<tune::Reference64> = calls
        .par_iter()
        .map(tune::reference_of)
        .collect::<mmgcn::Result<_>>()?;
    let mut all = Vec::new();
    let progress = Progress::new("tune", calls.len(), "shapes");
    for (call, reference) in calls.iter().zip(&references) {
        let list = tune::candidates_on(gpu.context(), call);
        let m = tune::measure_against(gpu, call, reference, &list, options)?;
        tune::keep(gpu.context(), &m);
        progress.inc(1);
        progress.suspend(|| print_measured(&m));
        all.push(m);
    }
    if let Some(m) = all.first() {
        println!(
            "timer: {}; median of {} runs after {} warm-up",
            m.timer.name(),
            options.runs,
            options.warmup
        );
    }
    Ok(all)
}

fn wrong_count(m: &Measured) -> usize {
    m.trials
        .iter()
        .filter(|t| !matches!(t.outcome, Outcome::Timed { .. }))
        .count()
}

fn shape(s: &[usize]) -> String {
    s.iter().map(usize::to_string).collect::<Vec<_>>().join("x")
}

fn print_measured(m: &Measured) {
    let cell = |c: Option<tune::Candidate>| match c {
        Some(c) => match m.seconds_of(c) {
            Some(s) => format!("{} {:.3}", c.label(), s * 1e3),
            None => format!("{} -", c.label()),
        },
        None => "none right".into(),
    };
    let speedup = m.speedup().map_or("-".into(), |s| format!("{s:.2}x"));
    println!(
        "{:<34} {:>24} {:>5} {:>5}  {:<22} {:<22} {:>8}",
        m.call.class(),
        format!("{} -> {}", shape(&m.call.x), shape(&m.call.out)),
        m.trials.len(),
        wrong_count(m),
        cell(Some(m.default)),
        cell(m.winner),
        speedup
    );
    for t in &m.trials {
        match &t.outcome {
            Outcome::Timed { .. } => {}
            Outcome::Wrong {
                rel,
                max_abs,
                bound,
            } => println!(
                "    REFUSED {}: rel error {rel:.2e} (max abs {max_abs:.2e}) against the reference, bound {bound:.0e}",
                t.candidate.label()
            ),
            Outcome::Failed(why) => println!("    REFUSED {}: {why}", t.candidate.label()),
        }
    }
}

/// Each model at each N: forwards with the rule's tiles and with the tuned ones, interleaved
/// on the same context (medians), the tuned logits checked against the rule's first.
fn compare_models(gpu: &Gpu, args: &TuneArgs) -> mmgcn::Result<()> {
    let tuned = gpu.context().tuned();
    let mode = tuned.mode();
    println!(
        "{:<8} {:>4} {:>12} {:>12} {:>8}  (forwards interleaved, medians of {})",
        "model", "N", "rule ms", "tuned ms", "speedup", args.runs
    );
    let result = args.model.iter().try_for_each(|&kind| {
        args.n.iter().try_for_each(|&n| {
            let case = ModelCase::new(kind.into(), args, n)?;
            let model = Model::load(&case.file, gpu, None, Some(case.kind))?;
            let (rule, tuned_s) = time_interleaved(gpu, &model, &case, args.runs)?;
            println!(
                "{:<8} {:>4} {:>12.3} {:>12.3} {:>7.2}x",
                case.kind.to_string(),
                n,
                rule * 1e3,
                tuned_s * 1e3,
                rule / tuned_s
            );
            Ok(())
        })
    });
    tuned.set_mode(mode);
    result
}

/// The rule's and the tuned forward's median seconds, `runs` of each taken in turn after one
/// of each whose logits are compared.
fn time_interleaved(
    gpu: &Gpu,
    model: &Model<Gpu>,
    case: &ModelCase,
    runs: usize,
) -> mmgcn::Result<(f64, f64)> {
    let tuned = gpu.context().tuned();
    let modes = [TuneMode::Off, TuneMode::Cached];
    let mut logits = Vec::new();
    for m in modes {
        tuned.set_mode(m);
        logits.push(case.forward(gpu, model)?);
    }
    let e = ErrorStats::between(logits[1].data(), logits[0].data());
    let rel = logits_rel(gpu.precision());
    if e.rel > rel || e.non_finite > 0 {
        return Err(Error::Invalid {
            what: format!("{} with the tuned tiles", case.kind),
            message: format!(
                "expected logits within rel {rel:.0e} of the rule's; found rel {:.2e}",
                e.rel
            ),
        });
    }
    let mut times = [Vec::new(), Vec::new()];
    for _ in 0..runs {
        for (i, m) in modes.into_iter().enumerate() {
            tuned.set_mode(m);
            let t0 = Instant::now();
            case.forward(gpu, model)?;
            times[i].push(t0.elapsed().as_secs_f64());
        }
    }
    let median = |t: &mut Vec<f64>| {
        t.sort_by(f64::total_cmp);
        t[t.len() / 2]
    };
    Ok((median(&mut times[0]), median(&mut times[1])))
}
