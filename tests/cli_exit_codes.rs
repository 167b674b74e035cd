//! The CLI's exit codes, one table for every subcommand (docs/usage.md's "Exit codes"): 0 when the
//! command did its job, 1 when it ran and a check it makes failed, 2 on bad input (arguments,
//! files, values) or any other error that stopped it. Each row is run as a user would, from the
//! outside, on the native CPU executor so that no adapter is needed.

mod common;

use std::path::Path;

use common::cli::mmgcn;

const TINY_PGCN: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/tiny/pgcn_tiny_T26.weights.safetensors"
);
const TINY_PGCN_IO: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/tiny/pgcn_tiny_T26.io.safetensors"
);

/// A checkpoint that is recognisably PGCN but lacks one tensor: `info --weights` fails its
/// validation (exit 1), where a file that is no checkpoint at all is bad input (exit 2).
fn pgcn_missing_a_tensor(out: &Path) {
    let bytes = std::fs::read(TINY_PGCN).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let kept: Vec<_> = st
        .tensors()
        .into_iter()
        .filter(|(name, _)| name != "l9.gcn1.PA")
        .collect();
    assert!(kept.len() + 1 == st.len(), "the tiny PGCN has l9.gcn1.PA");
    std::fs::write(out, safetensors::serialize(kept, None).unwrap()).unwrap();
}

