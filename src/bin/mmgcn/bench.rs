//! `mmgcn bench`: whole-model throughput on the chosen device, on seeded full-width weights
//! and inputs (`mmgcn::synthetic`: no file needed), every timed cell first checked against
//! the f64 reference; optionally PyTorch on the same weights and inputs beside it.
//!
//! Which windows a cell checks: every window of a batch of up to 3; beyond that the first,
//! the last and one seeded interior window. Windows never mix in these models (every op is
//! per window), so an indexing fault shows at the batch's edges (tile and chunk edges along
//! N) or anywhere inside, which the random window samples; and the reference costs 15 to
//! 100 s of one core per full-width window, so all 32 of a batch would take an hour.
//! The reference logits can be computed beforehand (`--write-reference`, on any machine)
//! and read back (`--reference`), so that a machine lent for minutes spends none on them.

use crate::progress::Progress;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use mmgcn::backend::{Backend, BackendImpl, Reference};
use mmgcn::device::Precision;
use mmgcn::io::frames::sampled_frames;
use mmgcn::io::safetensors::{WeightFile, save_f32};
use mmgcn::io::write_atomic;
use mmgcn::layout::Layout;
use mmgcn::model::{Model, ModelKind};
use mmgcn::parity::{Bound, logits_rel};
use mmgcn::{Error, ErrorStats, HostTensor, synthetic};

use crate::forward::{KindArg, parse_size};
use crate::{DeviceArgs, Opened, with_backend};

mod torch;

#[derive(clap::Args)]
pub struct BenchArgs {
    #[command(flatten)]
    device: DeviceArgs,
    /// The models, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "pgcn,tfgcn,mmgcn"
    )]
    model: Vec<KindArg>,
    /// Frames per window.
    #[arg(long, default_value_t = 120)]
    t: usize,
    /// Batch sizes (windows per forward), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,8,32")]
    n: Vec<usize>,
    /// MMGCN's camera frames, HxW (1 fps: 4 frames for T = 120).
    #[arg(long, default_value = "480x640", value_parser = parse_size)]
    image: (usize, usize),
    /// Timed forwards per cell, after the checked one.
    #[arg(long, default_value_t = 5, value_parser = crate::parse_positive)]
    runs: usize,
    /// The seed of the weights and inputs.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Reference logits written beforehand by --write-reference; a window it lacks is an
    /// error. Without it the reference runs here (minutes at full width).
    #[arg(long, value_name = "FILE", conflicts_with = "write_reference")]
    reference: Option<PathBuf>,
    /// Compute the reference logits of every window the cells check, write them here, and
    /// time nothing.
    #[arg(long, value_name = "FILE")]
    write_reference: Option<PathBuf>,
    /// benches/pytorch/baseline.py: also time PyTorch eager on the same weights and inputs,
    /// its logits checked the same way.
    #[arg(long, value_name = "FILE")]
    torch_script: Option<PathBuf>,
    /// The interpreter with torch and numpy for --torch-script.
    #[arg(long, default_value = "python3", value_name = "PYTHON")]
    torch_python: String,
    /// Where PyTorch runs: cuda or cpu.
    #[arg(long, default_value = "cuda", value_parser = ["cuda", "cpu"])]
    torch_device: String,
    /// PyTorch's precisions: f32 (TF32 off), tf32 (cuDNN / cuBLAS TF32), f16 (autocast).
    #[arg(long, value_delimiter = ',', default_value = "f32,tf32,f16",
          value_parser = ["f32", "tf32", "f16"])]
    torch_precisions: Vec<String>,
    /// Write every cell's figures here as JSON.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

/// One timed (or failed) cell, as the JSON holds it.
#[derive(Clone, Debug)]
pub struct Row {
    pub model: ModelKind,
    pub n: usize,
    /// `ours` or `torch`.
    pub runner: &'static str,
    /// f32, f16, or PyTorch's f32 / tf32 / f16.
    pub precision: String,
    /// Median and best seconds per forward; None when the cell failed.
    pub seconds: Option<(f64, f64)>,
    /// The comparison with the reference, or why the cell has no time.
    pub checked: Result<Checked, String>,
}

#[derive(Clone, Debug)]
pub struct Checked {
    pub windows: Vec<usize>,
    pub max_abs: f64,
    pub rel: f64,
    pub bound: f64,
}

