//! Provisional streaming labels: what a shorter wait costs in accuracy, and what it costs in
//! compute. On the 40 held-out generated scenes (seeds 1000000-1000039, never trained on),
//! each demo model (TFGCN, PGCN) streams every scene one frame a push with provisional labels
//! from a window ending at the newest frame on every push (`Provisional { lag: 0,
//! every_push: true }`). The label a frame has at lag L is its provisional label in the push
//! that brings frame f + L (its final label once that is final; at L = W all are final), so
//! one stream gives every lag.
//!
//! ```text
//! cargo bench --bench provisional -- [--scenes 40] [--svg FILE] [--streams 1,2,4]
//!     [--models tfgcn,pgcn,NAME|FILE.safetensors] [--fallback]
//! ```
//!
//! Prints, per model and lag: accuracy, F1@50 and edit against the truth (standard metrics)
//! and the agreement with the final labels; the delay with which each true action change is
//! first reported (the frame whose label shows the new action at that lag), median and 90th
//! percentile; frames/s of one stream with and without provisional windows; and how many
//! 30 fps streams one model sustains on this machine's cores (K streams on K threads, each
//! its own Segmenter); with `--fallback`, one stream's frames/s on lavapipe too (its windows
//! checked against the reference there first). `--svg` draws accuracy against latency in
//! seconds. `--models` names demo models (`models/demo_NAME.safetensors`) or checkpoints.
//!
//! Before any number, a window of every length a stream runs (1 to 120 frames: its first
//! windows are shorter) is checked against the f64 reference (1e-4 relative), or the bench
//! exits 1.

use std::fmt::Write as _;
use std::time::Instant;

use mmgcn::HostTensor;
use mmgcn::backend::{Backend, BackendImpl, Cpu, Reference};
use mmgcn::io::safetensors::WeightFile;
use mmgcn::metrics::{Report, Variant};
use mmgcn::model::Model;
use mmgcn::scenes::scene;
use mmgcn::segmenter::{Provisional, Segmenter, Windows};
use mmgcn_reference::ErrorStats;

const LAGS: [usize; 7] = [0, 5, 10, 30, 60, 90, 120];
const FIRST_SEED: u64 = 1_000_000;

/// One stream's labels: `at_lag[k][f]` frame f's label at LAGS[k], and the final labels.
struct Streamed {
    at_lag: Vec<Vec<i64>>,
    finals: Vec<i64>,
}

/// Frame `f` of (1, 3, T, V, 1) as the Segmenter takes it, (1, 3, V).
fn frame(motion: &HostTensor, f: usize) -> HostTensor {
    let (t, v) = (motion.shape()[2], motion.shape()[3]);
    HostTensor::from_fn([1, 3, v], |i| {
        motion.data()[(i / v) * t * v + f * v + i % v]
    })
}

fn stream<B: Backend + Clone>(b: &B, model: &Model<B>, motion: &HostTensor) -> Streamed {
    let p = Provisional {
        lag: 0,
        every_push: true,
    };
    let mut seg = Segmenter::new(b, model, Windows::DEFAULT)
        .unwrap()
        .with_provisional(p)
        .unwrap();
    let t = motion.shape()[2];
    let mut at_lag = vec![vec![-1i64; t]; LAGS.len()];
    let mut finals = Vec::with_capacity(t);
    for newest in 0..t {
        let pushed = seg.push(&frame(motion, newest), None).unwrap();
        finals.extend(pushed.finalized.labels);
        let prov = &pushed.provisional;
        for (k, &lag) in LAGS.iter().enumerate() {
            let Some(f) = newest.checked_sub(lag) else {
                continue;
            };
            at_lag[k][f] = match f.checked_sub(prov.start) {
                Some(i) if i < prov.labels.len() => prov.labels[i],
                _ if f < finals.len() => finals[f],
                _ => -1,
            };
        }
    }
    finals.extend(seg.finish().unwrap().labels);
    // Frames within a lag of the end get their label when the stream ends: the final one.
    for labels in &mut at_lag {
        for (f, l) in labels.iter_mut().enumerate() {
            if *l == -1 {
                *l = finals[f];
            }
        }
    }
    Streamed { at_lag, finals }
}

