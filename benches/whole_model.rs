//! Whole-model forward on every executor, side by side: the wgpu adapter (`gpu`), the native
//! CPU executor (`cpu`), the f64 reference (`reference`) and, when asked, PyTorch CPU eager
//! running the same model on the same weights and input (`torch`), and ONNX Runtime running
//! its export (`ort`: torch's dynamo exporter at the cell's shape, CPU provider). PGCN and TFGCN at
//! T = 120 and 360, N = 1 and 8; MMGCN in the paper's setting (T = 120, 4 frames of 480x640),
//! with its FLOP count and, on the adapter, the share of each block and the memory it holds.
//! It ends with one table: seconds per forward on each executor and the ratio to PyTorch.
//!
//! A full-width forward takes seconds on a CPU adapter and minutes on the reference, so this is
//! a plain harness (criterion's ten-sample minimum would take hours there), with filters:
//!
//! ```text
//! cargo bench --bench whole_model -- [--model pgcn,tfgcn,mmgcn] [--t 120,360] [--n 1,8]
//!     [--backend gpu,gpu-f16,cpu,reference,torch,ort] [--runs 3] [--image 480x640] [--threads 2]
//!     [--check all|ends|first|none] [--python PY [--authors DIR] [--baseline PATH]] [--profile]
//!     [--winograd on|off] [--min-seconds S]
//! ```
//!
//! With `cpu` and `torch` (or `ort`, or both) asked for, they are interleaved: each of `--runs`
//! rounds times two CPU-executor forwards back to back and then two of each baseline (baseline.py in
//! `--serve` mode, a process kept per cell), each pair after 250 ms idle, and the table gives
//! the median of the rounds' ratios of the second, warm forwards (the steady state), with
//! that of the first, cold ones beside it (a caller that runs one window now and then). Such
//! ratios move far less with a shared machine's drifting speed than two separate medians do.
//! `--min-seconds S` adds rounds past `--runs` until a cell's rounds have taken S seconds (at
//! most 50 rounds): a fast model's median then comes from many rounds, a slow one's from
//! `--runs`.
//!
//! `gpu` is the adapter `MMGCN_ADAPTER` names (else the best), with `MMGCN_KERNELS` and
//! `MMGCN_PRECISION` as the CLI reads them; `gpu-f16` is the same adapter storing f16.
//!
//! `--profile` prints, after each cell's timing, the CPU executor's per-op profile of `--runs`
//! more forwards: each op's share of the time, and for the convs and graph ops their GFLOP/s
//! and share of the FMA peak of the executor's threads at its SIMD level, measured right
//! before each cell's profile (twelve independent FMA chains per thread).
//!
//! `--winograd off` runs the CPU executor's stride-1 K x 1 convs in their direct form
//! ([`Cpu::with_winograd`]), to time the Winograd form against it.
//!
//! `--runs 0` times a single run without a warm-up (for the reference). `torch` needs
//! `--python` (an interpreter with torch and numpy); `baseline.py` runs with `--threads`
//! intra-op threads, the CPU executor on as many (RAYON_NUM_THREADS style).
//!
//! Every shape timed is first checked against the CPU reference on the bench's own input: the
//! executor runs the whole batch, and `--check all` (the default) compares every window with
//! the reference, `--check ends` the first and the last (for long runs; windows are
//! independent), `--check first` window 0 only (window i's input is the same at every N, and
//! the reference's logits of a window are computed once per run, so this checks every batch
//! size for one reference forward), `--check none` skips it and says so on every line. A result beyond tolerance
//! (relative error above 1e-3, or max abs above 1e-3 of the logit scale; 5e-2 for an f16
//! executor, `MMGCN_PRECISION=f16`) stops the bench with
//! exit code 1 before any time is printed: a fast wrong answer is not a timing. PyTorch's
//! logits are checked the same way. The reference's check run, when it covers the whole
//! batch, is its timing in the closing table.
//!
//! Weights are seeded at the authors' full width (`mmgcn::synthetic`: their names and
//! shapes, BatchNorm at identity, one gain per model that keeps every layer within f16's
//! range), inputs seeded too: no file is read, so the bench runs from any copy of the
//! checkout. `torch` runs `benches/pytorch/baseline.py` (found from the current folder, which
//! `cargo bench` sets to the package root; `--baseline PATH` elsewhere) on the same weights,
//! with this repository's `training/` definitions, or the authors' code with `--authors`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use mmgcn::HostTensor;
use mmgcn::backend::{Backend, BackendImpl, Cpu, Gpu, Reference};
use mmgcn::device::{AdapterChoice, Context, DeviceOptions, Precision};
use mmgcn::io::frames::sampled_frames;
use mmgcn::io::safetensors::{WeightFile, save_f32};
use mmgcn::io::write_atomic;
use mmgcn::model::{Mmgcn, Model, ModelKind, Taps};
use mmgcn::synthetic;
use mmgcn_reference::ErrorStats;