#[test]
fn every_subcommand_exits_0_1_or_2_as_documented() {
    let d = common::scratch_dir("exit-codes");
    let p = |name: &str| d.join(name).display().to_string();
    std::fs::write(d.join("truth.json"), "[0, 0, 1, 1, 2, 2]").unwrap();
    std::fs::write(d.join("pred.json"), "[0, 1, 1, 1, 2, 2]").unwrap();
    std::fs::write(d.join("labels_out_of_range.json"), "[0, 0, 99, 1, 2, 2]").unwrap();
    std::fs::write(d.join("not_json.json"), "{ this is not json").unwrap();
    std::fs::write(d.join("garbage.safetensors"), b"not a checkpoint").unwrap();
    pgcn_missing_a_tensor(&d.join("missing.safetensors"));
    let (truth, pred, out_of_range, not_json) = (
        p("truth.json"),
        p("pred.json"),
        p("labels_out_of_range.json"),
        p("not_json.json"),
    );
    let (garbage, missing, logits) = (
        p("garbage.safetensors"),
        p("missing.safetensors"),
        p("logits.safetensors"),
    );
    let (scenes, never) = (p("scenes"), p("never.safetensors"));
    let cpu = ["--device", "cpu"];
    let with = |head: &[&'static str], tail: &[&str]| -> Vec<String> {
        head.iter().chain(tail).map(|s| s.to_string()).collect()
    };
    // (what, arguments, expected exit code)
    let rows: Vec<(&str, Vec<String>, i32)> = vec![
        ("--help", with(&["--help"], &[]), 0),
        ("unknown subcommand", with(&["frobnicate"], &[]), 2),
        (
            "info --weights: valid",
            with(&["info", "--weights", TINY_PGCN], &[]),
            0,
        ),
        (
            "info --weights: a tensor missing",
            with(&["info", "--weights"], &[&missing]),
            1,
        ),
        (
            "info --weights: not a checkpoint",
            with(&["info", "--weights"], &[&garbage]),
            2,
        ),
        ("info: unknown option", with(&["info", "--bogus"], &[]), 2),
        ("check on the CPU executor", with(&["check"], &cpu), 0),
        (
            "check: unknown device",
            with(&["check", "--device", "quantum"], &[]),
            2,
        ),
        (
            "check: a kernel outside tolerance (every tolerance scaled to 0)",
            with(&["check", "--tolerance-scale", "0"], &cpu),
            1,
        ),
        (
            "check: f16 asked of the CPU executor (f16 is a wgpu storage path)",
            with(&["check", "--precision", "f16"], &cpu),
            2,
        ),
        (
            "check: a precision that does not exist",
            with(&["check", "--precision", "bf16"], &cpu),
            2,
        ),
        (
            "check: a negative tolerance scale",
            with(&["check", "--tolerance-scale=-1"], &cpu),
            2,
        ),
        (
            "forward",
            with(
                &[
                    "forward",
                    "--weights",
                    TINY_PGCN,
                    "--input",
                    TINY_PGCN_IO,
                    "--output",
                ],
                &[&logits],
            )
            .into_iter()
            .chain(cpu.map(String::from))
            .collect(),
            0,
        ),
        (
            "forward --debug: a layer beyond --tolerance",
            with(
                &[
                    "forward",
                    "--debug",
                    "--tolerance",
                    "0",
                    "--weights",
                    TINY_PGCN,
                    "--input",
                    TINY_PGCN_IO,
                ],
                &cpu,
            ),
            1,
        ),
        (
            "forward: input missing",
            with(
                &["forward", "--weights", TINY_PGCN, "--input"],
                &[&p("nowhere.safetensors")],
            ),
            2,
        ),
        (
            "forward: weights not a checkpoint",
            with(
                &["forward", "--input", TINY_PGCN_IO, "--weights"],
                &[&garbage, "--output", &never],
            ),
            2,
        ),
        (
            "eval",
            with(&["eval", "--truth"], &[&truth, "--pred", &pred]),
            0,
        ),
        (
            "eval: a label out of range",
            with(&["eval", "--truth"], &[&truth, "--pred", &out_of_range]),
            2,
        ),
        (
            "eval: not JSON",
            with(&["eval", "--truth"], &[&not_json, "--pred", &pred]),
            2,
        ),
        ("segment the built-in demo", with(&["segment"], &cpu), 0),
        (
            "segment: not JSON",
            with(&["segment", "--input"], &[&not_json]),
            2,
        ),
        (
            "segment: --hop above --window",
            with(&["segment", "--window", "30", "--hop", "60"], &cpu),
            2,
        ),
        (
            "robustness",
            with(&["robustness", "--levels", "0,0.1"], &cpu),
            0,
        ),
        (
            "robustness: a level above 1",
            with(&["robustness", "--levels", "1.5"], &cpu),
            2,
        ),
        (
            "scenes",
            with(&["scenes", "--count", "1", "--sequences"], &[&scenes]),
            0,
        ),
        (
            "scenes: zero scenes",
            with(&["scenes", "--count", "0", "--sequences"], &[&scenes]),
            2,
        ),
        (
            "segment: --fps 0",
            with(&["segment", "--fps", "0"], &cpu),
            2,
        ),
        (
            "segment: --fps nan",
            with(&["segment", "--fps", "nan"], &cpu),
            2,
        ),
        (
            "segment: more threads than an executor takes",
            with(&["segment", "--threads", "100000"], &cpu),
            2,
        ),
        (
            "segment: an --output that cannot be written (said before the run)",
            with(&["segment", "--output", "/nonexistent/dir/o.json"], &cpu),
            2,
        ),
        (
            "forward: --repeat 0",
            with(
                &[
                    "forward",
                    "--repeat",
                    "0",
                    "--weights",
                    TINY_PGCN,
                    "--input",
                ],
                &[TINY_PGCN_IO],
            ),
            2,
        ),
        ("bench: --runs 0", with(&["bench", "--runs", "0"], &cpu), 2),
        (
            "bench: a --torch-script that is not there",
            with(&["bench", "--torch-script", "MISSING.py"], &cpu),
            2,
        ),
        (
            "eval: no classes",
            with(
                &["eval", "--classes", "0", "--truth"],
                &[&truth, "--pred", &pred],
            ),
            2,
        ),
        (
            "forward: required arguments missing",
            with(&["forward"], &[]),
            2,
        ),
    ];
    for (what, args, want) in &rows {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = mmgcn(&args, &d);
        assert_eq!(
            out.status.code(),
            Some(*want),
            "{what}: mmgcn {args:?}\nstdout: {}\nstderr: {}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        if *want == 2 {
            // Bad input is one clear line on stderr, never a panic (clap's own errors too).
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(!err.contains("panicked"), "{what}: {err}");
            assert_eq!(
                err.trim().lines().count(),
                1,
                "{what}: one line on stderr: {err}"
            );
        }
    }
    assert!(Path::new(&logits).exists(), "forward wrote its output");
    assert!(
        !Path::new(&never).exists(),
        "a failed forward left an output file"
    );
}

/// f16 refused where it cannot run says what was expected and where it can run instead.
#[test]
fn f16_on_an_executor_without_it_names_what_it_needs() {
    let d = common::scratch_dir("f16-refused");
    let out = mmgcn(&["check", "--device", "cpu", "--precision", "f16"], &d);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("expected a wgpu adapter with SHADER_F16") && err.contains("f32 storage"),
        "{err}"
    );
}

