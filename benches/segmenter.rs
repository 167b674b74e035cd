//! The streaming Segmenter, frame by frame: frames/s and per-window latency (the push that
//! completes a window, compute included) for each model on each executor.
//!
//! ```text
//! cargo bench --bench segmenter -- [--model pgcn,tfgcn,mmgcn] [--backend cpu,gpu]
//!     [--frames 360] [--window 120] [--hop 30] [--check first|none]
//! ```
//!
//! PGCN and TFGCN are the full-width golden checkpoints in `MMGCN_FIXTURES` (default
//! `../shared/fixtures`), MMGCN the reduced one (widths / 4, 1 fps images of 120x160, its
//! fixture's size); the motion is a generated scene, MMGCN's images are seeded random.
//! Before any time is printed, the first window is checked against the f64 reference
//! (`--check first`, the default): its logits from the Segmenter's executor and from the
//! reference must agree to 1e-3 relative, or the bench exits 1. The Segmenter's own
//! equality with the offline windowed run is the test suite's (`tests/segmenter.rs`).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use mmgcn::HostTensor;
use mmgcn::backend::{Backend, BackendImpl, Cpu, Gpu, Reference};
use mmgcn::device::{AdapterChoice, Context};
use mmgcn::io::frames::sampled_frames;
use mmgcn::io::safetensors::WeightFile;
use mmgcn::model::Model;
use mmgcn::scenes::scene;
use mmgcn::segmenter::{Segmenter, Windows};
use mmgcn_reference::ErrorStats;

struct Options {
    models: Vec<String>,
    backends: Vec<String>,
    frames: usize,
    windows: Windows,
    check: bool,
}

fn options() -> Options {
    let mut o = Options {
        models: vec!["pgcn".into(), "tfgcn".into(), "mmgcn".into()],
        backends: vec!["cpu".into(), "gpu".into()],
        frames: 360,
        windows: Windows::DEFAULT,
        check: true,
    };
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < args.len() {
        let value = || args.get(i + 1).cloned().unwrap_or_default();
        let list = |v: String| v.split(',').map(str::to_string).collect::<Vec<_>>();
        let num = |v: String, what: &str| -> usize {
            v.parse()
                .unwrap_or_else(|_| panic!("--{what}: cannot read `{v}`"))
        };
        match args[i].as_str() {
            "--model" => o.models = list(value()),
            "--backend" => o.backends = list(value()),
            "--frames" => o.frames = num(value(), "frames"),
            "--window" => o.windows.window = num(value(), "window"),
            "--hop" => o.windows.hop = num(value(), "hop"),
            "--check" => o.check = value() != "none",
            "--bench" => {
                i += 1;
                continue;
            }
            other => panic!("unknown option {other}"),
        }
        i += 2;
    }
    o.windows = Windows::new(o.windows.window, o.windows.hop).expect("--window / --hop");
    o
}

fn fixtures() -> PathBuf {
    std::env::var_os("MMGCN_FIXTURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures"))
        })
}