#[path = "support/cpu_profile.rs"]
mod cpu_profile;

struct Options {
    models: Vec<String>,
    lengths: Vec<usize>,
    batches: Vec<usize>,
    backends: Vec<String>,
    runs: usize,
    image: (usize, usize),
    check: Check,
    threads: usize,
    python: Option<String>,
    authors: Option<String>,
    baseline: PathBuf,
    /// After timing, the CPU executor's per-op profile of each cell (`--profile`).
    profile: bool,
    /// The CPU executor's Winograd form of the K x 1 convs (`--winograd on|off`, on).
    winograd: bool,
    /// Interleaved rounds past `runs` until a cell's rounds took this long (`--min-seconds`).
    min_seconds: f64,
}

#[derive(Clone, Copy, PartialEq)]
enum Check {
    All,
    Ends,
    /// Window 0 only: the same input at every N, so one reference run checks every batch.
    First,
    None,
}

fn list<T: std::str::FromStr>(v: &str, what: &str) -> Vec<T> {
    v.split(',')
        .map(|s| {
            s.trim()
                .parse()
                .unwrap_or_else(|_| panic!("--{what}: cannot read `{s}`"))
        })
        .collect()
}

fn options() -> Options {
    let mut o = Options {
        models: vec!["pgcn".into(), "tfgcn".into(), "mmgcn".into()],
        lengths: vec![120, 360],
        batches: vec![1, 8],
        backends: vec!["gpu".into(), "cpu".into(), "reference".into()],
        runs: 3,
        image: (480, 640),
        check: Check::All,
        threads: rayon::current_num_threads(),
        python: None,
        authors: None,
        baseline: PathBuf::from("benches/pytorch/baseline.py"),
        profile: false,
        winograd: true,
        min_seconds: 0.0,
    };
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < args.len() {
        let value = args.get(i + 1).cloned().unwrap_or_default();
        match args[i].as_str() {
            "--model" => o.models = list(&value, "model"),
            "--t" => o.lengths = list(&value, "t"),
            "--n" => o.batches = list(&value, "n"),
            "--backend" => o.backends = list(&value, "backend"),
            "--runs" => o.runs = list::<usize>(&value, "runs")[0],
            "--threads" => o.threads = list::<usize>(&value, "threads")[0],
            "--min-seconds" => o.min_seconds = list::<f64>(&value, "min-seconds")[0],
            "--python" => o.python = Some(value),
            "--authors" => o.authors = Some(value),
            "--baseline" => o.baseline = PathBuf::from(value),
            "--check" => {
                o.check = match value.as_str() {
                    "all" => Check::All,
                    "ends" => Check::Ends,
                    "first" => Check::First,
                    "none" => Check::None,
                    other => panic!("--check: `{other}` is none of all, ends, first, none"),
                }
            }
            "--winograd" => {
                o.winograd = match value.as_str() {
                    "on" => true,
                    "off" => false,
                    other => panic!("--winograd: `{other}` is neither on nor off"),
                }
            }
            "--image" => {
                let hw: Vec<usize> = list(&value.replace('x', ","), "image");
                o.image = (hw[0], hw[1]);
            }
            "--profile" => {
                o.profile = true;
                i += 1;
                continue;
            }
            // cargo bench passes --bench; anything else unknown is skipped the same way.
            _ => {
                i += 1;
                continue;
            }
        }
        i += 2;
    }
    o
}

/// The seeded full-width checkpoint of `model` (`mmgcn::synthetic`: no file needed), written
/// to a temporary file for PyTorch to read too.
fn weights(model: &str) -> (PathBuf, String) {
    let kind = kind_of(model);
    let path = std::env::temp_dir().join(format!("mmgcn_bench_{model}_full_width.safetensors"));
    let bytes = synthetic::checkpoint_bytes(kind, 1, synthetic::gain(kind)).expect("shapes");
    write_atomic(&path, &bytes).expect("write the seeded checkpoint");
    let what = format!(
        "seeded weights at the authors' full width (mmgcn::synthetic, seed 1, gain {})",
        synthetic::gain(kind)
    );
    (path, what)
}