/// The tiny PGCN case's io file with `shift` added to its first stored logit, written as
/// `DIR/pgcn_tiny_T26.io.safetensors` (with the case's JSON beside it when `golden`), or as
/// `DIR/plain.safetensors` (no golden record: the relative bound applies).
fn shifted_case(d: &Path, shift: f32, golden: bool) -> String {
    let bytes = std::fs::read(TINY_PGCN_IO).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.shape().to_vec(), v.data().to_vec()))
        .collect();
    let logits = owned.iter_mut().find(|t| t.0 == "logits").unwrap();
    let first = f32::from_le_bytes(logits.2[..4].try_into().unwrap()) + shift;
    logits.2[..4].copy_from_slice(&first.to_le_bytes());
    let views: Vec<(String, safetensors::tensor::TensorView)> = owned
        .iter()
        .map(|(n, s, b)| {
            let v = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b);
            (n.clone(), v.unwrap())
        })
        .collect();
    let name = if golden {
        "pgcn_tiny_T26.io.safetensors"
    } else {
        "plain.safetensors"
    };
    let path = d.join(name);
    std::fs::write(&path, safetensors::serialize(views, None).unwrap()).unwrap();
    if golden {
        let json = TINY_PGCN_IO.replace(".io.safetensors", ".json");
        std::fs::copy(json, d.join("pgcn_tiny_T26.json")).unwrap();
    }
    path.to_string_lossy().into_owned()
}

/// `forward` on an input holding `logits` holds its output to the golden tests' bound (4x
/// PyTorch's f32 error, in f16 that times 8192; the relative bound without a golden record)
/// and exits 1 beyond it, saying by how much.
#[test]
fn forward_exits_1_when_the_logits_it_compares_are_beyond_tolerance() {
    let d = common::scratch_dir("forward-beyond");
    // PyTorch's f32 error on this case's logits is 4.9e-6: the bound is 1.96e-5.
    let cases = [
        (
            2e-6,
            true,
            0,
            "within tolerance (f32): max abs <= 4 x PyTorch's float32 error",
        ),
        (1e-3, true, 1, "BEYOND TOLERANCE (f32)"),
        (
            1e-3,
            false,
            0,
            "within tolerance (f32): relative error <= 1e-3",
        ),
        (1.0, false, 1, "BEYOND TOLERANCE (f32)"),
    ];
    for (shift, golden, code, said) in cases {
        let input = shifted_case(&d, shift, golden);
        let args = [
            "forward",
            "--device",
            "cpu",
            "--weights",
            TINY_PGCN,
            "--input",
            &input,
        ];
        let out = mmgcn(&args, &d);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert_eq!(out.status.code(), Some(code), "shift {shift}: {stdout}");
        assert!(stdout.contains(said), "shift {shift}: {stdout}");
        if code == 1 {
            assert!(stdout.contains("x the bound"), "says by how much: {stdout}");
        }
    }
    // f16 storage takes the f16 bound (0.16 here): 0.05 passes, 1.0 does not.
    if common::gpu().is_some() {
        for (shift, code) in [(0.05, 0), (1.0, 1)] {
            let input = shifted_case(&d, shift, true);
            let args = [
                "forward",
                "--device",
                "fallback",
                "--precision",
                "f16",
                "--weights",
                TINY_PGCN,
                "--input",
                &input,
            ];
            let out = mmgcn(&args, &d);
            let stdout = String::from_utf8_lossy(&out.stdout);
            assert_eq!(
                out.status.code(),
                Some(code),
                "f16, shift {shift}: {stdout}"
            );
            assert!(stdout.contains("(f16)"), "{stdout}");
        }
    }
    let _ = std::fs::remove_dir_all(d);
}

/// Under an address-space limit (`ulimit -v`) a forward too large for what is left of it is
/// refused (exit 2, the limit named, no output file) where the allocator used to abort the
/// process (SIGABRT). The limit (600 MB) holds the program and its weights; the forward of
/// 20,000 frames at once needs buffers of hundreds of MB more.
#[test]
fn a_forward_past_the_address_space_limit_is_refused_not_aborted() {
    let d = common::scratch_dir("address-space");
    let input = d.join("long.safetensors");
    let motion = mmgcn::HostTensor::from_fn([1, 3, 20_000, 26, 1], |i| {
        ((i * 7919) % 1000) as f32 - 500.0
    });
    mmgcn::io::safetensors::save_f32(&input, &[("motion", &motion)], &Default::default()).unwrap();
    let weights = concat!(env!("CARGO_MANIFEST_DIR"), "/models/demo_tfgcn.safetensors");
    let output = d.join("never.safetensors");
    let out = std::process::Command::new("sh")
        .arg("-c")
        .arg("ulimit -v 600000 && exec \"$0\" \"$@\"")
        .arg(env!("CARGO_BIN_EXE_mmgcn"))
        .args([
            "forward",
            "--device",
            "cpu",
            "--weights",
            weights,
            "--input",
        ])
        .arg(&input)
        .arg("--output")
        .arg(&output)
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("address-space limit (ulimit -v)"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(!output.exists());
    std::fs::remove_dir_all(&d).ok();
}
