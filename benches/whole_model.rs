//! Whole-model forward on the chosen adapter and on the CPU reference: PGCN and TFGCN at
//! T = 120 and 360, N = 1 and 8; MMGCN in the paper's setting (T = 120, 4 frames of 480x640),
//! with its FLOP count, GFLOP/s, the share of each block and the device memory it holds.
//!
//! A full-width forward takes seconds on a CPU adapter and minutes on the reference, so this is
//! a plain harness (criterion's ten-sample minimum would take hours there), with filters:
//!
//! ```text
//! cargo bench --bench whole_model -- [--model pgcn,tfgcn,mmgcn] [--t 120,360] [--n 1,8]
//!                                    [--backend gpu,cpu] [--runs 3] [--image 480x640]
//! ```
//!
//! `--runs 0` times a single run without a warm-up (for the reference).
//!
//! Every shape timed on an adapter is first checked against the CPU reference on the bench's
//! own input (`--check all`, the default: every window; `--check ends`: the first and the last
//! window of the batch, for long runs; `--check none` skips it and says so on every line). A
//! result beyond tolerance (relative error above 1e-3, or max abs above 1e-3 of the logit
//! scale) stops the bench with exit code 1 before any time is printed: a fast wrong answer is
//! not a timing. The error is printed beside each time.
//!
//! PGCN / TFGCN weights are the full-width golden checkpoints in `MMGCN_FIXTURES` (default
//! `../shared/fixtures`); without them the committed tiny ones (widths / 8) are used, and the
//! output says so. MMGCN has no public full-width checkpoint: its weights are random, with the
//! names and full-width shapes of the authors' model (the reduced fixture's shapes scaled back
//! by 4, as its notes describe), BatchNorm at identity. Inputs are seeded random; every forward
//! is one submission and one readback, after one untimed warm-up run.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use mmgcn::HostTensor;
use mmgcn::backend::{Backend, Cpu, Gpu};
use mmgcn::device::{AdapterChoice, Context};
use mmgcn::frames::sampled_frames;
use mmgcn::graph::Graph;
use mmgcn::model::{Mmgcn, Model, Taps};
use mmgcn::weights::{WeightFile, save_f32};

const REFERENCE: &str = "cpu reference";

struct Options {
    models: Vec<String>,
    lengths: Vec<usize>,
    batches: Vec<usize>,
    backends: Vec<String>,
    runs: usize,
    image: (usize, usize),
    check: Check,
}

#[derive(Clone, Copy, PartialEq)]
enum Check {
    All,
    Ends,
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
        backends: vec!["gpu".into(), "cpu".into()],
        runs: 3,
        image: (480, 640),
        check: Check::All,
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
            "--check" => {
                o.check = match value.as_str() {
                    "all" => Check::All,
                    "ends" => Check::Ends,
                    "none" => Check::None,
                    other => panic!("--check: `{other}` is none of all, ends, none"),
                }
            }
            "--image" => {
                let hw: Vec<usize> = list(&value.replace('x', ","), "image");
                o.image = (hw[0], hw[1]);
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

fn fixtures_dir() -> PathBuf {
    std::env::var_os("MMGCN_FIXTURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/fixtures"))
}

/// The checkpoint for PGCN / TFGCN, and what it is.
fn weights(model: &str) -> (PathBuf, &'static str) {
    let full = fixtures_dir().join(format!("{model}_full_T64.weights.safetensors"));
    if full.exists() {
        return (full, "full width (golden fixture)");
    }
    let tiny = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/tiny")
        .join(match model {
            "pgcn" => "pgcn_tiny_T26.weights.safetensors",
            _ => "tfgcn_tiny_T23.weights.safetensors",
        });
    (
        tiny,
        "TINY widths / 8: MMGCN_FIXTURES has no full-width checkpoint",
    )
}

/// Seeded uniform values in [lo, hi) (xorshift).
fn seeded(shape: &[usize], seed: u64, lo: f32, hi: f32) -> HostTensor {
    let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ seed;
    HostTensor::from_fn(shape.to_vec(), |_| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        lo + (hi - lo) * ((state >> 40) as f32 / (1u64 << 24) as f32)
    })
}