fn kind_of(model: &str) -> ModelKind {
    match model {
        "pgcn" => ModelKind::Pgcn,
        "tfgcn" => ModelKind::Tfgcn,
        "mmgcn" => ModelKind::Mmgcn,
        other => panic!("--model: `{other}` is none of pgcn, tfgcn, mmgcn"),
    }
}

/// Window i of any batch is the same input (`mmgcn::synthetic::motion`).
fn motion(n: usize, t: usize) -> HostTensor {
    synthetic::motion(1, n, t, 26)
}

/// Camera frames (N, 3, frames, H, W) in [0, 1], window i seeded by i alone, as [`motion`].
fn frames(n: usize, t: usize, hw: (usize, usize)) -> HostTensor {
    synthetic::frames(1, n, sampled_frames(t).len().max(1), hw)
}

/// Windows (1, ...) stacked along axis 0.
fn stack(parts: impl Iterator<Item = HostTensor>) -> HostTensor {
    synthetic::stack(parts)
}

/// Windows `idx` of a batched tensor (N, ...).
fn windows(x: &HostTensor, idx: &[usize]) -> HostTensor {
    synthetic::windows(x, idx).expect("a checked window is inside the batch")
}

/// (median, best, warm-up) seconds; `runs` = 0 times the one run there is (no warm-up: for
/// the reference, which compiles nothing).
fn time_runs(runs: usize, mut f: impl FnMut()) -> (f64, f64, f64) {
    let t0 = Instant::now();
    f();
    let warm = t0.elapsed().as_secs_f64();
    if runs == 0 {
        return (warm, warm, 0.0);
    }
    let mut times: Vec<f64> = (0..runs)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], times[0], warm)
}

/// The windows `--check` compares, for a batch of `n`.
fn checked_windows(check: Check, n: usize) -> Vec<usize> {
    match check {
        Check::None => Vec::new(),
        Check::All => (0..n).collect(),
        Check::Ends if n > 1 => vec![0, n - 1],
        Check::Ends | Check::First => vec![0],
    }
}

/// One bench cell: its input, and the reference's logits for the checked windows.
struct Cell {
    t: usize,
    n: usize,
    x: HostTensor,
    image: Option<HostTensor>,
    idx: Vec<usize>,
    want: Option<HostTensor>,
    /// Seconds the reference took for the check, when it ran the whole batch (one run).
    reference_seconds: Option<f64>,
}

impl Cell {
    /// `known`: the reference's logits (1, classes, T) of window i at length T, by (T, i),
    /// shared by the cells of one model (window i's input is the same at every N).
    fn new(
        reference: &Model<Reference>,
        model: &str,
        o: &Options,
        (t, n): (usize, usize),
        known: &mut BTreeMap<(usize, usize), HostTensor>,
    ) -> Self {
        let x = motion(n, t);
        let image = (model == "mmgcn").then(|| frames(n, t, o.image));
        let idx = checked_windows(o.check, n);
        let t0 = Instant::now();
        let mut fresh = 0;
        for &i in &idx {
            known.entry((t, i)).or_insert_with(|| {
                fresh += 1;
                let is = image.as_ref().map(|im| windows(im, &[i]));
                reference
                    .run(&Reference, &windows(&x, &[i]), is.as_ref())
                    .expect("reference forward")
            });
        }
        let want = (!idx.is_empty()).then(|| stack(idx.iter().map(|&i| known[&(t, i)].clone())));
        // The reference's timing, when this cell ran it over the whole batch.
        let reference_seconds = (fresh == n).then(|| t0.elapsed().as_secs_f64());
        if let Some(s) = reference_seconds {
            println!(
                "{model} cpu reference (the check's one run)     T {t:>4} N {n:>2}: {s:>9.4} s"
            );
        }
        Self {
            t,
            n,
            x,
            image,
            idx,
            want,
            reference_seconds,
        }
    }

    /// Compares an executor's logits for the whole batch with the reference's for the
    /// checked windows; exits 1 when they part by more than `rel` (relative error, and max
    /// abs over the logit scale). Returns what to print beside the time.
    fn verify(&self, what: &str, got: &HostTensor, rel: f64) -> String {
        let Some(want) = &self.want else {
            return "NOT CHECKED (--check none)".into();
        };
        let got = windows(got, &self.idx);
        let e = ErrorStats::between(got.data(), want.data());
        let scale = want.data().iter().fold(0f32, |m, v| m.max(v.abs())) as f64;
        let checked = if self.idx.len() == self.n {
            "all windows".to_string()
        } else {
            format!("windows {:?}", self.idx)
        };
        if !(e.rel <= rel && e.max_abs <= rel * scale.max(1e-6)) {
            eprintln!(
                "{what}: WRONG against the CPU reference ({checked}): {e}, logit scale \
                 {scale:.3e}; no timing is reported for a wrong answer"
            );
            std::process::exit(1);
        }
        format!(
            "vs reference ({checked}): max abs {:.2e}, rel {:.2e}",
            e.max_abs, e.rel
        )
    }
}

