//! The whole-model runtime around the models: `Model::load` / `run`, the plan's memory (no
//! allocation after the first forward at a shape), the debug mode, bad input, `mmgcn forward`.

mod common;

use std::collections::BTreeMap;
use std::process::Command;
use std::sync::Arc;

use common::fixtures::{RATIO, tiny};
use common::{gpu, in_ci, random, rng};
use mmgcn::backend::{Backend, Gpu, Reference};
use mmgcn::device::{AdapterChoice, Context};
use mmgcn::io::safetensors::{WeightFile, save_f32};
use mmgcn::model::debug::{Tolerance, compare_backends, compare_models};
use mmgcn::model::{Model, ModelKind};
use mmgcn::{ErrorStats, HostTensor};

const PGCN: &str = "pgcn_tiny_T26";
const TFGCN: &str = "tfgcn_tiny_T23";

/// A context of its own: the shared test context's counters move with other tests.
fn own_gpu() -> Option<Gpu> {
    match Context::new(&AdapterChoice::from_env().unwrap_or(AdapterChoice::Fallback)) {
        Ok(ctx) => Some(Gpu::new(Arc::new(ctx))),
        Err(e) if in_ci() => panic!("CI=true but no adapter: {e}"),
        Err(_) => None,
    }
}

fn motion(seed: u64, n: usize, t: usize) -> HostTensor {
    random(&mut rng(seed), &[n, 3, t, 26, 1], 1.0)
}

/// An executor of its own for the allocation count: the shared ones' counters move with
/// other tests.
fn later_forwards_at_a_shape_allocate_nothing<B: Backend>(_: &B, own: B) {
    let g = &own;
    let f = tiny(TFGCN);
    let model = Model::load(&f.weights, g, None, None).unwrap();
    let allocations = || g.buffer_stats().expect("a pooling executor").allocations;
    let loaded = allocations();
    let (a, b) = (motion(1, 2, 23), motion(2, 1, 41));
    let first = model.run(g, &a, None).unwrap();
    let after_first = allocations();
    assert!(after_first > loaded, "the first forward plans its buffers");
    for _ in 0..2 {
        let again = model.run(g, &a, None).unwrap();
        assert_eq!(again.data(), first.data(), "same input, same logits");
    }
    assert_eq!(allocations(), after_first, "repeat forwards at (2, 23)");
    // Another shape may need more, and going back to the first needs none.
    model.run(g, &b, None).unwrap();
    let after_b = allocations();
    model.run(g, &b, None).unwrap();
    model.run(g, &a, None).unwrap();
    assert_eq!(allocations(), after_b, "forwards at shapes seen before");
    eprintln!("{}: {:?}", g.describe(), g.buffer_stats());
}

#[test]
fn later_forwards_at_a_shape_allocate_nothing_on_the_gpu() {
    if let (Some(shared), Some(own)) = (gpu(), own_gpu()) {
        later_forwards_at_a_shape_allocate_nothing(&shared, own);
    }
}

#[test]
fn later_forwards_at_a_shape_allocate_nothing_on_the_cpu() {
    later_forwards_at_a_shape_allocate_nothing(
        &mmgcn::backend::Cpu::new(),
        mmgcn::backend::Cpu::new(),
    );
}

/// Any N and T, not just the fixtures': the adapter against the reference on random windows.
fn any_batch_and_length_matches_the_reference<B: Backend>(g: &B) {
    for (case, n, t) in [(PGCN, 3, 31), (TFGCN, 1, 17), (TFGCN, 2, 50)] {
        let f = tiny(case);
        let on_gpu = Model::load(&f.weights, g, None, None).unwrap();
        let on_cpu = Model::load(&f.weights, &Reference, None, None).unwrap();
        let x = motion(n as u64 * 100 + t as u64, n, t);
        let (got, want) = (
            on_gpu.run(g, &x, None).unwrap(),
            on_cpu.run(&Reference, &x, None).unwrap(),
        );
        assert_eq!(got.shape(), &[n, 14, t]);
        let e = ErrorStats::between(got.data(), want.data());
        eprintln!("{case} N {n} T {t}: {e}");
        // f32 through ~40 layers against f64 accumulation: 1e-4 of the logits' range (the
        // golden tests bound the same path at 4x PyTorch's own f32 error); on an executor
        // that stores f16, the whole-model f16 bound for random weights.
        let rel = if common::f16_tolerance() {
            common::F16_MODEL_REL
        } else {
            1e-4
        };
        assert!(
            e.non_finite == 0 && e.max_abs <= rel * e.ref_max_abs.max(1.0),
            "{case} N {n} T {t}: {e}"
        );
    }
}