pub fn run(args: &BenchArgs) -> mmgcn::Result<ExitCode> {
    if let Some(script) = args.torch_script.as_ref().filter(|s| !s.is_file()) {
        return Err(Error::Io {
            path: script.clone(),
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                "no such script (--torch-script)",
            ),
        });
    }
    for out in args.json.iter().chain(&args.write_reference) {
        mmgcn::io::check_writable(out)?;
    }
    if args.n.contains(&0) || args.t == 0 {
        return Err(Error::Invalid {
            what: "--n / --t".into(),
            message: format!(
                "expected sizes of at least 1, found N {:?}, T {}",
                args.n, args.t
            ),
        });
    }
    if let Some(path) = &args.write_reference {
        return write_reference(args, path).map(|()| ExitCode::SUCCESS);
    }
    let known = match &args.reference {
        Some(path) => References::read(path, args)?,
        None => References::default(),
    };
    let (opened, said) = args.device.open()?;
    println!("device: {said}");
    let mut rows = Vec::new();
    for &kind in &args.model {
        let kind = ModelKind::from(kind);
        let cells = Cells::new(kind, args);
        let want = known.logits(&cells, args.reference.is_some())?;
        rows.extend(with_backend!(&opened, b => time_ours(b, &cells, &want, args))?);
        if let Some(script) = &args.torch_script {
            rows.extend(torch::time(script, &cells, &want, args)?);
        }
    }
    print_rows(&rows);
    if let Some(path) = &args.json {
        write_json(path, &opened, &said, &rows)?;
    }
    let failed = rows.iter().filter(|r| r.checked.is_err()).count();
    if failed > 0 {
        println!("{failed} cell(s) failed: no time is reported for them");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

/// One model's cells: its seeded checkpoint, and the inputs of the largest batch (a smaller
/// batch is its first windows).
pub struct Cells {
    pub kind: ModelKind,
    /// The seeded checkpoint's safetensors bytes (PyTorch reads them too) and the file.
    pub bytes: Vec<u8>,
    pub file: WeightFile,
    pub motion: HostTensor,
    pub frames: Option<HostTensor>,
    pub batches: Vec<usize>,
    pub seed: u64,
}

impl Cells {
    fn new(kind: ModelKind, args: &BenchArgs) -> Self {
        let most = args.n.iter().copied().max().unwrap_or(1);
        let bytes = synthetic::checkpoint_bytes(kind, args.seed, synthetic::gain(kind))
            .expect("generated shapes are valid");
        let file = WeightFile::from_bytes(&bytes, &format!("synthetic {kind}"))
            .expect("a serialised checkpoint reads back");
        let motion = synthetic::motion(args.seed, most, args.t, Layout::bimacs().num_nodes());
        let frames = (kind == ModelKind::Mmgcn).then(|| {
            let count = sampled_frames(args.t).len().max(1);
            synthetic::frames(args.seed, most, count, args.image)
        });
        Self {
            kind,
            bytes,
            file,
            motion,
            frames,
            batches: args.n.clone(),
            seed: args.seed,
        }
    }

    /// The first `n` windows' inputs.
    pub fn inputs(&self, n: usize) -> (HostTensor, Option<HostTensor>) {
        (
            self.motion.batch(0, n),
            self.frames.as_ref().map(|f| f.batch(0, n)),
        )
    }

    /// The windows a batch of `n` is checked on (module doc).
    pub fn checked(&self, n: usize) -> Vec<usize> {
        if n <= 3 {
            return (0..n).collect();
        }
        let stream = self.seed ^ (n as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        let interior = 1 + (stream % (n as u64 - 2)) as usize;
        vec![0, interior, n - 1]
    }

    /// Every window some batch checks.
    fn all_checked(&self) -> BTreeSet<usize> {
        self.batches.iter().flat_map(|&n| self.checked(n)).collect()
    }

    /// The key of window `i`'s reference logits: what determines them.
    fn key(&self, i: usize) -> String {
        let t = self.motion.shape()[2];
        let image = match &self.frames {
            Some(f) => format!(".{}x{}", f.shape()[3], f.shape()[4]),
            None => String::new(),
        };
        format!(
            "{}.seed{}.gain{}.t{t}{image}.w{i}",
            self.kind.to_string().to_lowercase(),
            self.seed,
            synthetic::gain(self.kind)
        )
    }
}

/// The reference logits (1, classes, T) of single windows, by [`Cells::key`].
#[derive(Default)]
struct References(BTreeMap<String, HostTensor>);

impl References {
    fn read(path: &Path, args: &BenchArgs) -> mmgcn::Result<Self> {
        let file = WeightFile::open(path)?;
        let seed = file.metadata().get("seed").cloned().unwrap_or_default();
        if seed != args.seed.to_string() {
            return Err(Error::Invalid {
                what: path.display().to_string(),
                message: format!(
                    "expected reference logits for seed {}, found seed `{seed}`",
                    args.seed
                ),
            });
        }
        let tensors = file
            .names()
            .map(|n| Ok((n.to_string(), file.tensor(n)?)))
            .collect::<mmgcn::Result<_>>()?;
        Ok(Self(tensors))
    }

    /// The checked windows' reference logits of one model, by window; computed here for any
    /// window the file lacks, unless a file was given (then a missing one is an error).
    fn logits(&self, cells: &Cells, from_file: bool) -> mmgcn::Result<BTreeMap<usize, HostTensor>> {
        let mut out = BTreeMap::new();
        let mut missing = Vec::new();
        for i in cells.all_checked() {
            match self.0.get(&cells.key(i)) {
                Some(t) => {
                    out.insert(i, t.clone());
                }
                None => missing.push(i),
            }
        }
        if from_file && !missing.is_empty() {
            return Err(Error::Invalid {
                what: "--reference".into(),
                message: format!(
                    "expected the reference logits of {} windows {missing:?} (`{}`), found none: \
                     write them with --write-reference and the same --model, --t, --n, \
                     --image and --seed",
                    cells.kind,
                    cells.key(missing[0])
                ),
            });
        }
        out.extend(reference_windows(cells, &missing)?);
        Ok(out)
    }
}

/// The f64 reference's logits of windows `idx`, one thread per window.
fn reference_windows(cells: &Cells, idx: &[usize]) -> mmgcn::Result<BTreeMap<usize, HostTensor>> {
    if idx.is_empty() {
        return Ok(BTreeMap::new());
    }
    let t0 = Instant::now();
    let model = Model::load(&cells.file, &Reference, None, Some(cells.kind))?;
    let results: Vec<mmgcn::Result<(usize, HostTensor)>> = std::thread::scope(|s| {
        let handles: Vec<_> = idx
            .iter()
            .map(|&i| {
                let model = &model;
                s.spawn(move || {
                    let x = cells.motion.batch(i, 1);
                    let f = cells.frames.as_ref().map(|f| f.batch(i, 1));
                    Ok((i, model.run(&Reference, &x, f.as_ref())?))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a reference thread"))
            .collect()
    });
    let out = results
        .into_iter()
        .collect::<mmgcn::Result<BTreeMap<_, _>>>()?;
    println!(
        "{}: the f64 reference on windows {idx:?}: {:.1} s",
        cells.kind,
        t0.elapsed().as_secs_f64()
    );
    Ok(out)
}

/// `--write-reference`: every model's checked windows, into one file.
fn write_reference(args: &BenchArgs, path: &Path) -> mmgcn::Result<()> {
    let mut all: BTreeMap<String, HostTensor> = BTreeMap::new();
    for &kind in &args.model {
        let cells = Cells::new(ModelKind::from(kind), args);
        let idx: Vec<usize> = cells.all_checked().into_iter().collect();
        for (i, logits) in reference_windows(&cells, &idx)? {
            all.insert(cells.key(i), logits);
        }
    }
    let named: Vec<(&str, &HostTensor)> = all.iter().map(|(k, v)| (k.as_str(), v)).collect();
    let meta = BTreeMap::from([
        ("seed".to_string(), args.seed.to_string()),
        (
            "what".to_string(),
            "mmgcn bench reference logits (f64 reference executor)".to_string(),
        ),
    ]);
    save_f32(path, &named, &meta)?;
    println!(
        "wrote {} windows' reference logits to {}",
        all.len(),
        path.display()
    );
    Ok(())
}

/// Checks `got` (the whole batch) against the reference on the batch's checked windows.
pub fn check(
    cells: &Cells,
    n: usize,
    got: &HostTensor,
    want: &BTreeMap<usize, HostTensor>,
    rel: f64,
) -> Result<Checked, String> {
    let windows = cells.checked(n);
    let got = synthetic::windows(got, &windows).map_err(|e| e.to_string())?;
    let want = synthetic::stack(windows.iter().map(|i| want[i].clone()));
    if got.shape() != want.shape() {
        return Err(format!(
            "logits {:?}, expected {:?}",
            got.shape(),
            want.shape()
        ));
    }
    let e = ErrorStats::between(got.data(), want.data());
    let bound = Bound::Relative { rel };
    match bound.excess(&e) {
        None => Ok(Checked {
            windows,
            max_abs: e.max_abs,
            rel: e.rel,
            bound: rel,
        }),
        Some(times) => Err(format!(
            "WRONG against the f64 reference on windows {windows:?}: {e}, {times:.1} x the \
             bound ({bound})"
        )),
    }
}

/// Times our executor on every batch of one model.
fn time_ours<B: Backend>(
    b: &B,
    cells: &Cells,
    want: &BTreeMap<usize, HostTensor>,
    args: &BenchArgs,
) -> mmgcn::Result<Vec<Row>> {
    let model = Model::load(&cells.file, b, None, Some(cells.kind))?;
    let precision = b.precision();
    let mut rows = Vec::new();
    let progress = Progress::new(
        &format!("bench {}", cells.kind),
        cells.batches.len(),
        "cells",
    );
    for &n in &cells.batches {
        let (x, f) = cells.inputs(n);
        let once = || model.run(b, &x, f.as_ref());
        let checked = match once() {
            Ok(got) => check(cells, n, &got, want, logits_rel(precision)),
            Err(e) => Err(format!("the forward failed: {e}")),
        };
        let seconds = match &checked {
            Ok(_) => Some(time_runs(args.runs, || once().map(|_| ()))?),
            Err(_) => None,
        };
        let row = Row {
            model: cells.kind,
            n,
            runner: "ours",
            precision: precision.to_string(),
            seconds,
            checked,
        };
        progress.inc(1);
        progress.suspend(|| print_row(&row));
        rows.push(row);
    }
    Ok(rows)
}

/// (median, best) seconds of `runs` calls (at least one).
fn time_runs(runs: usize, mut f: impl FnMut() -> mmgcn::Result<()>) -> mmgcn::Result<(f64, f64)> {
    let mut times = Vec::with_capacity(runs.max(1));
    for _ in 0..runs.max(1) {
        let t0 = Instant::now();
        f()?;
        times.push(t0.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    Ok((times[times.len() / 2], times[0]))
}

pub fn print_row(r: &Row) {
    let who = format!("{} {} {}", r.model, r.runner, r.precision);
    match (&r.checked, r.seconds) {
        (Ok(c), Some((median, best))) => println!(
            "{who:<20} N {:>3}: {:>9.2} windows/s, {:>9.3} ms/window (median {median:.4} s, best \
             {best:.4} s); vs reference on windows {:?}: max abs {:.2e}, rel {:.2e} (bound {:.0e})",
            r.n,
            r.n as f64 / median,
            1e3 * median / r.n as f64,
            c.windows,
            c.max_abs,
            c.rel,
            c.bound
        ),
        (Err(e), _) => println!("{who:<20} N {:>3}: FAILED: {e}", r.n),
        (Ok(_), None) => println!("{who:<20} N {:>3}: checked, not timed", r.n),
    }
}

fn print_rows(rows: &[Row]) {
    println!("\n| model | N | runner | precision | windows/s | ms/window | rel error |");
    println!("|---|---|---|---|---|---|---|");
    for r in rows {
        let (wps, ms) = match r.seconds {
            Some((m, _)) => (
                format!("{:.2}", r.n as f64 / m),
                format!("{:.3}", 1e3 * m / r.n as f64),
            ),
            None => ("-".into(), "-".into()),
        };
        let err = match &r.checked {
            Ok(c) => format!("{:.2e}", c.rel),
            Err(_) => "FAILED".into(),
        };
        println!(
            "| {} | {} | {} | {} | {wps} | {ms} | {err} |",
            r.model, r.n, r.runner, r.precision
        );
    }
}

/// The JSON of a run: the device and every row.
fn write_json(path: &Path, opened: &Opened, said: &str, rows: &[Row]) -> mmgcn::Result<()> {
    let device = match opened {
        Opened::Gpu(g) => {
            let ctx = g.context();
            let a = ctx.adapter();
            serde_json::json!({
                "adapter": a.name, "backend": format!("{:?}", a.backend),
                "driver": a.driver, "driver_info": a.driver_info,
                "kernels": ctx.kernel_family().to_string(),
                "precision": ctx.precision().to_string(),
            })
        }
        Opened::Cpu(c) => serde_json::json!({ "adapter": c.describe(), "kernels": "native" }),
        Opened::Reference(_) => serde_json::json!({ "adapter": "reference" }),
    };
    let rows: Vec<serde_json::Value> = rows.iter().map(row_json).collect();
    let doc = serde_json::json!({ "device": device, "said": said, "rows": rows });
    let text = serde_json::to_string_pretty(&doc).expect("JSON of plain values");
    write_atomic(path, text.as_bytes())
}

fn row_json(r: &Row) -> serde_json::Value {
    let mut v = serde_json::json!({
        "model": r.model.to_string(), "n": r.n, "runner": r.runner, "precision": r.precision,
    });
    if let Some((median, best)) = r.seconds {
        v["median_s"] = median.into();
        v["best_s"] = best.into();
        v["windows_per_s"] = (r.n as f64 / median).into();
        v["ms_per_window"] = (1e3 * median / r.n as f64).into();
    }
    match &r.checked {
        Ok(c) => {
            v["checked_windows"] = serde_json::json!(c.windows);
            v["max_abs"] = c.max_abs.into();
            v["rel"] = c.rel.into();
            v["bound"] = c.bound.into();
        }
        Err(e) => v["failed"] = e.clone().into(),
    }
    v
}

/// The bound on PyTorch's logits at one of its precisions.
pub fn torch_bound(precision: &str) -> f64 {
    match precision {
        "f32" => logits_rel(Precision::F32),
        _ => logits_rel(Precision::F16),
    }
}