/// How far an executor's logits may be from the reference's (`mmgcn::parity`).
fn verify_bound(precision: Precision) -> f64 {
    mmgcn::parity::logits_rel(precision)
}

fn bench_cell<B: Backend>(b: &B, model: &Model<B>, cell: &Cell, o: &Options, what: &str) -> f64 {
    let run = || model.run(b, &cell.x, cell.image.as_ref()).expect("forward");
    let checked = if what.contains("reference") {
        "the reference itself".to_string()
    } else {
        cell.verify(what, &run(), verify_bound(b.precision()))
    };
    let (median, best, warm) = time_runs(o.runs, || {
        run();
    });
    println!(
        "{what:<44} T {:>4} N {:>2}: median {median:>9.4} s (best {best:.4} s, {} runs, \
         warm-up {warm:.3} s), {:>8.2} windows/s; {checked}",
        cell.t,
        cell.n,
        o.runs,
        cell.n as f64 / median
    );
    median
}

/// Which engine benches/pytorch/baseline.py runs the model on.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Engine {
    /// PyTorch eager.
    Torch,
    /// ONNX Runtime, on the model exported from PyTorch at the cell's shape.
    Ort,
}

impl Engine {
    /// Its `--backend` name, also its key in the closing table.
    fn name(self) -> &'static str {
        match self {
            Engine::Torch => "torch",
            Engine::Ort => "ort",
        }
    }
}

/// PyTorch (or ONNX Runtime on its export) on one cell's weights and input:
/// benches/pytorch/baseline.py in `--serve` mode, its logits checked, timing one forward
/// whenever asked.
struct Torch {
    engine: Engine,
    child: std::process::Child,
    stdin: std::process::ChildStdin,
    stdout: std::io::BufReader<std::process::ChildStdout>,
    /// How to name it on a line: version and threads.
    what: String,
    /// What the check against the reference said.
    checked: String,
}

impl Torch {
    /// Starts the baseline on `cell`; None (said) without --python / --authors.
    fn start(
        weights: &Path,
        model: &str,
        cell: &Cell,
        o: &Options,
        engine: Engine,
    ) -> Option<Self> {
        use std::io::BufRead;
        use std::process::{Command, Stdio};
        let Some(python) = &o.python else {
            println!("torch: skipped (needs --python)");
            return None;
        };
        let dir = std::env::temp_dir();
        let input = dir.join("mmgcn_bench_torch_input.safetensors");
        let logits = dir.join("mmgcn_bench_torch_logits.safetensors");
        let mut tensors = vec![("motion", &cell.x)];
        if let Some(i) = &cell.image {
            tensors.push(("image", i));
        }
        save_f32(&input, &tensors, &BTreeMap::new()).expect("write the torch input");
        // Found at run time: cargo bench runs a bench from the package's root.
        let script = o.baseline.clone();
        let mut child = Command::new(python)
            .arg(&script)
            .args(["--model", model, "--serve", "--engine", engine.name()])
            .args(o.authors.iter().flat_map(|a| ["--authors", a.as_str()]))
            .arg("--weights")
            .arg(weights)
            .arg("--input")
            .arg(&input)
            .arg("--logits")
            .arg(&logits)
            .args(["--threads", &o.threads.to_string()])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("run the PyTorch baseline");
        let stdin = child.stdin.take().expect("the baseline's stdin");
        let mut stdout = std::io::BufReader::new(child.stdout.take().expect("its stdout"));
        let mut line = String::new();
        stdout
            .read_line(&mut line)
            .expect("the baseline's first line");
        let Ok(ready) = serde_json::from_str::<serde_json::Value>(&line) else {
            eprintln!("torch: the baseline failed before its first forward (its stderr is above)");
            std::process::exit(1);
        };
        let got = WeightFile::open(&logits).expect("the baseline's logits");
        let what = match (engine, ready["device"].as_str()) {
            (Engine::Ort, _) => format!(
                "{model} onnxruntime {}, {} threads",
                ready["ort"], ready["threads"]
            ),
            (Engine::Torch, Some("cuda")) => format!("{model} torch {} CUDA eager", ready["torch"]),
            (Engine::Torch, _) => format!(
                "{model} torch {} eager, {} threads",
                ready["torch"], ready["threads"]
            ),
        };
        let logits = &got.tensor("logits").expect("logits");
        let checked = cell.verify(&what, logits, verify_bound(Precision::F32));
        Some(Self {
            engine,
            child,
            stdin,
            stdout,
            what,
            checked,
        })
    }