fn debug_mode_agrees_on_a_good_model<B: Backend>(g: &B) {
    let f = tiny(PGCN);
    let cmp = compare_backends(
        &f.weights,
        None,
        (f.tensor("motion"), None),
        g,
        &Reference,
        Tolerance::for_precision(g.precision()),
    )
    .unwrap();
    eprintln!("{cmp}");
    assert!(cmp.layers.len() > 10, "every tapped layer is compared");
    assert_eq!(cmp.layers.last().unwrap().name, "logits");
    assert!(cmp.first_beyond().is_none(), "{cmp}");
}

/// A copy of `file` with `name` scaled by `factor`.
fn perturbed(file: &WeightFile, name: &str, factor: f32, path: &std::path::Path) -> WeightFile {
    let mut tensors: Vec<(String, HostTensor)> = file
        .names()
        .map(|n| (n.to_string(), file.tensor(n).unwrap()))
        .collect();
    let (_, t) = tensors.iter_mut().find(|(n, _)| n == name).unwrap();
    t.data_mut().iter_mut().for_each(|x| *x *= factor);
    let refs: Vec<(&str, &HostTensor)> = tensors.iter().map(|(n, t)| (n.as_str(), t)).collect();
    save_f32(path, &refs, &BTreeMap::new()).unwrap();
    WeightFile::open(path).unwrap()
}

