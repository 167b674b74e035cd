//! PyTorch eager beside our executor: benches/pytorch/baseline.py on the same seeded weights
//! and inputs, in one process per model (every batch size and precision), its logits checked
//! against the same reference windows as ours.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use mmgcn::io::safetensors::{WeightFile, save_f32};
use mmgcn::io::write_atomic;
use mmgcn::{Error, HostTensor};

use super::{BenchArgs, Cells, Row, check, print_row, torch_bound};

/// Runs the baseline on `cells`; a baseline that fails gives failed rows, not an error, so
/// that the rest of a run still reports.
pub fn time(
    script: &Path,
    cells: &Cells,
    want: &BTreeMap<usize, HostTensor>,
    args: &BenchArgs,
) -> mmgcn::Result<Vec<Row>> {
    let dir = std::env::temp_dir().join(format!("mmgcn_bench_torch_{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|source| Error::Io {
        path: dir.clone(),
        source,
    })?;
    let files = Files::write(&dir, cells)?;
    let output = Command::new(&args.torch_python)
        .arg(script)
        .args(["--model", &cells.kind.to_string().to_lowercase()])
        .arg("--weights")
        .arg(&files.weights)
        .arg("--input")
        .arg(&files.input)
        .arg("--logits")
        .arg(&files.logits)
        .args(["--batches", &join(&cells.batches)])
        .args(["--precisions", &args.torch_precisions.join(",")])
        .args(["--runs", &args.runs.max(1).to_string()])
        .args(["--device", &args.torch_device])
        .stderr(Stdio::inherit())
        .output();
    let rows = match output {
        Ok(out) if out.status.success() => {
            let mut rows = read_rows(cells, want, &out.stdout, &files.logits);
            rows.extend(unreported(cells, args, &rows));
            rows
        }
        Ok(out) => failed(
            cells,
            args,
            &format!("the PyTorch baseline exited with {}", out.status),
        ),
        Err(e) => failed(
            cells,
            args,
            &format!("could not run {}: {e}", args.torch_python),
        ),
    };
    let _ = std::fs::remove_dir_all(&dir);
    for r in &rows {
        print_row(r);
    }
    Ok(rows)
}

struct Files {
    weights: PathBuf,
    input: PathBuf,
    logits: PathBuf,
}

impl Files {
    fn write(dir: &Path, cells: &Cells) -> mmgcn::Result<Self> {
        let files = Self {
            weights: dir.join("weights.safetensors"),
            input: dir.join("input.safetensors"),
            logits: dir.join("logits.safetensors"),
        };
        write_atomic(&files.weights, &cells.bytes)?;
        let mut tensors = vec![("motion", &cells.motion)];
        if let Some(f) = &cells.frames {
            tensors.push(("image", f));
        }
        save_f32(&files.input, &tensors, &BTreeMap::new())?;
        Ok(files)
    }
}

/// One row per JSON line the baseline printed: `{"n", "precision", "median", "best"}`, its
/// logits (`n{N}.{precision}` in the logits file) checked.
fn read_rows(
    cells: &Cells,
    want: &BTreeMap<usize, HostTensor>,
    stdout: &[u8],
    logits: &Path,
) -> Vec<Row> {
    let file = WeightFile::open(logits);
    String::from_utf8_lossy(stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["n"].is_u64())
        .map(|v| {
            let n = v["n"].as_u64().unwrap_or(0) as usize;
            let precision = v["precision"].as_str().unwrap_or("?").to_string();
            let got = file.as_ref().map_err(|e| e.to_string()).and_then(|f| {
                let name = format!("n{n}.{precision}");
                match f.get(&name) {
                    Ok(Some(t)) => Ok(t.tensor),
                    Ok(None) => Err(format!("no `{name}` logits")),
                    Err(e) => Err(e.to_string()),
                }
            });
            let checked = match (v["error"].as_str(), got) {
                (Some(e), _) => Err(format!("PyTorch: {e}")),
                (None, Err(e)) => Err(e),
                (None, Ok(got)) => check(cells, n, &got, want, torch_bound(&precision)),
            };
            let seconds = match (&checked, v["median"].as_f64(), v["best"].as_f64()) {
                (Ok(_), Some(m), Some(b)) => Some((m, b)),
                _ => None,
            };
            Row {
                model: cells.kind,
                n,
                runner: "torch",
                precision,
                seconds,
                checked,
            }
        })
        .collect()
}

/// A failed row for every cell asked for that the baseline printed no line for: nothing is
/// dropped without a word.
fn unreported(cells: &Cells, args: &BenchArgs, got: &[Row]) -> Vec<Row> {
    failed(
        cells,
        args,
        "the PyTorch baseline printed no line for this cell",
    )
    .into_iter()
    .filter(|f| !got.iter().any(|r| r.n == f.n && r.precision == f.precision))
    .collect()
}

/// A failed row for every cell the baseline was asked for.
fn failed(cells: &Cells, args: &BenchArgs, why: &str) -> Vec<Row> {
    let mut rows = Vec::new();
    for &n in &cells.batches {
        for p in &args.torch_precisions {
            rows.push(Row {
                model: cells.kind,
                n,
                runner: "torch",
                precision: p.clone(),
                seconds: None,
                checked: Err(why.to_string()),
            });
        }
    }
    rows
}

fn join(v: &[usize]) -> String {
    v.iter()
        .map(|n| n.to_string())
        .collect::<Vec<_>>()
        .join(",")
}
