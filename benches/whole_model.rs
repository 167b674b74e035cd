//! Whole-model forward: PGCN and TFGCN at T = 120 and 360, N = 1 and 8, on the chosen adapter
//! and on the CPU reference; prints time per forward and windows per second.
//!
//! A full-width forward takes seconds on a CPU adapter and minutes on the reference, so this is
//! a plain harness (criterion's ten-sample minimum would take hours there), with filters:
//!
//! ```text
//! cargo bench --bench whole_model -- [--model pgcn,tfgcn] [--t 120,360] [--n 1,8]
//!                                    [--backend gpu,cpu] [--runs 3]
//! ```
//!
//! Weights are the full-width golden checkpoints in `MMGCN_FIXTURES` (default
//! `../shared/fixtures`); without them the committed tiny ones (widths / 8) are used, and the
//! output says so. Inputs are seeded random coordinates; every forward is one submission and
//! one readback, after one untimed warm-up run (kernel compilation, buffer planning).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use mmgcn::HostTensor;
use mmgcn::backend::{Backend, Cpu, Gpu};
use mmgcn::device::{AdapterChoice, Context};
use mmgcn::graph::Graph;
use mmgcn::model::Model;
use mmgcn::weights::WeightFile;

struct Options {
    models: Vec<String>,
    lengths: Vec<usize>,
    batches: Vec<usize>,
    backends: Vec<String>,
    runs: usize,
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
        models: vec!["pgcn".into(), "tfgcn".into()],
        lengths: vec![120, 360],
        batches: vec![1, 8],
        backends: vec!["gpu".into(), "cpu".into()],
        runs: 3,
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
            "--runs" => o.runs = list::<usize>(&value, "runs")[0].max(1),
            // cargo bench passes --bench; anything else unknown is ignored the same way.
            _ => {
                i += 1;
                continue;
            }
        }
        i += 2;
    }
    o
}

/// The checkpoint for `model`, and whether it is the full-width one.
fn weights(model: &str) -> (PathBuf, bool) {
    let root = std::env::var_os("MMGCN_FIXTURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/fixtures"));
    let full = root.join(format!("{model}_full_T64.weights.safetensors"));
    if full.exists() {
        return (full, true);
    }
    let tiny_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny");
    let tiny = std::fs::read_dir(&tiny_dir)
        .expect("tests/fixtures/tiny")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| {
            let name = p.file_name().unwrap_or_default().to_string_lossy();
            name.starts_with(&format!("{model}_tiny_")) && name.ends_with(".weights.safetensors")
        })
        .expect("a tiny fixture checkpoint");
    (tiny, false)
}

fn motion(n: usize, t: usize) -> HostTensor {
    let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ (n * 1000 + t) as u64;
    HostTensor::from_fn([n, 3, t, 26, 1], |_| {
        // xorshift: seeded coordinates in [-1, 1).
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 23) as f32 - 1.0
    })
}

fn bench<B: Backend>(b: &B, file: &WeightFile, o: &Options, label: &str, model: &str) {
    let graph = Graph::bimacs();
    let m = Model::load(file, b, &graph, None).expect("load");
    for &t in &o.lengths {
        for &n in &o.batches {
            let x = motion(n, t);
            let t0 = Instant::now();
            m.run(b, &x, None).expect("warm-up forward");
            let warm = t0.elapsed().as_secs_f64();
            let mut times = Vec::with_capacity(o.runs);
            for _ in 0..o.runs {
                let t0 = Instant::now();
                m.run(b, &x, None).expect("forward");
                times.push(t0.elapsed().as_secs_f64());
            }
            times.sort_by(f64::total_cmp);
            let median = times[times.len() / 2];
            println!(
                "{model:<6} {label:<44} T {t:>4} N {n:>2}: median {median:>9.4} s (best {:.4} s, \
                 {} runs, warm-up {warm:.3} s), {:>8.2} windows/s",
                times[0],
                times.len(),
                n as f64 / median
            );
        }
    }
}

fn main() {
    let o = options();
    for model in &o.models {
        let (path, full) = weights(model);
        let file = WeightFile::open(&path).expect("weights");
        println!(
            "{model}: {} ({})",
            path.display(),
            if full {
                "full width"
            } else {
                "TINY widths / 8: MMGCN_FIXTURES has no full-width checkpoint"
            }
        );
        for backend in &o.backends {
            match backend.as_str() {
                "gpu" => {
                    let ctx = Context::from_env_or(AdapterChoice::Auto).expect("an adapter");
                    let label = ctx.adapter().name.clone();
                    let gpu = Gpu::new(Arc::new(ctx));
                    bench(&gpu, &file, &o, &label, model);
                }
                "cpu" => bench(&Cpu, &file, &o, "cpu reference", model),
                other => panic!("--backend: `{other}` is neither gpu nor cpu"),
            }
        }
    }
}