    /// Seconds of one forward, as the baseline timed it.
    fn run(&mut self) -> f64 {
        use std::io::{BufRead, Write};
        writeln!(self.stdin, "run").expect("ask the baseline for a forward");
        let mut line = String::new();
        self.stdout
            .read_line(&mut line)
            .expect("the baseline's time");
        line.trim()
            .parse()
            .unwrap_or_else(|_| panic!("torch: `{}` is not a time in seconds", line.trim()))
    }
}

impl Drop for Torch {
    fn drop(&mut self) {
        use std::io::Write;
        let _ = writeln!(self.stdin, "quit");
        let _ = self.child.wait();
    }
}

/// Median and best of some seconds.
fn median_best(mut times: Vec<f64>) -> (f64, f64) {
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], times[0])
}

/// A baseline alone on one cell: `--runs` forwards after its warm-up; the median seconds.
fn bench_torch(
    weights: &Path,
    model: &str,
    cell: &Cell,
    o: &Options,
    engine: Engine,
) -> Option<f64> {
    let mut torch = Torch::start(weights, model, cell, o, engine)?;
    let (median, best) = median_best((0..o.runs.max(1)).map(|_| torch.run()).collect());
    println!(
        "{:<44} T {:>4} N {:>2}: median {median:>9.4} s (best {best:.4} s), {:>8.2} windows/s; \
         {}",
        torch.what,
        cell.t,
        cell.n,
        cell.n as f64 / median,
        torch.checked
    );
    Some(median)
}

/// Milliseconds between interleaved forwards.
const SETTLE_MS: u64 = 250;

/// The most interleaved rounds `--min-seconds` adds up to.
const MAX_ROUNDS: usize = 50;

/// What [`bench_paired`] measured on one cell: the CPU executor's median of warm forwards,
/// and per baseline (in the order given) its median and the medians of the rounds' ratios,
/// warm and cold.
struct Paired {
    cpu: f64,
    baselines: Vec<(Engine, f64, f64, f64)>,
}

/// The CPU executor and the baselines (PyTorch, ONNX Runtime) on one cell, interleaved: each
/// of `--runs` rounds times two forwards of each side back to back, after a pause: the first
/// after 250 ms idle ("cold": a streaming caller's case, caches and cores gone cold), the
/// second right after it ("warm": the steady state every benchmark measures). Every side sees
/// the same machine load (on a shared machine it drifts by tens of percent within seconds).
fn bench_paired(
    name: &str,
    cpu: &Cpu,
    model: &Model<Cpu>,
    baselines: &mut [Torch],
    cell: &Cell,
    o: &Options,
) -> Paired {
    let run = || {
        model
            .run(cpu, &cell.x, cell.image.as_ref())
            .expect("forward")
    };
    let timed = || {
        let t0 = Instant::now();
        run();
        t0.elapsed().as_secs_f64()
    };
    let what = cpu_name(name, o);
    let checked = cell.verify(&what, &run(), verify_bound(Precision::F32));
    // The pause also lets the other side's threads stop spinning (OpenMP's and rayon's idle
    // workers spin-wait a while) before the next forward starts.
    let settle = || std::thread::sleep(std::time::Duration::from_millis(SETTLE_MS));
    // (cpu cold, cpu warm, then each baseline's cold and warm) per round.
    let mut round = || {
        settle();
        let mut r = vec![timed(), timed()];
        for b in baselines.iter_mut() {
            settle();
            r.extend([b.run(), b.run()]);
        }
        r
    };
    let started = Instant::now();
    let mut rounds: Vec<Vec<f64>> = Vec::new();
    while rounds.len() < o.runs.max(1)
        || (rounds.len() < MAX_ROUNDS && started.elapsed().as_secs_f64() < o.min_seconds)
    {
        rounds.push(round());
    }
    let column = |i: usize| rounds.iter().map(|r| r[i]).collect::<Vec<_>>();
    let (cpu_median, cpu_best) = median_best(column(1));
    let (cpu_cold, _) = median_best(column(0));
    println!(
        "{what:<44} T {:>4} N {:>2}: median {cpu_median:>9.4} s (best {cpu_best:.4} s), {:>8.2} \
         windows/s, cold {cpu_cold:.4} s; {checked}",
        cell.t,
        cell.n,
        cell.n as f64 / cpu_median
    );
    let measured = baselines
        .iter()
        .enumerate()
        .map(|(k, b)| baseline_summary(&rounds, k, b, cell))
        .collect();
    Paired {
        cpu: cpu_median,
        baselines: measured,
    }
}