/// MMGCN at full width: the reduced fixture's names, every channel width times 4 except the
/// fixed ones (3 coordinates / colours in, 14 classes, 26 nodes, kernel extents, and the
/// CTR-GC relation width 8 of the first unit, which is 8 at any width), random values.
fn full_width_mmgcn() -> Option<WeightFile> {
    let reduced = fixtures_dir().join("mmgcn_reduced_T90.weights.safetensors");
    let file = WeightFile::open(&reduced).ok()?;
    let mut tensors: BTreeMap<String, HostTensor> = BTreeMap::new();
    for (k, name) in file.names().enumerate() {
        let shape = file.get(name)?.tensor.shape().to_vec();
        let fixed = name.starts_with("data_bn.")
            || name.starts_with("image_encoder.bn3d.")
            || name.ends_with(".PA")
            || name.ends_with(".alpha");
        let l1_relation = name.starts_with("motion_encoder.l1.gcn1.convs.")
            && (name.contains(".conv1.") || name.contains(".conv2."));
        let l1_conv4 =
            name.starts_with("motion_encoder.l1.gcn1.convs.") && name.contains(".conv4.");
        let scale = |axis: usize, d: usize| -> usize {
            if fixed || d == 3 || d == 14 || d == 1 {
                return d;
            }
            match axis {
                0 if l1_relation => d,
                1 if l1_conv4 => d,
                0 | 1 => d * 4,
                _ => d,
            }
        };
        let full: Vec<usize> = if shape.len() == 1 {
            vec![scale(0, shape[0])]
        } else {
            shape
                .iter()
                .enumerate()
                .map(|(a, &d)| if a < 2 { scale(a, d) } else { d })
                .collect()
        };
        let fan_in: usize = full.iter().skip(1).product::<usize>().max(1);
        let t = if name.ends_with("running_var") || (name.ends_with(".weight") && full.len() == 1) {
            HostTensor::from_fn(full.clone(), |_| 1.0)
        } else if name.ends_with("running_mean") || name.ends_with(".bias") {
            HostTensor::zeros(full.clone())
        } else if fixed {
            file.get(name)?.tensor.clone()
        } else {
            let s = (1.0 / fan_in as f32).sqrt();
            seeded(&full, k as u64, -s * 1.7, s * 1.7)
        };
        tensors.insert(name.to_string(), t);
    }
    let path = std::env::temp_dir().join("mmgcn_bench_full_width.safetensors");
    let refs: Vec<(&str, &HostTensor)> = tensors.iter().map(|(k, v)| (k.as_str(), v)).collect();
    save_f32(&path, &refs, &BTreeMap::new()).ok()?;
    WeightFile::open(&path).ok()
}

fn motion(n: usize, t: usize) -> HostTensor {
    // Millimetres, as the datasets store them.
    seeded(&[n, 3, t, 26, 1], (n * 1000 + t) as u64, -600.0, 600.0)
}

/// Windows `idx` of a batched tensor (N, ...).
fn windows(x: &HostTensor, idx: &[usize]) -> HostTensor {
    let per = x.numel() / x.shape()[0];
    let mut shape = x.shape().to_vec();
    shape[0] = idx.len();
    let data = idx
        .iter()
        .flat_map(|&i| x.data()[i * per..(i + 1) * per].iter().copied())
        .collect();
    HostTensor::new(shape, data)
}