/// Delays (frames) from each true action change to the first frame p at or after it whose
/// label at this lag, reported when frame p + lag arrived, is the new action; changes never
/// reported within 300 frames are counted apart.
fn change_delays(truth: &[i64], labels: &[i64], lag: usize) -> (Vec<usize>, usize) {
    let (mut delays, mut missed) = (Vec::new(), 0);
    for c in 1..truth.len() {
        if truth[c] == truth[c - 1] || truth[c] < 0 {
            continue;
        }
        let end = (c + 300).min(labels.len());
        match (c..end).find(|&p| labels[p] == truth[c]) {
            Some(p) => delays.push(p - c + lag),
            None => missed += 1,
        }
    }
    (delays, missed)
}

fn percentile(v: &mut [usize], q: f64) -> f64 {
    v.sort_unstable();
    v.get(((v.len() as f64 - 1.0) * q).round() as usize)
        .map_or(f64::NAN, |&x| x as f64)
}

/// Frames/s of one stream of `motion`, with or without provisional windows.
fn frames_per_second<B: Backend + Clone>(
    b: &B,
    model: &Model<B>,
    motion: &HostTensor,
    provisional: bool,
) -> f64 {
    let mut seg = Segmenter::new(b, model, Windows::DEFAULT).unwrap();
    if provisional {
        seg = seg
            .with_provisional(Provisional {
                lag: 0,
                every_push: true,
            })
            .unwrap();
    }
    let t = motion.shape()[2];
    let t0 = Instant::now();
    for f in 0..t {
        seg.push(&frame(motion, f), None).unwrap();
    }
    seg.finish().unwrap();
    t as f64 / t0.elapsed().as_secs_f64()
}

/// The slowest stream's frames/s with `k` streams at once, one thread each.
fn concurrent_fps(cpu: &Cpu, model: &Model<Cpu>, motion: &HostTensor, k: usize) -> f64 {
    std::thread::scope(|scope| {
        let runs: Vec<_> = (0..k)
            .map(|_| scope.spawn(|| frames_per_second(cpu, model, motion, true)))
            .collect();
        runs.into_iter()
            .map(|r| r.join().unwrap())
            .fold(f64::INFINITY, f64::min)
    })
}

/// The windows a stream runs, checked against the f64 reference before anything is timed.
fn check_windows<B: Backend>(file: &WeightFile, b: &B, model: &Model<B>, motion: &HostTensor) {
    let reference = Model::load(file, &Reference, None, None).unwrap();
    let v = motion.shape()[3];
    let t = motion.shape()[2];
    // A stream with a provisional window every push runs one of every length up to W.
    for len in 1..=Windows::DEFAULT.window {
        let m = HostTensor::from_fn([1, 3, len, v, 1], |i| {
            let (c, rest) = (i / (len * v), i % (len * v));
            motion.data()[c * t * v + rest]
        });
        let got = model.run(b, &m, None).unwrap();
        let want = reference.run(&Reference, &m, None).unwrap();
        let e = ErrorStats::between(got.data(), want.data());
        if !(e.rel <= 1e-4 && e.non_finite == 0) {
            eprintln!(
                "a {len}-frame window on {} is off the reference: {e}; nothing measured",
                b.describe()
            );
            std::process::exit(1);
        }
    }
}

struct Options {
    scenes: u64,
    svg: Option<String>,
    streams: Vec<usize>,
    /// Demo model names (`models/demo_NAME.safetensors`) or checkpoint paths.
    models: Vec<String>,
    /// Also time one stream on the CPU fallback adapter (lavapipe).
    fallback: bool,
}

fn options() -> Options {
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1).cloned())
    };
    Options {
        scenes: value("--scenes").map_or(40, |v| v.parse().expect("--scenes N")),
        svg: value("--svg"),
        streams: value("--streams").map_or(vec![1, 2, 4], |v| {
            v.split(',')
                .map(|k| k.parse().expect("--streams K,K,..."))
                .collect()
        }),
        models: value("--models").map_or(vec!["tfgcn".into(), "pgcn".into()], |v| {
            v.split(',').map(str::to_string).collect()
        }),
        fallback: args.iter().any(|a| a == "--fallback"),
    }
}