/// Baseline `k`'s figures from the interleaved rounds (its cold and warm columns at 2 + 2k
/// and 3 + 2k), printed: its median, and the CPU executor's time over its per round.
fn baseline_summary(
    rounds: &[Vec<f64>],
    k: usize,
    b: &Torch,
    cell: &Cell,
) -> (Engine, f64, f64, f64) {
    let column = |i: usize| rounds.iter().map(|r| r[i]).collect::<Vec<_>>();
    let ratios = |a: usize, b: usize| rounds.iter().map(|r| r[a] / r[b]).collect::<Vec<_>>();
    let range = |q: Vec<f64>| {
        q.iter()
            .fold((f64::MAX, 0f64), |(lo, hi), &q| (lo.min(q), hi.max(q)))
    };
    let (cold_i, warm_i) = (2 + 2 * k, 3 + 2 * k);
    let (median, best) = median_best(column(warm_i));
    let (cold_median, _) = median_best(column(cold_i));
    let (warm, _) = median_best(ratios(1, warm_i));
    let (cold, _) = median_best(ratios(0, cold_i));
    let ((wlo, whi), (clo, chi)) = (range(ratios(1, warm_i)), range(ratios(0, cold_i)));
    println!(
        "{:<44} T {:>4} N {:>2}: median {median:>9.4} s (best {best:.4} s), {:>8.2} \
         windows/s, cold {cold_median:.4} s; {}",
        b.what,
        cell.t,
        cell.n,
        cell.n as f64 / median,
        b.checked
    );
    println!(
        "{:<44} T {:>4} N {:>2}: cpu / {} per round: warm median {warm:.2}x (range \
         {wlo:.2}x to {whi:.2}x), cold median {cold:.2}x (range {clo:.2}x to {chi:.2}x), {} \
         interleaved rounds",
        "",
        cell.t,
        cell.n,
        b.engine.name(),
        rounds.len()
    );
    (b.engine, median, warm, cold)
}

/// MMGCN on the adapter: FLOPs, memory and where the time goes.
fn mmgcn_details(gpu: &Gpu, model: &Model<Gpu>, cell: &Cell, weights_bytes: u64) {
    let ctx = gpu.context();
    let mmgcn::model::any::Net::Mmgcn(m) = model.net() else {
        return;
    };
    let Some(image) = &cell.image else { return };
    let f0 = ctx.stats().flops;
    model.run(gpu, &cell.x, Some(image)).expect("forward");
    let flops = (ctx.stats().flops - f0) as f64;
    println!(
        "       {:.1} GFLOP per forward ({:.2} per window); device memory: weights {:.1} MiB, \
         forward plan {:.1} MiB",
        flops / 1e9,
        flops / 1e9 / cell.n as f64,
        weights_bytes as f64 / 1048576.0,
        (ctx.stats().pool.allocated_bytes - weights_bytes) as f64 / 1048576.0
    );
    blocks(gpu, ctx, m, &cell.x, image);
}

/// The CPU executor's line label.
fn cpu_name(model: &str, o: &Options) -> String {
    let form = if o.winograd { "" } else { ", direct" };
    format!("{model} cpu ({} threads{form})", o.threads)
}

/// With `--profile`, the CPU executor's per-op profile of `cell` (after its timing, so the
/// profiling never touches a timed forward), against the FMA peak measured right before it
/// (a shared machine's speed drifts by tens of percent over a run).
fn profile_cell(cpu: &Cpu, model: &Model<Cpu>, cell: &Cell, o: &Options) {
    if !o.profile {
        return;
    }
    let peak = cpu_profile::fma_peak(cpu.cpu_kernels_level(), cpu.threads());
    println!(
        "{} T {} N {}, {}:",
        model.kind(),
        cell.t,
        cell.n,
        cpu.describe()
    );
    cpu_profile::print_cpu_profile(cpu, model, (&cell.x, cell.image.as_ref()), o.runs, peak);
}