#[test]
fn debug_mode_names_the_first_layer_that_differs() {
    let Some(g) = gpu() else { return };
    let f = tiny(PGCN);
    let dir = std::env::temp_dir().join(format!("mmgcn-debug-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // A 10% change of unit 5's temporal conv: units 1-4 agree, unit 5 on does not.
    let broken = perturbed(
        &f.weights,
        "l5.tcn1.conv.weight",
        1.1,
        &dir.join("l5.safetensors"),
    );
    let a = Model::load(&f.weights, &g, None, None).unwrap();
    let b = Model::load(&broken, &Reference, None, None).unwrap();
    let cmp = compare_models(
        (&a, &g),
        (&b, &Reference),
        (f.tensor("motion"), None),
        Tolerance::default(),
    )
    .unwrap();
    eprintln!("{cmp}");
    let first = cmp.first_beyond().expect("the change is found");
    // Unit 5's graph conv (before the changed temporal conv) still agrees.
    assert_eq!(first.name, "l5", "{cmp}");
    assert!(
        cmp.layers.iter().any(|l| l.name == "l5.gcn1" && l.within),
        "{cmp}"
    );
    let at = cmp.layers.iter().position(|l| l.name == "l5").unwrap();
    assert!(cmp.layers[..at].iter().all(|l| l.within), "{cmp}");
    assert!(!cmp.layers.last().unwrap().within, "the logits differ too");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_input_and_the_wrong_model_are_refused() {
    let f = tiny(TFGCN);
    let model = Model::load(&f.weights, &Reference, None, None).unwrap();
    assert_eq!(model.kind(), ModelKind::Tfgcn);
    let err = |x: &HostTensor| model.run(&Reference, x, None).unwrap_err().to_string();
    let m = err(&random(&mut rng(5), &[1, 3, 10, 25, 1], 1.0));
    assert!(m.contains("25 nodes"), "{m}");
    let m = err(&random(&mut rng(5), &[3, 10, 26, 1], 1.0));
    assert!(m.contains("rank 4") || m.contains("channels"), "{m}");
    let m = err(&HostTensor::zeros([1, 3, 0, 26, 1]));
    assert!(m.contains("T = 0"), "{m}");
    let mut x = motion(6, 1, 12);
    x.data_mut()[(3 * 26) + 20] = f32::INFINITY; // x coordinate, frame 3, node 20
    let m = err(&x);
    assert!(m.contains("frame 3, node 20") && m.contains("inf"), "{m}");

    let e = Model::load(&f.weights, &Reference, None, Some(ModelKind::Pgcn)).unwrap_err();
    let m = e.to_string();
    assert!(m.contains("TFGCN") && m.contains("PGCN"), "{m}");
    // Images for a motion-only model, and none for MMGCN.
    let image = HostTensor::from_fn([1, 3, 1, 8, 8], |i| (i % 5) as f32 / 5.0);
    let m = model
        .run(&Reference, &motion(7, 1, 12), Some(&image))
        .unwrap_err()
        .to_string();
    assert!(m.contains("TFGCN takes motion only"), "{m}");
    let mm = tiny("mmgcn_tiny_T27");
    let mmgcn = Model::load(&mm.weights, &Reference, None, None).unwrap();
    assert!(mmgcn.takes_images());
    let m = mmgcn
        .run(&Reference, &motion(8, 1, 40), None)
        .unwrap_err()
        .to_string();
    assert!(m.contains("MMGCN needs camera frames"), "{m}");
    // More frames than T: the refinement's upsampling from Ti to T has no meaning.
    let too_many = HostTensor::from_fn([1, 3, 41, 96, 128], |i| (i % 7) as f32 / 7.0);
    let m = mmgcn
        .run(&Reference, &motion(8, 1, 40), Some(&too_many))
        .unwrap_err()
        .to_string();
    assert!(
        m.contains("41 sampled frames") && m.contains("T = 40"),
        "{m}"
    );
    let two_windows = HostTensor::from_fn([2, 3, 2, 96, 128], |i| (i % 7) as f32 / 7.0);
    let m = mmgcn
        .run(&Reference, &motion(8, 1, 40), Some(&two_windows))
        .unwrap_err()
        .to_string();
    assert!(m.contains("2 windows of frames for 1"), "{m}");
}

fn mmgcn_cli() -> Command {
    Command::new(env!("CARGO_BIN_EXE_mmgcn"))
}

fn fixture_path(case: &str, what: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/tiny")
        .join(format!("{case}.{what}.safetensors"))
}

/// wgpu's GL backend runs compute on llvmpipe here (Mesa's EGL): one model through the CLI
/// with `WGPU_BACKEND=gl` (wgpu reads it when the instance is made, so a child process gets
/// it), in each kernel family, its logits within the golden fixture's bound.
#[test]
fn tfgcn_runs_on_wgpus_gl_backend_in_both_kernel_families() {
    if gpu().is_none() {
        return;
    }
    let dir = std::env::temp_dir().join(format!("mmgcn-forward-gl-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = tiny(TFGCN);
    for kernels in ["blocked", "tiled"] {
        let out = dir.join(format!("logits-{kernels}.safetensors"));
        let run = mmgcn_cli()
            .args(["forward", "--device", "fallback", "--kernels", kernels])
            .arg("--weights")
            .arg(fixture_path(TFGCN, "weights"))
            .arg("--input")
            .arg(fixture_path(TFGCN, "io"))
            .arg("--output")
            .arg(&out)
            .env("WGPU_BACKEND", "gl")
            .env("XDG_RUNTIME_DIR", std::env::temp_dir())
            .output()
            .unwrap();
        let (stdout, stderr) = (
            String::from_utf8_lossy(&run.stdout),
            String::from_utf8_lossy(&run.stderr),
        );
        if !run.status.success() && !in_ci() {
            eprintln!("skipping the GL backend test (no GL adapter?): {stderr}");
            return;
        }
        assert!(run.status.success(), "{kernels}: {stdout}\n{stderr}");
        assert!(
            stdout.contains("(Gl, ") && stdout.contains(&format!("kernels: {kernels}")),
            "{stdout}"
        );
        let written = WeightFile::open(&out).unwrap();
        let logits = &written.tensor("logits").expect("logits written");
        f.check(&format!("wgpu GL, {kernels} kernels"), "logits", logits);
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn forward_command_writes_golden_logits() {
    let dir = std::env::temp_dir().join(format!("mmgcn-forward-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = tiny(PGCN);
    let out = dir.join("logits.safetensors");
    for device in ["reference", "cpu", "fallback"] {
        if device == "fallback" && gpu().is_none() {
            continue;
        }
        let run = mmgcn_cli()
            .args(["forward", "--device", device, "--repeat", "2", "--weights"])
            .arg(fixture_path(PGCN, "weights"))
            .arg("--input")
            .arg(fixture_path(PGCN, "io"))
            .arg("--output")
            .arg(&out)
            .env("XDG_RUNTIME_DIR", std::env::temp_dir())
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&run.stdout);
        assert!(
            run.status.success(),
            "{device}: {stdout}\n{}",
            String::from_utf8_lossy(&run.stderr)
        );
        assert!(
            stdout.contains("first forward") && stdout.contains("PGCN"),
            "{stdout}"
        );
        // Both pooling executors say what they hold and that later forwards allocate nothing.
        if device != "reference" {
            assert!(
                stdout.contains("memory: weights") && stdout.contains("after it: 0"),
                "{stdout}"
            );
        }
        let written = WeightFile::open(&out).unwrap();
        let logits = &written.tensor("logits").unwrap();
        let ratio = f.check(device, "logits", logits);
        assert!(ratio <= RATIO);
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn forward_command_errors_name_the_problem() {
    let dir = std::env::temp_dir().join(format!("mmgcn-forward-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let no_motion = dir.join("no_motion.safetensors");
    let x = HostTensor::from_fn([2, 3], |i| i as f32);
    save_f32(&no_motion, &[("pose", &x)], &BTreeMap::new()).unwrap();
    let run = |args: &[&std::ffi::OsStr]| {
        let o = mmgcn_cli()
            .arg("forward")
            .args(["--device", "cpu"])
            .args(args)
            .output()
            .unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).to_string(),
        )
    };
    let w = fixture_path(TFGCN, "weights");
    let io = fixture_path(TFGCN, "io");
    // Each refused run asks for an output: none may be written.
    let out = dir.join("out.safetensors");
    let (code, err) = run(&[
        "--weights".as_ref(),
        w.as_os_str(),
        "--input".as_ref(),
        no_motion.as_os_str(),
        "--output".as_ref(),
        out.as_os_str(),
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("no `motion`") && err.contains("no_motion"),
        "{err}"
    );
    let (code, err) = run(&[
        "--weights".as_ref(),
        w.as_os_str(),
        "--input".as_ref(),
        io.as_os_str(),
        "--model".as_ref(),
        "pgcn".as_ref(),
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("TFGCN") && err.contains("PGCN"), "{err}");
    let missing = dir.join("absent.safetensors");
    let (code, err) = run(&[
        "--weights".as_ref(),
        missing.as_os_str(),
        "--input".as_ref(),
        io.as_os_str(),
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("absent.safetensors"), "{err}");
    assert!(!out.exists(), "a refused run wrote {}", out.display());
    std::fs::remove_dir_all(&dir).ok();
}

/// Windows of frames that do not fit one storage binding together go through the image
/// encoder in groups; the logits do not change.
#[test]
fn mmgcn_windows_are_grouped_to_fit_the_binding_limit() {
    let Some(g) = own_gpu() else { return };
    let f = tiny("mmgcn_tiny_T27");
    let model = Model::load(&f.weights, &g, None, None).unwrap();
    let (motion, image) = (f.tensor("motion"), f.tensor("image"));
    let whole = model.run(&g, motion, Some(image)).unwrap();
    let mmgcn::model::any::Net::Mmgcn(m) = model.net() else {
        panic!("an MMGCN checkpoint")
    };
    let s = image.shape();
    let (peak, at, _) = m.image.peak([s[2], s[3], s[4]]).unwrap();
    // Room for one window's largest tensor (and the largest weight), not two: N = 2 goes
    // through one at a time.
    let largest_weight = f
        .weights
        .names()
        .map(|n| f.weights.info(n).unwrap().numel())
        .max()
        .unwrap();
    let cap = (peak.max(largest_weight) as u64 + 16) * 4;
    assert!(cap < 2 * peak as u64 * 4, "the case must force a split");
    g.context().cap_binding_size(cap);
    let split = model.run(&g, motion, Some(image)).unwrap();
    assert_eq!(split.data(), whole.data(), "split at {at}");
    f.check("split", "logits", &split);
    // The device-level forward refuses both windows together, naming the stage.
    // (Here the frames are the largest tensor, so the upload itself is refused.)
    let e = g.upload(image).unwrap_err().to_string();
    assert!(e.contains("storage binding"), "{e}");
    // Not even one window fits: a clear error naming the stage.
    g.context().cap_binding_size(peak as u64 * 2);
    let e = model.run(&g, motion, Some(image)).unwrap_err().to_string();
    assert!(
        e.contains(&at) && e.contains("storage-binding limit"),
        "{e}"
    );
    // Motion-only models split the same way, on whatever tensor is too large.
    let g2 = own_gpu().unwrap();
    let f2 = tiny(TFGCN);
    let model2 = Model::load(&f2.weights, &g2, None, None).unwrap();
    let one = self::motion(30, 1, 23);
    model2.run(&g2, &one, None).unwrap();
    let largest_for_one = g2.context().stats().pool.largest_bytes;
    let four = self::motion(31, 4, 23);
    let whole = model2.run(&g2, &four, None).unwrap();
    assert!(g2.context().stats().pool.largest_bytes > largest_for_one * 2);
    g2.context().cap_binding_size(largest_for_one);
    let split = model2.run(&g2, &four, None).unwrap();
    assert_eq!(split.data(), whole.data(), "TFGCN in groups");
}

/// MMGCN from the command line with its camera frames as image files.
#[test]
fn forward_command_takes_mmgcn_frames_from_files() {
    let dir = std::env::temp_dir().join(format!("mmgcn-forward-frames-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = tiny("mmgcn_tiny_T27");
    // One window (T = 27 samples frame 15 only) and one 96x128 frame.
    let m = f.tensor("motion");
    let per = m.numel() / m.shape()[0];
    let one = HostTensor::new([1, 3, 27, 26, 1], m.data()[..per].to_vec());
    let input = dir.join("motion.safetensors");
    save_f32(&input, &[("motion", &one)], &BTreeMap::new()).unwrap();
    let frame = dir.join("frame15.png");
    image::RgbImage::from_fn(128, 96, |x, y| {
        image::Rgb([(x * 2) as u8, (y * 2) as u8, 90])
    })
    .save(&frame)
    .unwrap();
    let out = dir.join("logits.safetensors");
    let run = |frames: &[&std::path::Path]| {
        mmgcn_cli()
            .args(["forward", "--device", "cpu", "--weights"])
            .arg(fixture_path("mmgcn_tiny_T27", "weights"))
            .arg("--input")
            .arg(&input)
            .arg("--output")
            .arg(&out)
            .arg("--frames")
            .args(frames)
            .output()
            .unwrap()
    };
    let ok = run(&[&frame]);
    let stdout = String::from_utf8_lossy(&ok.stdout);
    assert!(
        ok.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    assert!(stdout.contains("image (1 frames of 96x128)"), "{stdout}");
    let logits = WeightFile::open(&out).unwrap();
    assert_eq!(logits.tensor("logits").unwrap().shape(), &[1, 14, 27]);
    let bad = run(&[&frame, &frame]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2), "{err}");
    assert!(
        err.contains("2 camera frames") && err.contains("gives 1"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

per_executor!(
    any_batch_and_length_matches_the_reference,
    debug_mode_agrees_on_a_good_model
);

/// `--device auto` without a hardware GPU is the native CPU executor, and says so; with one,
/// it is that adapter. `--device reference` is the reference, `--threads` sets the count.
#[test]
fn auto_picks_the_cpu_executor_without_a_gpu() {
    use mmgcn::device::{AdapterChoice, Context};
    let hardware = AdapterChoice::Hardware
        .pick(&Context::list_adapters())
        .is_ok();
    let run = |args: &[&str]| {
        let out = mmgcn_cli()
            .args(args)
            .env("XDG_RUNTIME_DIR", std::env::temp_dir())
            .env_remove("MMGCN_ADAPTER")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let auto = run(&["info"]);
    let chosen = auto
        .lines()
        .find(|l| l.starts_with("chosen:"))
        .unwrap()
        .to_string();
    assert_eq!(
        chosen.contains("auto: no hardware GPU, so the native CPU executor"),
        !hardware,
        "{auto}"
    );
    let cpu = run(&["info", "--device", "cpu", "--threads", "3"]);
    assert!(
        cpu.contains("native CPU executor, 3 threads (the `cpu` device)"),
        "{cpu}"
    );
    let reference = run(&["info", "--device", "reference"]);
    assert!(reference.contains("CPU reference executor"), "{reference}");
}