fn weights(model: &str) -> WeightFile {
    let name = match model {
        "pgcn" => "pgcn_full_T64",
        "tfgcn" => "tfgcn_full_T64",
        "mmgcn" => "mmgcn_reduced_T90",
        other => panic!("--model: {other} is not pgcn, tfgcn or mmgcn"),
    };
    let path = fixtures().join(format!("{name}.weights.safetensors"));
    WeightFile::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// `frames` frames of generated scenes, one after another, as (1, 3, T, 26, 1), and for MMGCN
/// 1 fps images (1, 3, I, 120, 160).
fn input(frames: usize, images: bool) -> (HostTensor, Option<HostTensor>) {
    let (mut parts, mut have, mut seed) = (Vec::new(), 0, 2_000_000);
    while have < frames {
        let s = scene(seed);
        have += s.motion.shape()[2];
        parts.push(s.motion);
        seed += 1;
    }
    let v = 26;
    let motion = HostTensor::from_fn([1, 3, frames, v, 1], |i| {
        let (c, rest) = (i / (frames * v), i % (frames * v));
        let (mut f, node) = (rest / v, rest % v);
        for p in &parts {
            let t = p.shape()[2];
            if f < t {
                return p.data()[(c * t + f) * v + node];
            }
            f -= t;
        }
        unreachable!()
    });
    let image = images.then(|| {
        let count = sampled_frames(frames).len();
        HostTensor::from_fn([1, 3, count, 120, 160], |i| {
            ((i * 2_654_435_761) % 1000) as f32 / 1000.0
        })
    });
    (motion, image)
}

/// The first window of the input, as a model takes it.
fn first_window(
    motion: &HostTensor,
    image: Option<&HostTensor>,
    w: usize,
) -> (HostTensor, Option<HostTensor>) {
    let (t, v) = (motion.shape()[2], motion.shape()[3]);
    let m = HostTensor::from_fn([1, 3, w, v, 1], |i| {
        let (c, rest) = (i / (w * v), i % (w * v));
        motion.data()[c * t * v + rest]
    });
    let img = image.map(|img| {
        let s = img.shape();
        let (ti, p) = (sampled_frames(w).len(), s[3] * s[4]);
        HostTensor::from_fn([1, 3, ti, s[3], s[4]], |i| {
            let (c, rest) = (i / (ti * p), i % (ti * p));
            img.data()[c * s[2] * p + rest]
        })
    });
    (m, img)
}

/// Streams the input one frame at a time; returns (frames/s, window latencies in seconds).
fn stream<B: Backend + Clone>(
    b: &B,
    model: &Model<B>,
    motion: &HostTensor,
    image: Option<&HostTensor>,
    w: Windows,
) -> (f64, Vec<f64>) {
    let mut seg = Segmenter::new(b, model, w).unwrap();
    let (t, v) = (motion.shape()[2], motion.shape()[3]);
    let mut latencies = Vec::new();
    let mut images_pushed = 0;
    let t0 = Instant::now();
    for f in 0..t {
        let frame = HostTensor::from_fn([1, 3, v], |i| {
            motion.data()[(i / v) * t * v + f * v + i % v]
        });
        let img = image.and_then(|img| {
            let s = img.shape();
            let due = (f + 15) / 30;
            (due > images_pushed && images_pushed < s[2]).then(|| {
                let (k, p) = (images_pushed, s[3] * s[4]);
                images_pushed += 1;
                HostTensor::from_fn([1, 3, s[3], s[4]], |i| {
                    img.data()[((i / p) * s[2] + k) * p + i % p]
                })
            })
        });
        let ran = f + 1 >= w.window && (f + 1 - w.window).is_multiple_of(w.hop);
        let p0 = Instant::now();
        seg.push(&frame, img.as_ref()).unwrap();
        if ran {
            latencies.push(p0.elapsed().as_secs_f64());
        }
    }
    seg.finish().unwrap();
    (t as f64 / t0.elapsed().as_secs_f64(), latencies)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn run<B: Backend + Clone>(b: &B, name: &str, model_name: &str, o: &Options, file: &WeightFile) {
    let model = Model::load(file, b, None, None).unwrap();
    let (motion, image) = input(o.frames, model.takes_images());
    if o.check {
        let (m, i) = first_window(&motion, image.as_ref(), o.windows.window);
        let got = model.run(b, &m, i.as_ref()).unwrap();
        let reference = Model::load(file, &Reference, None, None).unwrap();
        let want = reference.run(&Reference, &m, i.as_ref()).unwrap();
        let e = ErrorStats::between(got.data(), want.data());
        if e.rel > 1e-3 {
            eprintln!(
                "{model_name} on {name}: the first window is off the reference (rel {:.2e})",
                e.rel
            );
            std::process::exit(1);
        }
        println!(
            "{model_name} {name}: first window vs reference: max abs {:.2e}, rel {:.2e}",
            e.max_abs, e.rel
        );
    }
    let (fps, lat) = stream(b, &model, &motion, image.as_ref(), o.windows);
    println!(
        "| {model_name} | {name} | {} | {} / {} | {fps:.0} | {:.4} s | {:.1}x |",
        o.frames,
        o.windows.window,
        o.windows.hop,
        median(lat),
        fps / 30.0
    );
}

fn main() {
    let o = options();
    println!(
        "| model | executor | frames | window / hop | frames/s | median window latency | real time at 30 fps |"
    );
    println!("|---|---|---|---|---|---|---|");
    for model in &o.models {
        let file = weights(model);
        for backend in &o.backends {
            match backend.as_str() {
                "cpu" => run(&Cpu::new(), "cpu", model, &o, &file),
                "gpu" => {
                    let ctx =
                        Context::new(&AdapterChoice::from_env().unwrap_or(AdapterChoice::Fallback))
                            .expect("an adapter for --backend gpu");
                    let gpu = Gpu::new(Arc::new(ctx));
                    let name = format!("gpu ({})", gpu.describe());
                    run(&gpu, &name, model, &o, &file)
                }
                other => panic!("--backend: {other} is not cpu or gpu"),
            }
        }
    }
}
