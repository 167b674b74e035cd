//! Resident memory of one MMGCN forward at camera size (480x640 by default) on the CPU
//! executor, beside PyTorch's and ONNX Runtime's on the same weights and input, and whether
//! it grows over many forwards.
//!
//! ```text
//! cargo bench --bench memory -- [--python PY] [--image 480x640] [--t 120] [--threads 2]
//!     [--forwards 100] [--memory-limit MIB]
//! ```
//!
//! `--memory-limit` runs the CPU executor under `Cpu::set_memory_limit` (its tensors and
//! scratch; kept buffers are released before an op would pass it).
//!
//! Each engine runs in a process of its own (this bench re-run as `--child`;
//! `benches/pytorch/baseline.py --memory`; `benches/pytorch/ort_memory.py` on the dynamo
//! export, in a process that never imports torch), so no peak includes another's. Each
//! reports from `/proc/self/status`: the resident memory once its model is loaded, its peak
//! (VmHWM, the counter `/usr/bin/time -v` reports as the maximum resident set size) after
//! the first forward and after all of them, and the resident memory after forward 1, 10 and
//! 100 (PyTorch's count starts after its warm-up forward). Weights are the seeded full-width checkpoint (`mmgcn::synthetic`); every engine's
//! logits are checked against PyTorch's (relative error 1e-3 of the logit scale) before its
//! memory is reported. Linux only (it reads /proc).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use mmgcn::HostTensor;
use mmgcn::backend::Cpu;
use mmgcn::io::frames::sampled_frames;
use mmgcn::io::safetensors::{WeightFile, save_f32};
use mmgcn::io::write_atomic;
use mmgcn::model::{Model, ModelKind};
use mmgcn::synthetic;
use mmgcn_reference::ErrorStats;

struct Options {
    python: Option<String>,
    image: (usize, usize),
    t: usize,
    threads: usize,
    forwards: usize,
    /// `Cpu::set_memory_limit` for the CPU executor, in MiB (`--memory-limit`).
    memory_limit: Option<u64>,
}

fn options(args: &[String]) -> Options {
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1).cloned())
    };
    let number = |flag: &str, default: usize| {
        value(flag).map_or(default, |v| {
            v.parse()
                .unwrap_or_else(|_| panic!("{flag}: expected a number, found `{v}`"))
        })
    };
    let image = value("--image").map_or((480, 640), |v| {
        let (h, w) = v.split_once('x').expect("--image HxW");
        (h.parse().expect("--image H"), w.parse().expect("--image W"))
    });
    Options {
        python: value("--python"),
        image,
        t: number("--t", 120),
        threads: number("--threads", 2),
        forwards: number("--forwards", 100).max(1),
        memory_limit: value("--memory-limit").map(|v| {
            v.parse()
                .unwrap_or_else(|_| panic!("--memory-limit: expected MiB, found `{v}`"))
        }),
    }
}

/// A field of /proc/self/status (VmRSS, VmHWM) in MiB.
fn status_mib(field: &str) -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    let line = status
        .lines()
        .find(|l| l.starts_with(&format!("{field}:")))
        .unwrap_or_else(|| panic!("no {field} in /proc/self/status"));
    let kib: f64 = line.split_whitespace().nth(1).unwrap().parse().unwrap();
    kib / 1024.0
}