/// Opens the executor named `name` and times every cell on it; `(cell index, seconds)`.
fn run_backend(
    name: &str,
    file: &WeightFile,
    model: &str,
    cells: &[Cell],
    o: &Options,
) -> Vec<f64> {
    fn all<B: Backend>(
        b: &B,
        file: &WeightFile,
        cells: &[Cell],
        o: &Options,
        what: &str,
    ) -> Vec<f64> {
        let m = Model::load(file, b, None, None).expect("load");
        cells
            .iter()
            .map(|c| bench_cell(b, &m, c, o, what))
            .collect()
    }
    match name {
        // `gpu-f16`: the same adapter storing f16, so one run times both precisions against
        // one reference check per cell.
        "gpu" | "gpu-f16" => {
            let mut options = DeviceOptions::from_env().expect("MMGCN_KERNELS / MMGCN_PRECISION");
            if name == "gpu-f16" {
                options.precision = Precision::F16;
            }
            let choice = AdapterChoice::from_env().unwrap_or(AdapterChoice::Auto);
            let ctx = Arc::new(Context::with_options(&choice, options).expect("an adapter"));
            let gpu = Gpu::new(Arc::clone(&ctx));
            let what = match ctx.precision() {
                Precision::F32 => format!("{model} {}", ctx.adapter().name),
                p => format!("{model} {} {p}", ctx.adapter().name),
            };
            let m = Model::load(file, &gpu, None, None).expect("load");
            let weights_bytes = ctx.stats().pool.allocated_bytes;
            cells
                .iter()
                .map(|c| {
                    let s = bench_cell(&gpu, &m, c, o, &what);
                    if model == "mmgcn" {
                        mmgcn_details(&gpu, &m, c, weights_bytes);
                    }
                    s
                })
                .collect()
        }
        "cpu" => {
            let cpu = Cpu::with_threads(o.threads)
                .expect("threads")
                .with_winograd(o.winograd);
            let m = Model::load(file, &cpu, None, None).expect("load");
            let what = cpu_name(model, o);
            cells
                .iter()
                .map(|c| {
                    let s = bench_cell(&cpu, &m, c, o, &what);
                    profile_cell(&cpu, &m, c, o);
                    s
                })
                .collect()
        }
        "reference" => all(
            &Reference,
            file,
            cells,
            o,
            &format!("{model} cpu reference"),
        ),
        other => panic!("--backend: `{other}` is none of gpu, gpu-f16, cpu, reference, torch, ort"),
    }
}

fn main() {
    let o = options();
    let mut table: Vec<(String, usize, usize, BTreeMap<String, f64>)> = Vec::new();
    for model in &o.models {
        let (path, what) = weights(model);
        let file = WeightFile::open(&path).expect("weights");
        println!("{model}: {what}");
        let reference = Model::load(&file, &Reference, None, None).expect("load");
        let mut cells = Vec::new();
        let mut known = BTreeMap::new();
        for &t in &o.lengths {
            for &n in &o.batches {
                cells.push(Cell::new(&reference, model, &o, (t, n), &mut known));
            }
        }
        let mut rows: Vec<BTreeMap<String, f64>> = vec![BTreeMap::new(); cells.len()];
        // With the CPU executor and a baseline asked for, they are timed round by round.
        let asked = |b: &str| o.backends.iter().any(|x| x == b);
        let engines: Vec<Engine> = [Engine::Torch, Engine::Ort]
            .into_iter()
            .filter(|e| asked(e.name()))
            .collect();
        let paired = asked("cpu") && !engines.is_empty() && o.python.is_some();
        for backend in &o.backends {
            if paired && backend == "cpu" {
                let cpu = Cpu::with_threads(o.threads)
                    .expect("threads")
                    .with_winograd(o.winograd);
                let m = Model::load(&file, &cpu, None, None).expect("load");
                for (row, cell) in rows.iter_mut().zip(&cells) {
                    let mut baselines: Vec<Torch> = engines
                        .iter()
                        .map(|&e| Torch::start(&path, model, cell, &o, e).expect("baseline"))
                        .collect();
                    let p = bench_paired(model, &cpu, &m, &mut baselines, cell, &o);
                    drop(baselines);
                    profile_cell(&cpu, &m, cell, &o);
                    row.insert("cpu".into(), p.cpu);
                    for (engine, median, warm, cold) in p.baselines {
                        let e = engine.name();
                        row.insert(e.into(), median);
                        row.insert(format!("cpu/{e}"), warm);
                        row.insert(format!("cpu/{e} cold"), cold);
                    }
                }
                continue;
            }
            if let Some(&engine) = engines.iter().find(|e| e.name() == backend) {
                if paired {
                    continue;
                }
                for (row, cell) in rows.iter_mut().zip(&cells) {
                    if let Some(s) = bench_torch(&path, model, cell, &o, engine) {
                        row.insert(engine.name().into(), s);
                    }
                }
                continue;
            }
            let times = run_backend(backend, &file, model, &cells, &o);
            for (row, s) in rows.iter_mut().zip(times) {
                row.insert(backend.clone(), s);
            }
        }
        for (cell, mut row) in cells.iter().zip(rows) {
            if let Some(s) = cell.reference_seconds {
                row.entry("reference".into()).or_insert(s);
            }
            table.push((model.clone(), cell.t, cell.n, row));
        }
    }
    print_table(&o, &table);
}