/// Runs the model on `b` and on the reference for the windows `o.check` asks for, and stops
/// the bench (exit 1) when they disagree. Returns what to print beside the time.
fn verify<B: Backend>(
    b: &B,
    model: &Model<B>,
    file: &WeightFile,
    o: &Options,
    x: &HostTensor,
    image: Option<&HostTensor>,
    what: &str,
) -> String {
    let n = x.shape()[0];
    let idx: Vec<usize> = match o.check {
        Check::None => return "NOT CHECKED (--check none)".into(),
        Check::All => (0..n).collect(),
        Check::Ends if n > 1 => vec![0, n - 1],
        Check::Ends => vec![0],
    };
    let (xs, is) = (windows(x, &idx), image.map(|i| windows(i, &idx)));
    let got = model.run(b, &xs, is.as_ref()).expect("forward");
    let want = Model::load(file, &Cpu, &Graph::bimacs(), None)
        .and_then(|m| m.run(&Cpu, &xs, is.as_ref()))
        .expect("reference forward");
    let e = mmgcn_reference::ErrorStats::between(got.data(), want.data());
    let scale = want.data().iter().fold(0f32, |m, v| m.max(v.abs())) as f64;
    let checked = if idx.len() == n {
        "all windows".to_string()
    } else {
        format!("windows {idx:?}")
    };
    if !(e.rel <= 1e-3 && e.max_abs <= 1e-3 * scale.max(1e-6)) {
        eprintln!(
            "{what}: WRONG against the CPU reference ({checked}): {e}, logit scale {scale:.3e}; \
             no timing is reported for a wrong answer"
        );
        std::process::exit(1);
    }
    format!(
        "vs reference ({checked}): max abs {:.2e}, rel {:.2e}",
        e.max_abs, e.rel
    )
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

fn bench<B: Backend>(b: &B, file: &WeightFile, o: &Options, label: &str, model: &str) {
    let m = Model::load(file, b, &Graph::bimacs(), None).expect("load");
    for &t in &o.lengths {
        for &n in &o.batches {
            let x = motion(n, t);
            let checked = if label == REFERENCE {
                "the reference itself".to_string()
            } else {
                verify(
                    b,
                    &m,
                    file,
                    o,
                    &x,
                    None,
                    &format!("{model} {label} T {t} N {n}"),
                )
            };
            let (median, best, warm) = time_runs(o.runs, || {
                m.run(b, &x, None).expect("forward");
            });
            println!(
                "{model:<6} {label:<36} T {t:>4} N {n:>2}: median {median:>9.4} s (best {best:.4} s, \
                 {} runs, warm-up {warm:.3} s), {:>8.2} windows/s; {checked}",
                o.runs,
                n as f64 / median
            );
        }
    }
}

/// MMGCN in the paper's setting: per-window time, FLOPs, block shares, memory.
fn bench_mmgcn<B: Backend>(
    b: &B,
    ctx: Option<&Context>,
    file: &WeightFile,
    o: &Options,
    label: &str,
) {
    let model = Model::load(file, b, &Graph::bimacs(), None).expect("load");
    let Model::Mmgcn(m) = &model else {
        unreachable!()
    };
    let weights_bytes = ctx.map(|c| c.stats().pool.allocated_bytes);
    let (h, w) = o.image;
    for &t in &o.lengths {
        for &n in &o.batches {
            let frames = sampled_frames(t).len().max(1);
            let x = motion(n, t);
            let image = seeded(&[n, 3, frames, h, w], 7, 0.0, 1.0);
            let checked = if label == REFERENCE {
                "the reference itself".to_string()
            } else {
                verify(
                    b,
                    &model,
                    file,
                    o,
                    &x,
                    Some(&image),
                    &format!("mmgcn {label} T {t} N {n}"),
                )
            };
            let flops0 = ctx.map(|c| c.stats().flops);
            let (median, best, warm) = time_runs(o.runs, || {
                model.run(b, &x, Some(&image)).expect("forward");
            });
            let flops = match (ctx, flops0) {
                (Some(c), Some(f0)) => {
                    (c.stats().flops - f0) as f64 / (o.runs + usize::from(o.runs > 0)) as f64
                }
                _ => 0.0,
            };
            print!(
                "mmgcn  {label:<36} T {t:>4} N {n:>2}, {frames} frames {h}x{w}: median \
                 {median:.3} s (best {best:.3} s, {} runs, warm-up {warm:.2} s), {:.3} windows/s",
                o.runs,
                n as f64 / median
            );
            if flops > 0.0 {
                print!(
                    ", {:.1} GFLOP per forward ({:.2} per window), {:.2} GFLOP/s",
                    flops / 1e9,
                    flops / 1e9 / n as f64,
                    flops / 1e9 / median
                );
            }
            println!("; {checked}");
            if let (Some(c), Some(wb)) = (ctx, weights_bytes) {
                let held = c.stats().pool.allocated_bytes;
                println!(
                    "       device memory: weights {:.1} MiB, forward plan {:.1} MiB",
                    wb as f64 / 1048576.0,
                    (held - wb) as f64 / 1048576.0
                );
                blocks(b, c, m, &x, &image);
            }
        }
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
    let motion = b.upload(x).unwrap();
    let frames = b.upload(image).unwrap();
    let xb = timed("data_bn", &mut || {
        m.motion.data_bn.forward(b, &motion).unwrap()
    });
    let features = timed("image encoder", &mut || {
        m.image.forward(b, &frames, &mut Taps::none()).unwrap()
    });
    let refined = timed("refinement", &mut || {
        m.refinement
            .forward(b, &xb, &features, &mut Taps::none())
            .unwrap()
    });
    let enc = timed("motion encoder", &mut || {
        m.motion
            .encoder
            .forward(b, &xb, &mut Taps::none())
            .unwrap()
            .c3
    });
    let dec = timed("decoder", &mut || {
        m.decoder
            .forward(b, &enc, (t, 1), &mut Taps::none())
            .unwrap()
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

fn main() {
    let o = options();
    for model in &o.models {
        let (file, what) = if model == "mmgcn" {
            match full_width_mmgcn() {
                Some(f) => (f, "random weights at the authors' full width".to_string()),
                None => {
                    println!("mmgcn: skipped (no mmgcn_reduced_T90 fixture to take names from)");
                    continue;
                }
            }
        } else {
            let (path, what) = weights(model);
            (
                WeightFile::open(&path).expect("weights"),
                format!("{} ({what})", path.display()),
            )
        };
        println!("{model}: {what}");
        for backend in &o.backends {
            match backend.as_str() {
                "gpu" => {
                    let ctx =
                        Arc::new(Context::from_env_or(AdapterChoice::Auto).expect("an adapter"));
                    let label = ctx.adapter().name.clone();
                    let gpu = Gpu::new(Arc::clone(&ctx));
                    if model == "mmgcn" {
                        bench_mmgcn(&gpu, Some(&ctx), &file, &o, &label);
                    } else {
                        bench(&gpu, &file, &o, &label, model);
                    }
                }
                "cpu" if model == "mmgcn" => bench_mmgcn(&Cpu, None, &file, &o, REFERENCE),
                "cpu" => bench(&Cpu, &file, &o, REFERENCE, model),
                other => panic!("--backend: `{other}` is neither gpu nor cpu"),
            }
        }
    }
}