/// The child: the CPU executor on the files, its memory as one JSON line.
fn child(weights: &Path, input: &Path, logits: &Path, o: &Options) {
    let cpu = Cpu::with_threads(o.threads).expect("threads");
    if let Some(mib) = o.memory_limit {
        cpu.set_memory_limit(Some(mib << 20));
    }
    let file = WeightFile::open(weights).expect("weights");
    let model = Model::load(&file, &cpu, None, None).expect("load");
    // The file's bytes are not the model's: dropped, as PyTorch drops its state dict.
    drop(file);
    let inputs = WeightFile::open(input).expect("input");
    let motion = inputs.tensor("motion").expect("motion");
    let image = inputs.get("image").expect("input file").map(|i| i.tensor);
    drop(inputs);
    let loaded = status_mib("VmRSS");
    let mut after = BTreeMap::new();
    let mut first = (0.0, 0, 0);
    for i in 1..=o.forwards {
        let y = model.run(&cpu, &motion, image.as_ref()).expect("forward");
        if i == 1 {
            save_f32(logits, &[("logits", &y)], &BTreeMap::new()).expect("write logits");
            let s = cpu.stats();
            first = (status_mib("VmHWM"), s.allocations, s.allocated_bytes);
        }
        if [1, 10, 100, 1000].contains(&i) || i == o.forwards {
            after.insert(i.to_string(), status_mib("VmRSS"));
        }
    }
    let s = cpu.stats();
    let after: Vec<String> = after
        .iter()
        .map(|(k, v)| format!("\"{k}\": {v:.1}"))
        .collect();
    println!(
        "{{\"engine\": \"cpu\", \"rss_loaded_mib\": {loaded:.1}, \"hwm_first_mib\": {:.1}, \
         \"hwm_mib\": {:.1}, \"rss_after\": {{{}}}, \"arena_first\": [{}, {}], \"arena_last\": \
         [{}, {}]}}",
        first.0,
        status_mib("VmHWM"),
        after.join(", "),
        first.1,
        first.2,
        s.allocations,
        s.allocated_bytes
    );
}

