//! The C and C++ examples, built the way a user builds them: the library installed by
//! capi/install.sh into a fresh prefix, the C example compiled with pkg-config, the C++ one
//! with CMake's find_package, the error-path program linked statically. Their logits and
//! scores must equal the Rust API's on the same executor to the bit, and every program must
//! run clean under valgrind (no leak, no invalid read or write), error paths included.
//!
//! Needs cc, c++, pkg-config, cmake and valgrind (.ci/run installs them); without one, each
//! test says so and passes, except under CI=true, where a missing tool fails. The library
//! and the `mmgcn` binary come from the same `cargo test --workspace` build.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use mmgcn::HostTensor;
use mmgcn::io::sequences::read_sequences;
use mmgcn::model::DEMO_WEIGHTS;
use mmgcn::segmenter::Windows;
use mmgcn::session::{Session, SessionOptions};
use mmgcn::weights::WeightFile;

/// target/release (or the profile folder the tests run from).
fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test's path");
    exe.parent()
        .and_then(Path::parent)
        .expect("target/PROFILE/deps/test")
        .to_path_buf()
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn have(tool: &str) -> bool {
    Command::new(tool)
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Whether every tool is here; a missing one fails under CI=true and skips otherwise.
fn tools(needed: &[&str]) -> bool {
    let missing: Vec<&str> = needed.iter().copied().filter(|t| !have(t)).collect();
    if missing.is_empty() {
        return true;
    }
    let msg = format!("missing {missing:?} (.ci/run installs them)");
    assert!(std::env::var("CI").as_deref() != Ok("true"), "{msg}");
    eprintln!("skipped: {msg}");
    false
}

fn run(cmd: &mut Command) -> Output {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("could not start {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// One install, one demo scene and the built programs, shared by the tests of this file.
struct Built {
    dir: PathBuf,
    /// The demo scene's first 40 frames: what runs under valgrind, some 600 times slower
    /// than natively here.
    short_scene: PathBuf,
    scene: PathBuf,
    c_example: PathBuf,
    cpp_example: PathBuf,
    error_paths: PathBuf,
}

fn built() -> &'static Built {
    static BUILT: OnceLock<Built> = OnceLock::new();
    BUILT.get_or_init(build)
}

fn build() -> Built {
    let dir = std::env::temp_dir().join(format!("mmgcn-capi-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let prefix = dir.join("prefix");
    let from = profile_dir();
    // A test build leaves the C libraries in deps/ (`cargo build` copies them up a level).
    run(Command::new("bash")
        .arg(repo().join("capi/install.sh"))
        .arg("--prefix")
        .arg(&prefix)
        .arg("--from")
        .arg(from.join("deps")));

    let mmgcn = from.join("mmgcn");
    assert!(
        mmgcn.exists(),
        "{} is missing: run the workspace's tests (cargo test --release --workspace), which \
         build the CLI beside the library",
        mmgcn.display()
    );
    let scenes = dir.join("scenes");
    run(Command::new(&mmgcn)
        .args(["scenes", "--demo", "--sequences"])
        .arg(&scenes));

    let pkg = |args: &[&str]| -> Vec<String> {
        let out = run(Command::new("pkg-config")
            .args(args)
            .arg("mmgcn")
            .env("PKG_CONFIG_PATH", prefix.join("lib/pkgconfig")));
        String::from_utf8(out.stdout)
            .unwrap()
            .split_whitespace()
            .map(String::from)
            .collect()
    };
    let cflags = pkg(&["--cflags"]);
    let libs = pkg(&["--libs"]);
    let rpath = format!("-Wl,-rpath,{}", prefix.join("lib").display());

    // The C example, against the shared library, as examples/c/Makefile builds it.
    let c_example = dir.join("segment_scene");
    run(Command::new("cc")
        .args(["-O2", "-Wall", "-Wextra", "-Werror", "-std=c11"])
        .arg(repo().join("examples/c/segment_scene.c"))
        .args(&cflags)
        .args(&libs)
        .arg(&rpath)
        .arg("-o")
        .arg(&c_example));

    // The error paths, against the static library and pkg-config's Libs.private.
    let static_lib = prefix.join("lib/libmmgcn.a").display().to_string();
    let static_libs: Vec<String> = pkg(&["--libs", "--static"])
        .into_iter()
        .map(|a| {
            if a == "-lmmgcn" {
                static_lib.clone()
            } else {
                a
            }
        })
        .collect();
    let error_paths = dir.join("error_paths");
    run(Command::new("cc")
        .args(["-O1", "-g", "-Wall", "-Wextra", "-Werror", "-std=c11"])
        .arg(repo().join("capi/tests/c/error_paths.c"))
        .args(&cflags)
        .args(&static_libs)
        .arg("-o")
        .arg(&error_paths));

    // The C++ example, with CMake's find_package(mmgcn).
    let cpp_build = dir.join("cpp-build");
    run(Command::new("cmake")
        .arg("-S")
        .arg(repo().join("examples/cpp"))
        .arg("-B")
        .arg(&cpp_build)
        .arg(format!("-DCMAKE_PREFIX_PATH={}", prefix.display()))
        .arg("-DCMAKE_BUILD_TYPE=Release")
        .arg("-DCMAKE_CXX_FLAGS=-Wall -Wextra -Werror"));
    run(Command::new("cmake").arg("--build").arg(&cpp_build));
    let scene = scenes.join("demo.json");
    let short_scene = scenes.join("demo_first_40.json");
    write_first_frames(&scene, 40, &short_scene);
    Built {
        cpp_example: cpp_build.join("stream_segment"),
        scene,
        short_scene,
        dir,
        c_example,
        error_paths,
    }
}

/// The sequence file `from` (the authors' JSON) cut to its first `frames` frames.
fn write_first_frames(from: &Path, frames: usize, to: &Path) {
    let text = std::fs::read_to_string(from).unwrap();
    let mut doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    for key in ["nodes", "label"] {
        let list = doc[key]
            .as_array_mut()
            .unwrap_or_else(|| panic!("{key}: a list"));
        assert!(list.len() > frames, "{key}: longer than {frames} frames");
        list.truncate(frames);
    }
    std::fs::write(to, doc.to_string()).unwrap();
}

const TOOLS: &[&str] = &["cc", "c++", "pkg-config", "cmake"];

fn floats(path: &Path) -> Vec<f32> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    bytes
        .chunks_exact(4)
        .map(|b| f32::from_ne_bytes(b.try_into().unwrap()))
        .collect()
}

/// The Rust API's session on `device`, with the demo model, and the demo scene's motion.
fn rust_side(device: &str) -> (Session, HostTensor) {
    let file = WeightFile::from_bytes(DEMO_WEIGHTS, "demo").unwrap();
    let options = SessionOptions {
        device: device.into(),
        ..SessionOptions::default()
    };
    let session = Session::open(&file, &options).unwrap();
    let seqs = read_sequences(&built().scene, session.layout(), None, None).unwrap();
    let motion = seqs.into_iter().next().unwrap().motion;
    (session, motion)
}

fn assert_bits_equal(what: &str, got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let differ = got
        .iter()
        .zip(want)
        .filter(|(a, b)| a.to_bits() != b.to_bits())
        .count();
    assert_eq!(
        differ,
        0,
        "{what}: {differ} of {} values differ in their bits",
        got.len()
    );
}

/// The C example's logits on `device` equal `Session::segment_logits`'s to the bit.
fn c_example_matches(device: &str) {
    let b = built();
    let logits = b.dir.join(format!("c_logits_{device}.f32"));
    let out = run(Command::new(&b.c_example)
        .arg(&b.scene)
        .arg(device)
        .arg("--logits")
        .arg(&logits));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("segments") && stdout.contains(".."),
        "{stdout}"
    );
    let (session, motion) = rust_side(device);
    let want = session
        .segment_logits(&motion, None, Some(Windows::new(120, 30).unwrap()), 4)
        .unwrap();
    assert_bits_equal(
        &format!("C example on {device}"),
        &floats(&logits),
        want.data(),
    );
}

#[test]
fn c_example_equals_rust_on_the_cpu_executor() {
    if tools(TOOLS) {
        c_example_matches("cpu");
    }
}

#[test]
fn c_example_equals_rust_on_the_fallback_adapter() {
    if !tools(TOOLS) {
        return;
    }
    match mmgcn::backend::Executor::parse("fallback", None).and_then(|e| e.open()) {
        Ok(_) => c_example_matches("fallback"),
        Err(e) if std::env::var("CI").as_deref() != Ok("true") => eprintln!("skipped: {e}"),
        Err(e) => panic!("no fallback adapter under CI=true: {e}"),
    }
}

#[test]
fn cpp_example_streams_what_rust_streams() {
    if !tools(TOOLS) {
        return;
    }
    let b = built();
    let scores = b.dir.join("cpp_scores.f32");
    run(Command::new(&b.cpp_example)
        .arg(&b.scene)
        .arg("cpu")
        .args(["--chunk", "7", "--scores"])
        .arg(&scores));
    let (session, motion) = rust_side("cpu");
    let mut seg = session
        .segmenter(Windows::new(120, 30).unwrap(), None)
        .unwrap();
    let s = motion.shape();
    let (c, t, v) = (s[1], s[2], s[3]);
    let mut want = Vec::new();
    for start in (0..t).step_by(7) {
        let f = 7.min(t - start);
        let frames = HostTensor::from_fn([f, c, v], |i| {
            let (k, rest) = (i / (c * v), i % (c * v));
            let (ch, n) = (rest / v, rest % v);
            motion.data()[(ch * t + start + k) * v + n]
        });
        want.extend(seg.push(&frames, None).unwrap().finalized.scores);
    }
    want.extend(seg.finish().unwrap().scores);
    assert_eq!(want.len(), t * session.classes());
    assert_bits_equal("C++ example's scores", &floats(&scores), &want);
}

#[test]
fn error_paths_return_their_statuses() {
    if tools(TOOLS) {
        let b = built();
        run(Command::new(&b.error_paths).arg(&b.dir));
    }
}

/// Runs `program` under valgrind's memcheck, where any invalid access or definite or
/// indirect leak makes the exit status 99: its output and valgrind's report.
fn under_valgrind(what: &str, program: &Path, args: &[&OsStr]) -> (Output, String) {
    let log = built().dir.join(format!("valgrind_{what}.log"));
    let out = Command::new("valgrind")
        .args([
            "--error-exitcode=99",
            "--leak-check=full",
            "--show-leak-kinds=definite,indirect",
            "--errors-for-leak-kinds=definite,indirect",
        ])
        .arg(format!("--log-file={}", log.display()))
        .arg(program)
        .args(args)
        // Two threads: valgrind runs one at a time anyway.
        .env("RAYON_NUM_THREADS", "2")
        .output()
        .expect("valgrind starts");
    (out, std::fs::read_to_string(&log).unwrap_or_default())
}

fn valgrind_clean(what: &str, program: &Path, args: &[&OsStr]) {
    let (out, report) = under_valgrind(what, program, args);
    assert!(
        out.status.success(),
        "{what} under valgrind: {}\n{}\n{}\n{report}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        report.contains("ERROR SUMMARY: 0 errors"),
        "{what}: {report}"
    );
}

#[test]
fn examples_and_error_paths_run_clean_under_valgrind() {
    let mut needed = TOOLS.to_vec();
    needed.push("valgrind");
    if !tools(&needed) {
        return;
    }
    let b = built();
    let (scene, cpu) = (b.short_scene.as_os_str(), OsStr::new("cpu"));
    valgrind_clean("error_paths", &b.error_paths, &[b.dir.as_os_str()]);
    valgrind_clean("segment_scene", &b.c_example, &[scene, cpu]);
    valgrind_clean("stream_segment", &b.cpp_example, &[scene, cpu]);
    // A failing run frees what it made too: a missing scene file, a truncated checkpoint.
    let truncated = b.dir.join("truncated.safetensors");
    std::fs::write(&truncated, &DEMO_WEIGHTS[..DEMO_WEIGHTS.len() / 2]).unwrap();
    let missing = OsStr::new("/nonexistent/scene.json");
    let weights = [scene, cpu, OsStr::new("--weights"), truncated.as_os_str()];
    for (what, args) in [
        ("missing_scene", &[missing, cpu][..]),
        ("truncated_weights", &weights),
    ] {
        let (out, report) = under_valgrind(what, &b.c_example, args);
        // The example reports the failure (exit 1), and valgrind found nothing (not 99).
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{what}: {stderr}\n{report}");
        assert!(stderr.contains("error (bad input)"), "{what}: {stderr}");
        assert!(
            report.contains("ERROR SUMMARY: 0 errors"),
            "{what}: {report}"
        );
    }
}
