//! `benches/gpu/run.sh`, the real-GPU check, on the test adapter in a smoke configuration
//! (PGCN, N = 1, T = 24, the tiled kernel family, f32), from a copy of the checkout at another
//! path with no `../shared` beside it, with what `benches/gpu/prepare.sh` would carry made
//! here: so that the script that must work first time on a bare GPU machine cannot rot.
//! Also: a listed golden case that is missing, and reference logits that are wrong, fail it.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use mmgcn::io::safetensors::{WeightFile, save_f32};

const MMGCN: &str = env!("CARGO_BIN_EXE_mmgcn");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// A copy of the checkout's tracked files (or, without git, of what run.sh reads) in a fresh
/// temporary folder, with its `gpu-travel/`: the CLI stripped and compressed as prepare.sh
/// makes it, the smoke configuration, and the reference logits of its one window.
fn prepared_copy(tag: &str, cases: &str) -> (PathBuf, PathBuf) {
    let base = std::env::temp_dir().join(format!("mmgcn_gpu_run_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let copy = base.join("checkout");
    copy_checkout(&copy);
    let travel = copy.join("gpu-travel");
    for dir in ["bin", "golden"] {
        std::fs::create_dir_all(travel.join(dir)).unwrap();
    }
    carry_binary(&travel.join("bin"));
    std::fs::write(travel.join("golden/CASES"), cases).unwrap();
    std::fs::write(
        travel.join("config"),
        "MODELS=pgcn\nT=24\nBATCHES=1\nIMAGE=48x64\n",
    )
    .unwrap();
    let out = Command::new(MMGCN)
        .current_dir(&copy)
        .args(["bench", "--model", "pgcn", "--t", "24", "--n", "1"])
        .arg("--write-reference")
        .arg(travel.join("reference.safetensors"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    (base, copy)
}

fn copy_checkout(to: &Path) {
    let listed = Command::new("git")
        .args([
            "ls-files",
            "-z",
            "--cached",
            "--others",
            "--exclude-standard",
        ])
        .current_dir(ROOT)
        .output()
        .ok()
        .filter(|o| o.status.success() && !o.stdout.is_empty());
    let files: Vec<String> = match listed {
        Some(o) => String::from_utf8(o.stdout)
            .unwrap()
            .split('\0')
            .filter(|s| !s.is_empty())
            .map(String::from)
            .collect(),
        None => ["benches/gpu", "benches/pytorch", "tests/fixtures/tiny"]
            .iter()
            .flat_map(|d| walk(&Path::new(ROOT).join(d)))
            .collect(),
    };
    for f in files {
        let (src, dst) = (Path::new(ROOT).join(&f), to.join(&f));
        if src.is_file() {
            std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
            std::fs::copy(&src, &dst).unwrap();
        }
    }
}

fn walk(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p.strip_prefix(ROOT).unwrap().to_string_lossy().into_owned());
        }
    }
    out
}

/// `bin/mmgcn.xz` as prepare.sh makes it (strip, xz), where strip and xz exist; else the
/// binary is named by MMGCN_BIN instead (see [`run`]).
fn carry_binary(bin: &Path) -> bool {
    let stripped = bin.join("mmgcn");
    let ok = Command::new("strip")
        .arg("-o")
        .arg(&stripped)
        .arg(MMGCN)
        .status()
        .is_ok_and(|s| s.success())
        && Command::new("xz")
            .args(["-1", "-f"])
            .arg(&stripped)
            .status()
            .is_ok_and(|s| s.success());
    let _ = std::fs::remove_file(&stripped);
    ok
}

/// run.sh from the copy, started from the temporary folder (not the copy), with `env`.
fn run(base: &Path, copy: &Path, env: &[(&str, &str)]) -> Output {
    let mut cmd = Command::new("bash");
    cmd.arg(copy.join("benches/gpu/run.sh"))
        .current_dir(base)
        .env_remove("MMGCN_FIXTURES")
        .env("OUT", base.join("out"))
        .env("DEVICE", "fallback")
        .env("FAMILIES", "tiled")
        .env("PRECISIONS", "f32")
        .env("TORCH", "0")
        // One timed run per tile candidate at 8 frames: the smoke checks that the tune step
        // works, not its figures.
        .env("TUNE_RUNS", "1")
        .env("TUNE_T", "8");
    if !copy.join("gpu-travel/bin/mmgcn.xz").exists() {
        cmd.env("MMGCN_BIN", MMGCN);
    }
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.output().unwrap()
}

fn adapter_or_skip() -> bool {
    common::gpu().is_some()
}

#[test]
fn run_sh_smoke_configuration_passes_from_a_copy_of_the_checkout() {
    if !adapter_or_skip() {
        return;
    }
    let (base, copy) = prepared_copy("smoke", "pgcn_tiny_T26");
    assert!(!copy.join("../shared").exists());
    let out = run(&base, &copy, &[]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "run.sh failed:\n{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The summary: the checked, timed cell, and no failed step.
    assert!(text.contains("| tiled | PGCN | 1 | f32 |"), "{text}");
    assert!(text.contains("steps, 0 failed"), "{text}");
    // The tune step's rule-against-tuned line for the model, in the summary.
    assert!(text.contains("| tune_tiled_f32 | PGCN | 1 |"), "{text}");
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(base.join("out/gpu_bench.json")).unwrap()).unwrap();
    let steps = json["steps"].as_object().unwrap();
    for step in [
        "info",
        "check_tiled_f32",
        "golden_tiled_f32_pgcn_tiny_T26",
        "tune_tiled_f32",
        "bench_tiled_f32",
    ] {
        assert_eq!(steps[step]["exit_code"], 0, "{step}");
    }
    let row = &json["rows"][0];
    assert!(row["windows_per_s"].as_f64().unwrap() > 0.0);
    assert!(row["rel"].as_f64().unwrap() < 1e-3);
    let _ = std::fs::remove_dir_all(base);
}

#[test]
fn run_sh_fails_on_a_missing_golden_case_and_on_wrong_reference_logits() {
    if !adapter_or_skip() {
        return;
    }
    let (base, copy) = prepared_copy("negative", "pgcn_tiny_T26 no_such_case_T1");
    // Every reference logit doubled: the bench must refuse to time the cell.
    let path = copy.join("gpu-travel/reference.safetensors");
    let file = WeightFile::open(&path).unwrap();
    let doubled: Vec<(String, mmgcn::HostTensor)> = file
        .names()
        .map(|n| {
            let t = &file.tensor(n).unwrap();
            let data = t.data().iter().map(|v| 2.0 * v).collect();
            (
                n.to_string(),
                mmgcn::HostTensor::new(t.shape().to_vec(), data),
            )
        })
        .collect();
    let named: Vec<(&str, &mmgcn::HostTensor)> =
        doubled.iter().map(|(k, v)| (k.as_str(), v)).collect();
    save_f32(&path, &named, file.metadata()).unwrap();
    let out = run(&base, &copy, &[("TUNE", "0")]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(
        text.contains("golden case no_such_case_T1 is listed but not carried"),
        "{text}"
    );
    assert!(text.contains("2 failed"), "{text}");
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(base.join("out/gpu_bench.json")).unwrap()).unwrap();
    let code = json["steps"]["bench_tiled_f32"]["exit_code"].as_i64();
    assert_ne!(code.expect("the bench step is in the JSON"), 0);
    assert!(
        json["rows"][0].get("windows_per_s").is_none(),
        "a wrong cell has no time"
    );
    let _ = std::fs::remove_dir_all(base);
}