/// The closing table: seconds per forward per executor, and each one's ratio to PyTorch.
fn print_table(o: &Options, table: &[(String, usize, usize, BTreeMap<String, f64>)]) {
    // The reference's check run counts as its timing when no timed run was asked for.
    let mut columns = o.backends.clone();
    if !columns.iter().any(|b| b == "reference")
        && table.iter().any(|r| r.3.contains_key("reference"))
    {
        columns.push("reference".into());
    }
    println!("\n| model | T | N | {} |", columns.join(" | "));
    println!("|---|---|---|{}", "---|".repeat(columns.len()));
    for (model, t, n, row) in table {
        let torch = row.get("torch").copied();
        let cells: Vec<String> = columns
            .iter()
            .map(|b| {
                // Interleaved with the baselines: the medians of the rounds' ratios to each.
                let per_round: Vec<String> = ["torch", "ort"]
                    .iter()
                    .filter_map(|e| {
                        let warm = row.get(&format!("{b}/{e}"))?;
                        let cold = row.get(&format!("{b}/{e} cold"))?;
                        Some(format!("{warm:.2}x {e} per round, {cold:.2}x cold"))
                    })
                    .collect();
                match (row.get(b), torch) {
                    (Some(s), _) if !per_round.is_empty() => {
                        format!("{s:.4} s ({})", per_round.join("; "))
                    }
                    (Some(s), Some(p)) if b != "torch" => format!("{s:.4} s ({:.2}x)", s / p),
                    (Some(s), _) => format!("{s:.4} s"),
                    (None, _) => "-".into(),
                }
            })
            .collect();
        println!("| {model} | {t} | {n} | {} |", cells.join(" | "));
    }
    if o.backends.iter().any(|b| b == "torch" || b == "ort") {
        println!(
            "(x: time / the baseline's time on the same input (torch: PyTorch eager; ort: ONNX \
             Runtime on its dynamo export), below 1 is faster; \"per round\": the CPU executor \
             and the baselines interleaved, the median of the rounds' ratios of warm forwards; \
             \"cold\": of the first forward after 250 ms idle)"
        );
    }
}

/// Each block of one forward on its own (waiting between them): where the time goes.
fn blocks<B: Backend>(b: &B, ctx: &Context, m: &Mmgcn<B>, x: &HostTensor, image: &HostTensor) {
    let mut taps = Taps::none();
    let t = x.shape()[2];
    let mut spans: Vec<(&str, f64)> = Vec::new();
    let mut timed = |name: &'static str, f: &mut dyn FnMut() -> B::Tensor| {
        ctx.wait().expect("wait");
        let t0 = Instant::now();
        let y = f();
        ctx.wait().expect("wait");
        spans.push((name, t0.elapsed().as_secs_f64()));
        y
    };
    let motion = b.upload_f32(x).unwrap();
    let frames = b.upload(image).unwrap();
    let (Some(encoder), Some(decoder)) = (&m.encoder, &m.decoder) else {
        println!("       blocks: timed for the late fusion (the authors' model) only");
        return;
    };
    let xb = timed("data_bn", &mut || m.data_bn.forward(b, &motion).unwrap());
    let features = timed("image encoder", &mut || {
        m.image.forward(b, &frames, &mut Taps::none()).unwrap()
    });
    let enc = timed("motion encoder", &mut || {
        encoder.forward(b, &xb, &mut Taps::none()).unwrap().c3
    });
    let refined = timed("refinement", &mut || {
        m.refinement
            .forward(b, &xb, Some(&enc), &features, &mut Taps::none())
            .unwrap()
    });
    let dec = timed("decoder", &mut || {
        decoder.forward(b, &enc, (t, 1), &mut Taps::none()).unwrap()
    });
    timed("fusion + classifier", &mut || {
        let fused = b.concat_channels(&[&dec, &refined]).unwrap();
        let y = m.classifier.forward(b, &fused, &mut taps).unwrap();
        m.smoothing.forward(b, &y).unwrap()
    });
    let total: f64 = spans.iter().map(|s| s.1).sum();
    let parts: Vec<String> = spans
        .iter()
        .map(|(n, s)| format!("{n} {:.1}%", 100.0 * s / total))
        .collect();
    println!("       blocks (each waited for): {}", parts.join(", "));
}