/// Accuracy per lag of each model, for the plot.
type Curve = (String, Vec<f64>);

fn measure(name: &str, o: &Options, cpu: &Cpu) -> Curve {
    let path = if name.ends_with(".safetensors") {
        name.to_string()
    } else {
        format!(
            "{}/models/demo_{name}.safetensors",
            env!("CARGO_MANIFEST_DIR")
        )
    };
    let file = WeightFile::open(&path).unwrap();
    let model = Model::load(&file, cpu, None, None).unwrap();
    let scenes: Vec<_> = (0..o.scenes).map(|i| scene(FIRST_SEED + i)).collect();
    check_windows(&file, cpu, &model, &scenes[0].motion);
    let runs: Vec<Streamed> = scenes
        .iter()
        .map(|s| stream(cpu, &model, &s.motion))
        .collect();
    let truths: Vec<&[i64]> = scenes
        .iter()
        .map(|s| s.labels.as_deref().expect("scenes are labelled"))
        .collect();
    println!(
        "\n{name}: {} scenes, {} frames, windows of 120 every 30 frames",
        scenes.len(),
        truths.iter().map(|t| t.len()).sum::<usize>()
    );
    println!(
        "| lag (frames) | latency (s) | accuracy | F1@50 | edit | agrees with final | change reported after, median / p90 (s) | missed |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let curve = LAGS
        .iter()
        .enumerate()
        .map(|(k, &lag)| lag_row(model.classes(), &truths, &runs, k, lag))
        .collect();
    let motion = &scenes[0].motion;
    let (plain, with) = (
        frames_per_second(cpu, &model, motion, false),
        frames_per_second(cpu, &model, motion, true),
    );
    print_fps(&cpu.describe(), plain, with);
    if o.fallback {
        fallback_fps(&file, motion);
    }
    for &k in &o.streams {
        let fps = concurrent_fps(cpu, &model, motion, k);
        println!(
            "{k} streams at once, provisional every push: the slowest at {fps:.0} frames/s ({})",
            if fps >= 30.0 {
                "sustains 30 fps"
            } else {
                "below 30 fps"
            }
        );
    }
    (name.to_string(), curve)
}

/// The table's row for lag index `k` (`lag` frames): accuracy, F1@50, edit, agreement with
/// the final labels, how late changes are reported; its accuracy, for the curve.
fn lag_row(classes: usize, truths: &[&[i64]], runs: &[Streamed], k: usize, lag: usize) -> f64 {
    let pairs: Vec<(&[i64], &[i64])> = truths
        .iter()
        .zip(runs)
        .map(|(t, r)| (*t, r.at_lag[k].as_slice()))
        .collect();
    let report = Report::new(Variant::Standard, classes, &pairs).unwrap();
    let (same, all) = runs.iter().fold((0, 0), |(s, a), r| {
        let same = r.at_lag[k]
            .iter()
            .zip(&r.finals)
            .filter(|(x, y)| x == y)
            .count();
        (s + same, a + r.finals.len())
    });
    let (mut delays, mut missed) = (Vec::new(), 0);
    for (t, r) in truths.iter().zip(runs) {
        let (d, m) = change_delays(t, &r.at_lag[k], lag);
        delays.extend(d);
        missed += m;
    }
    let changes = delays.len() + missed;
    println!(
        "| {lag} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2}% | {:.2} / {:.2} | {missed} of {changes} |",
        lag as f64 / 30.0,
        report.accuracy,
        report.f1_at[2],
        report.edit,
        100.0 * same as f64 / all as f64,
        percentile(&mut delays, 0.5) / 30.0,
        percentile(&mut delays, 0.9) / 30.0,
    );
    report.accuracy
}

fn print_fps(device: &str, plain: f64, with: f64) {
    println!(
        "one stream on {device}: {plain:.0} frames/s ({:.2} ms a push) final labels only, \
         {with:.0} frames/s ({:.2} ms a push) with a provisional window every push",
        1e3 / plain,
        1e3 / with
    );
}

/// One stream on the CPU fallback adapter (lavapipe), its windows checked first.
#[cfg(feature = "gpu")]
fn fallback_fps(file: &WeightFile, motion: &HostTensor) {
    use mmgcn::backend::Gpu;
    use mmgcn::device::{AdapterChoice, Context};
    let gpu = match Context::new(&AdapterChoice::Fallback) {
        Ok(c) => Gpu::new(std::sync::Arc::new(c)),
        Err(e) => return eprintln!("no fallback adapter ({e}): not timed there"),
    };
    let model = Model::load(file, &gpu, None, None).unwrap();
    check_windows(file, &gpu, &model, motion);
    let (plain, with) = (
        frames_per_second(&gpu, &model, motion, false),
        frames_per_second(&gpu, &model, motion, true),
    );
    print_fps(&gpu.describe(), plain, with);
}

#[cfg(not(feature = "gpu"))]
fn fallback_fps(_: &WeightFile, _: &HostTensor) {
    eprintln!("built without the gpu feature: not timed on the fallback adapter");
}

/// Accuracy (y) against latency in seconds (x), one line per model.
fn svg(curves: &[Curve]) -> String {
    let (w, h, left, bottom) = (560.0, 340.0, 60.0, 40.0);
    let lo = curves
        .iter()
        .flat_map(|c| c.1.iter().copied())
        .fold(f64::INFINITY, f64::min)
        .floor()
        - 1.0;
    let x = |lag: usize| left + (w - left - 20.0) * lag as f64 / 120.0;
    let y = |acc: f64| (h - bottom) - (h - bottom - 20.0) * (acc - lo) / (100.0 - lo);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    let _ = writeln!(
        s,
        "<line x1=\"{left}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"black\"/>",
        h - bottom,
        w - 20.0,
        h - bottom
    );
    let _ = writeln!(
        s,
        "<line x1=\"{left}\" y1=\"20\" x2=\"{left}\" y2=\"{}\" stroke=\"black\"/>",
        h - bottom
    );
    for &lag in &LAGS {
        let _ = writeln!(
            s,
            "<text x=\"{:.1}\" y=\"{}\" text-anchor=\"middle\">{:.1}</text>",
            x(lag),
            h - bottom + 16.0,
            lag as f64 / 30.0
        );
    }
    for k in 0..=4 {
        let acc = lo + (100.0 - lo) * k as f64 / 4.0;
        let _ = writeln!(
            s,
            "<text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{acc:.0}</text>",
            left - 6.0,
            y(acc) + 4.0
        );
    }
    let _ = writeln!(
        s,
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">latency (s at 30 fps): how long after its frame a label is given</text>",
        (left + w) / 2.0,
        h - 6.0
    );
    let _ = writeln!(
        s,
        "<text x=\"14\" y=\"{}\" transform=\"rotate(-90 14 {})\" text-anchor=\"middle\">accuracy (%)</text>",
        h / 2.0,
        h / 2.0
    );
    for (i, (name, curve)) in curves.iter().enumerate() {
        let colour = ["#1f77b4", "#d62728", "#2ca02c"][i % 3];
        let points: Vec<String> = LAGS
            .iter()
            .zip(curve)
            .map(|(&lag, &acc)| format!("{:.1},{:.1}", x(lag), y(acc)))
            .collect();
        let _ = writeln!(
            s,
            "<polyline fill=\"none\" stroke=\"{colour}\" stroke-width=\"2\" points=\"{}\"/>",
            points.join(" ")
        );
        let _ = writeln!(
            s,
            "<text x=\"{}\" y=\"{}\" fill=\"{colour}\">{name}</text>",
            w - 120.0,
            40.0 + 16.0 * i as f64
        );
    }
    s.push_str("</svg>\n");
    s
}

fn main() {
    let o = options();
    let cpu = Cpu::new();
    let curves: Vec<Curve> = o.models.iter().map(|m| measure(m, &o, &cpu)).collect();
    if let Some(path) = &o.svg {
        std::fs::write(path, svg(&curves)).unwrap();
        println!("\nwrote {path}");
    }
}