/// The JSON line a child printed last (serde_json parses it).
fn run_child(what: &str, cmd: &mut Command) -> serde_json::Value {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot start: {e}"));
    if !out.status.success() {
        eprintln!("{}", String::from_utf8_lossy(&out.stderr));
        panic!("{what}: exited with {}", out.status);
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .unwrap_or_else(|| panic!("{what}: no JSON line in its output: {stdout}"));
    serde_json::from_str(line).unwrap_or_else(|e| panic!("{what}: {e}: {line}"))
}

fn logits(path: &Path) -> HostTensor {
    let f = WeightFile::open(path).expect("logits file");
    f.tensor("logits").expect("logits")
}

type Row = (String, serde_json::Value, PathBuf);

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let o = options(&args);
    let dir = std::env::temp_dir().join(format!("mmgcn_memory_{}", std::process::id()));
    if let Some(i) = args.iter().position(|a| a == "--child") {
        let path = |k: usize| PathBuf::from(&args[i + k]);
        child(&path(1), &path(2), &path(3), &o);
        return;
    }
    std::fs::create_dir_all(&dir).expect("a temporary folder");
    let (weights, input) = (dir.join("mmgcn.safetensors"), dir.join("input.safetensors"));
    write_inputs(&o, &weights, &input);
    let mut rows = vec![ours(&o, &dir, &weights, &input)];
    match &o.python {
        Some(py) => rows.extend(baselines(&o, py, &dir, &weights, &input)),
        None => println!("PyTorch and ONNX Runtime: skipped (needs --python)"),
    }
    report(&rows);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The seeded full-width MMGCN checkpoint and one input, written for every engine to read.
fn write_inputs(o: &Options, weights: &Path, input: &Path) {
    let kind = ModelKind::Mmgcn;
    let bytes = synthetic::checkpoint_bytes(kind, 1, synthetic::gain(kind)).expect("shapes");
    write_atomic(weights, &bytes).expect("weights");
    let motion = synthetic::motion(1, 1, o.t, 26);
    let image = synthetic::frames(1, 1, sampled_frames(o.t).len().max(1), o.image);
    save_f32(
        input,
        &[("motion", &motion), ("image", &image)],
        &BTreeMap::new(),
    )
    .expect("input");
    println!(
        "MMGCN, T {}, {} frames of {}x{}, N 1, {} threads, seeded full-width weights ({:.1} MiB \
         on disk); {} forwards per engine",
        o.t,
        image.shape()[2],
        o.image.0,
        o.image.1,
        o.threads,
        bytes.len() as f64 / 1048576.0,
        o.forwards
    );
}

/// The CPU executor's row: this bench run again as a child process.
fn ours(o: &Options, dir: &Path, weights: &Path, input: &Path) -> Row {
    let logits = dir.join("cpu.safetensors");
    let limit = o
        .memory_limit
        .iter()
        .flat_map(|m| ["--memory-limit".to_string(), m.to_string()]);
    let measured = run_child(
        "cpu",
        Command::new(std::env::current_exe().expect("this bench"))
            .args(["--child"])
            .arg(weights)
            .arg(input)
            .arg(&logits)
            .args(["--threads", &o.threads.to_string()])
            .args(["--forwards", &o.forwards.to_string()])
            .args(limit),
    );
    let name = match o.memory_limit {
        Some(m) => format!("ours (CPU executor, memory limit {m} MiB)"),
        None => "ours (CPU executor)".to_string(),
    };
    (name, measured, logits)
}

/// PyTorch eager's and ONNX Runtime's rows (the model exported first), each in a process of
/// its own.
fn baselines(o: &Options, py: &str, dir: &Path, weights: &Path, input: &Path) -> Vec<Row> {
    let files = |name: &str| dir.join(name);
    let baseline = || {
        let mut cmd = Command::new(py);
        cmd.arg("benches/pytorch/baseline.py")
            .args(["--model", "mmgcn", "--weights"])
            .arg(weights)
            .arg("--input")
            .arg(input)
            .arg("--logits");
        cmd
    };
    let torch = run_child(
        "torch",
        baseline()
            .arg(files("torch.safetensors"))
            .arg("--memory")
            .args(["--threads", &o.threads.to_string()])
            .args(["--runs", &o.forwards.to_string()]),
    );
    let onnx = files("mmgcn.onnx");
    let exported = baseline()
        .arg(files("unused.safetensors"))
        .arg("--export")
        .arg(&onnx)
        .output()
        .expect("export");
    assert!(exported.status.success(), "the export failed");
    let ort = run_child(
        "ort",
        Command::new(py)
            .arg("benches/pytorch/ort_memory.py")
            .arg("--onnx")
            .arg(&onnx)
            .arg("--input")
            .arg(input)
            .arg("--logits")
            .arg(files("ort.safetensors"))
            .args(["--threads", &o.threads.to_string()])
            .args(["--forwards", &o.forwards.to_string()]),
    );
    vec![
        (
            "PyTorch eager".to_string(),
            torch,
            files("torch.safetensors"),
        ),
        ("ONNX Runtime".to_string(), ort, files("ort.safetensors")),
    ]
}

/// Checks every engine's logits against the first baseline's (else against none) and prints
/// the table.
fn report(rows: &[(String, serde_json::Value, PathBuf)]) {
    let against = rows.get(1).map(|r| logits(&r.2));
    println!(
        "| engine | resident, loaded (MiB) | peak (MiB) | peak over loaded (MiB) | resident \
         after forward 1 / 10 / 100 (MiB) | logits vs PyTorch |"
    );
    println!("|---|---|---|---|---|---|");
    for (name, v, path) in rows {
        let checked = match &against {
            Some(want) => {
                let got = logits(path);
                let e = ErrorStats::between(got.data(), want.data());
                if !(e.rel <= 1e-3 && e.non_finite == 0) {
                    eprintln!("{name}: logits WRONG against PyTorch's: {e}; nothing reported");
                    std::process::exit(1);
                }
                format!("rel {:.1e}", e.rel)
            }
            None => "not checked".into(),
        };
        let mib = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        let after: Vec<String> = ["1", "10", "100"]
            .iter()
            .map(|k| {
                v["rss_after"][*k]
                    .as_f64()
                    .map_or("-".into(), |m| format!("{m:.0}"))
            })
            .collect();
        println!(
            "| {name} | {:.0} | {:.0} | {:.0} | {} | {checked} |",
            mib("rss_loaded_mib"),
            mib("hwm_mib"),
            mib("hwm_mib") - mib("rss_loaded_mib"),
            after.join(" / ")
        );
        if let (Some(a), Some(b)) = (v.get("arena_first"), v.get("arena_last")) {
            println!(
                "  (the executor's arena: allocations and bytes after forward 1 {a}, after the last {b})"
            );
        }
    }
}
