//! Autotuning: the candidates a measurement takes are only the right ones, in every kernel
//! family and storage precision; the tuning cache round-trips, and a stale (other driver,
//! other kernel sources), corrupt or foreign cache is ignored with one warning and never
//! makes an op wrong; `on-first-use` tunes a class once; `--device auto` measures the GPU
//! against the CPU executor once; `mmgcn tune` runs on lavapipe and on wgpu's GL backend.

#![cfg(feature = "gpu")]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use common::in_ci;
use mmgcn::ErrorStats;
use mmgcn::backend::tune::{self, Candidate, OpParams, Outcome, TuneOptions, TunedCall};
use mmgcn::backend::{BackendImpl, Gpu, Opened, Reference};
use mmgcn::device::tune_cache::{self, CacheRead};
use mmgcn::device::{
    AdapterChoice, ChoiceSource, Context, DeviceOptions, KernelChoice, LimitCeiling, Precision,
    TuneMode,
};
use mmgcn::ops::Activation;
use mmgcn::ops::conv::{Pointwise, Temporal};
use mmgcn::ops::volume::Conv3d;

/// A context of its own on the fallback adapter (lavapipe), its cache file `cache` (None:
/// none), so no test reads or writes the user's cache; None (skip) outside CI without one.
fn fresh(
    kernels: KernelChoice,
    precision: Precision,
    cache: Option<&Path>,
) -> Option<Arc<Context>> {
    let options = DeviceOptions {
        kernels,
        precision,
        limits: LimitCeiling::Adapter,
    };
    match Context::with_options(&AdapterChoice::Fallback, options) {
        Ok(ctx) => {
            assert!(ctx.tuned().set_cache_path(cache.map(Path::to_path_buf)));
            Some(Arc::new(ctx))
        }
        Err(e) if in_ci() => panic!("CI=true but no adapter for the tuning tests: {e}"),
        Err(e) => {
            eprintln!("skipping the tuning test: {e}");
            None
        }
    }
}

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mmgcn-tuning-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    let _ = std::fs::remove_file(&path);
    path
}

/// Calls off every tile edge: a pointwise conv whose columns keep vec4s aligned and one whose
/// do not, a padded 3 x 1 conv, a padded 3 x 3 x 3 conv3d.
fn calls() -> Vec<TunedCall> {
    let pw = OpParams::Pointwise(Pointwise {
        t_stride: 1,
        act: Activation::Relu,
    });
    let tc = OpParams::Temporal(Temporal {
        padding: 1,
        ..Default::default()
    });
    let c3 = OpParams::Conv3d(Conv3d {
        padding: [1; 3],
        ..Default::default()
    });
    vec![
        TunedCall::new(&[1, 24, 8, 13], &[37, 24], &[1, 37, 8, 13], pw, true),
        TunedCall::new(&[2, 20, 7, 13], &[70, 20], &[2, 70, 7, 13], pw, false),
        TunedCall::new(&[1, 16, 11, 5], &[24, 16, 3], &[1, 24, 11, 5], tc, false),
        TunedCall::new(
            &[1, 8, 3, 9, 10],
            &[12, 8, 3, 3, 3],
            &[1, 12, 3, 9, 10],
            c3,
            false,
        ),
        // Depthwise: no tile choices (the shared 4 x 4 kernel), whatever is forced.
        TunedCall::new(
            &[1, 24, 11, 5],
            &[24, 1, 3],
            &[1, 24, 11, 5],
            depthwise(),
            false,
        ),
    ]
}

fn depthwise() -> OpParams {
    OpParams::Temporal(Temporal {
        padding: 1,
        groups: 24,
        ..Default::default()
    })
}

/// A candidate its kernel cannot run right: tiled 16 x 16 invocations loading steps of 8 as
/// vec4s (half a vec4 each, so none is loaded). The blocked family's kernels are right at
/// every workgroup shape: it gets the shapes beyond the adapter's limits, which are dropped.
fn wrong_candidate(kernels: KernelChoice) -> Candidate {
    match kernels {
        KernelChoice::Blocked => Candidate::Blocked { wg: (4096, 4096) },
        _ => Candidate::Tiled {
            wg: 16,
            step: 8,
            vec4: true,
        },
    }
}

/// `call` on `b` (its choice for the call's class) against the reference.
fn check_op(b: &Gpu, call: &TunedCall) {
    let host = call.inputs(5);
    let want = call
        .run(&Reference, &call.upload(&Reference, &host).unwrap())
        .unwrap();
    let got = b
        .download(&call.run(b, &call.upload(b, &host).unwrap()).unwrap())
        .unwrap();
    let e = ErrorStats::between(got.data(), want.data());
    assert!(
        tune::check_bound(b.precision()).excess(&e).is_none(),
        "{}: {e:?}",
        call.class()
    );
}

/// Every candidate of every call where `every`; else the rule's and the first two others
/// (the f16 and coop-emulated arms: each candidate is a pipeline compiled per call, minutes
/// of lavapipe with its shader cache off, for kernels the f32 tiled arm already covers).
fn takes_only_right_candidates(kernels: KernelChoice, precision: Precision, every: bool) {
    let Some(ctx) = fresh(kernels, precision, None) else {
        return;
    };
    ctx.set_poison_outputs(true);
    let gpu = Gpu::new(Arc::clone(&ctx));
    let options = TuneOptions {
        warmup: 0,
        runs: 1,
        timer: None,
    };
    let wrong = wrong_candidate(kernels);
    for call in calls() {
        let depthwise = call.params == depthwise();
        assert_eq!(
            tune::tunable_on(&ctx, &call),
            !depthwise,
            "{}",
            call.class()
        );
        let mut list = tune::candidates_on(&ctx, &call);
        let default = tune::default_on(&ctx, &call);
        assert!(
            list.contains(&tune::default_on(&ctx, &call)),
            "{}",
            call.class()
        );
        if !every {
            let others = list.iter().copied().filter(|&c| c != default).take(2);
            list = std::iter::once(default).chain(others).collect();
        }
        list.insert(0, wrong);
        list.insert(0, Candidate::Blocked { wg: (0, 1) });
        let m = tune::measure_with(&gpu, &call, &list, options).unwrap();
        assert_eq!(
            m.trials.len(),
            list.len() - 1 - (kernels == KernelChoice::Blocked) as usize
        );
        if kernels == KernelChoice::Blocked {
            assert!(
                m.trials.iter().all(|t| t.candidate != wrong),
                "beyond the limits: dropped"
            );
            check_winner(&ctx, &gpu, &call, &m);
            continue;
        }
        let refused = m.trials.iter().find(|t| t.candidate == wrong).unwrap();
        // The wrong tile only reaches the kernels of the op's own family; conv3d's vec4
        // variant needs every channel range aligned, which this one is.
        let reaches = (call.vec4_aligned() || kernels == KernelChoice::Blocked) && !depthwise;
        if reaches {
            assert!(
                !matches!(refused.outcome, Outcome::Timed { .. }),
                "{}: the wrong candidate passed: {:?}",
                call.class(),
                refused.outcome
            );
        }
        assert!(!reaches || m.winner != Some(wrong), "{}", call.class());
        check_winner(&ctx, &gpu, &call, &m);
    }
}

/// Every timed candidate was right, the winner is one of them, and it becomes the context's
/// choice, which runs right.
fn check_winner(ctx: &Context, gpu: &Gpu, call: &TunedCall, m: &tune::Measured) {
    let winner = m.winner.expect("some candidate is right");
    for t in &m.trials {
        if let Outcome::Timed { seconds, rel } = t.outcome {
            assert!(seconds > 0.0 && rel < 1e-2, "{}: {t:?}", call.class());
        }
    }
    assert!(m.seconds_of(winner).is_some());
    tune::keep(ctx, m);
    assert_eq!(
        ctx.tuned().get(&call.class()).unwrap().candidate,
        winner.label()
    );
    check_op(gpu, call);
}

macro_rules! per_family {
    ($($name:ident: $kernels:expr, $precision:expr, $every:expr;)*) => {
        $(
            #[test]
            fn $name() {
                takes_only_right_candidates($kernels, $precision, $every);
            }
        )*
    };
}

per_family! {
    blocked_takes_only_right_candidates: KernelChoice::Blocked, Precision::F32, true;
    tiled_takes_only_right_candidates: KernelChoice::Tiled, Precision::F32, true;
    tiled_f16_takes_only_right_candidates: KernelChoice::Tiled, Precision::F16, false;
    coop_emulated_takes_only_right_candidates: KernelChoice::CoopEmulated, Precision::F32, false;
}

/// Measures the first call on a context writing `path`, returning its class.
fn tune_into(path: &Path, kernels: KernelChoice) -> Option<String> {
    let ctx = fresh(kernels, Precision::F32, Some(path))?;
    let gpu = Gpu::new(Arc::clone(&ctx));
    let call = &calls()[0];
    let options = TuneOptions {
        warmup: 0,
        runs: 1,
        timer: None,
    };
    tune::tune_and_keep(&gpu, call, options).unwrap();
    Some(call.class())
}

fn entries(path: &Path) -> Vec<tune_cache::CacheEntry> {
    match tune_cache::read(path) {
        CacheRead::Entries(e, 0) => e,
        other => panic!("{other:?}"),
    }
}

#[test]
fn the_cache_round_trips_into_a_new_context() {
    let path = temp("round.json");
    let Some(class) = tune_into(&path, KernelChoice::Tiled) else {
        return;
    };
    let written = entries(&path);
    assert_eq!(written.len(), 1);
    assert_eq!(written[0].key, class);
    assert_eq!(written[0].kernels, "tiled");
    let ctx = fresh(KernelChoice::Tiled, Precision::F32, Some(&path)).unwrap();
    let gpu = Gpu::new(Arc::clone(&ctx));
    let taken = ctx.tuned().get(&class).expect("the cached choice is taken");
    assert_eq!(taken.source, ChoiceSource::Cache);
    assert_eq!(taken.candidate, written[0].candidate);
    assert!(
        ctx.tuned().warnings().is_empty(),
        "{:?}",
        ctx.tuned().warnings()
    );
    check_op(&gpu, &calls()[0]);
    // Another family or precision on the same adapter is another slot: not taken, no warning.
    let other = fresh(KernelChoice::Blocked, Precision::F32, Some(&path)).unwrap();
    Gpu::new(Arc::clone(&other));
    assert!(other.tuned().all().is_empty() && other.tuned().warnings().is_empty());
    // Off reads nothing.
    let off = fresh(KernelChoice::Tiled, Precision::F32, Some(&path)).unwrap();
    off.tuned().set_mode(TuneMode::Off);
    Gpu::new(Arc::clone(&off));
    assert!(off.tuned().all().is_empty());
}

#[test]
fn stale_entries_are_ignored_with_one_warning() {
    let path = temp("stale.json");
    if tune_into(&path, KernelChoice::Tiled).is_none() {
        return;
    }
    let fresh_entry = entries(&path).remove(0);
    let stale = |edit: fn(&mut tune_cache::CacheEntry)| {
        let mut e = fresh_entry.clone();
        edit(&mut e);
        e
    };
    let mut kinds = vec![
        stale(|e| e.kernel_hash = "0123456789abcdef".into()),
        stale(|e| {
            e.driver_info.push_str(" (older)");
            e.key = "pointwise_conv c1 d1 n1".into();
        }),
        stale(|e| {
            e.candidate = "blocked 8x2".into();
            e.key = "pointwise_conv c2 d2 n2".into();
        }),
        // Another adapter's entry in a shared cache: skipped without a word.
        stale(|e| e.adapter = "Some Other GPU".into()),
    ];
    std::fs::remove_file(&path).unwrap();
    tune_cache::write_merged(&path, &kinds).unwrap();
    let ctx = fresh(KernelChoice::Tiled, Precision::F32, Some(&path)).unwrap();
    let gpu = Gpu::new(Arc::clone(&ctx));
    assert!(ctx.tuned().all().is_empty(), "{:?}", ctx.tuned().all());
    let warnings = ctx.tuned().warnings();
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    for says in [
        "1 measured on another driver version",
        "1 measured on other kernel sources",
        "1 malformed or naming no known choice",
    ] {
        assert!(warnings[0].contains(says), "{}", warnings[0]);
    }
    check_op(&gpu, &calls()[0]);
    kinds.clear();
}

#[test]
fn a_corrupt_or_foreign_cache_is_ignored_with_one_warning() {
    for (name, bytes, says) in [
        (
            "corrupt.json",
            &b"{\"format\": \"mmgcn-tune-cache 1\", \"entries\": [{\"ad"[..],
            "corrupt",
        ),
        ("binary.json", &b"\x89PNG\r\n\x1a\n\0\0"[..], "corrupt"),
        (
            "foreign.json",
            &br#"{"version": 3, "kernels": {"matmul": [64, 64]}}"#[..],
            "not a tuning cache",
        ),
        (
            "future.json",
            &br#"{"format": "mmgcn-tune-cache 2", "entries": []}"#[..],
            "another format",
        ),
    ] {
        let path = temp(name);
        std::fs::write(&path, bytes).unwrap();
        let Some(ctx) = fresh(KernelChoice::Tiled, Precision::F32, Some(&path)) else {
            return;
        };
        let gpu = Gpu::new(Arc::clone(&ctx));
        Gpu::new(Arc::clone(&ctx));
        let warnings = ctx.tuned().warnings();
        assert_eq!(warnings.len(), 1, "{name}: {warnings:?}");
        assert!(warnings[0].contains(says), "{name}: {}", warnings[0]);
        assert!(ctx.tuned().all().is_empty());
        check_op(&gpu, &calls()[1]);
        // Tuning over it replaces the file with a good one.
        let options = TuneOptions {
            warmup: 0,
            runs: 1,
            timer: None,
        };
        tune::tune_and_keep(&gpu, &calls()[1], options).unwrap();
        assert_eq!(entries(&path).len(), 1, "{name}");
    }
}

/// A cached choice its kernel cannot run on the call's shapes (a tile whose vec4 loads do
/// not divide) is not run: the rule's tile runs instead, and the op stays right.
#[test]
fn a_cached_choice_that_does_not_fit_never_runs() {
    let path = temp("unfit.json");
    let Some(class) = tune_into(&path, KernelChoice::Tiled) else {
        return;
    };
    let mut e = entries(&path).remove(0);
    e.candidate = "tiled 16/8 vec4".into();
    tune_cache::write_merged(&path, &[e]).unwrap();
    let ctx = fresh(KernelChoice::Tiled, Precision::F32, Some(&path)).unwrap();
    ctx.set_poison_outputs(true);
    let gpu = Gpu::new(Arc::clone(&ctx));
    assert_eq!(
        ctx.tuned().get(&class).unwrap().candidate,
        "tiled 16/8 vec4"
    );
    check_op(&gpu, &calls()[0]);
}

#[test]
fn on_first_use_tunes_a_class_once_and_keeps_it() {
    let path = temp("first-use.json");
    let Some(ctx) = fresh(KernelChoice::Blocked, Precision::F32, Some(&path)) else {
        return;
    };
    ctx.tuned().set_mode(TuneMode::OnFirstUse);
    let gpu = Gpu::new(Arc::clone(&ctx));
    let call = &calls()[2];
    check_op(&gpu, call);
    let chosen = ctx.tuned().get(&call.class()).expect("tuned on first use");
    assert_eq!(chosen.source, ChoiceSource::Measured);
    let written = entries(&path);
    assert_eq!(written.len(), 1);
    assert_eq!(written[0].candidate, chosen.candidate);
    check_op(&gpu, call);
    assert_eq!(entries(&path), written, "a class is tuned once");
    // `cached` (the default) never tunes by itself.
    let cached = fresh(
        KernelChoice::Blocked,
        Precision::F32,
        Some(&temp("cached.json")),
    )
    .unwrap();
    let gpu = Gpu::new(Arc::clone(&cached));
    check_op(&gpu, &calls()[3]);
    assert!(cached.tuned().all().is_empty());
}

/// `auto` times the loaded model on the GPU (lavapipe stands in for a hardware one here)
/// and on the CPU executor, says both figures, takes the faster, and reads it from the cache
/// after.
#[test]
fn auto_measures_the_gpu_against_the_cpu_once() {
    let path = temp("auto.json");
    let Some(ctx) = fresh(KernelChoice::Auto, Precision::F32, Some(&path)) else {
        return;
    };
    let gpu = Gpu::new(Arc::clone(&ctx));
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/demo_pgcn.safetensors");
    let file = mmgcn::io::safetensors::WeightFile::open(&weights).unwrap();
    let layout = mmgcn::layout::Layout::for_checkpoint(&file, None).unwrap();
    let open =
        |gpu: &Gpu| mmgcn::auto::choose_measured(gpu, (Some(1), None), (&file, &layout)).unwrap();
    let (opened, said) = open(&gpu);
    assert!(
        said.contains("GPU ") && said.contains("CPU executor ") && said.contains("measured now"),
        "{said}"
    );
    let cpu_won = matches!(opened, Opened::Cpu(_));
    assert_eq!(
        said.starts_with("the native CPU executor"),
        cpu_won,
        "{said}"
    );
    let entry = entries(&path)
        .into_iter()
        .find(|e| e.key == "auto pgcn")
        .expect("kept");
    assert_eq!(entry.candidate, if cpu_won { "cpu" } else { "gpu" });
    let (_, again) = open(&gpu);
    assert!(again.contains("from the tuning cache"), "{again}");
    let next = fresh(KernelChoice::Auto, Precision::F32, Some(&path)).unwrap();
    let (_, cached) = open(&Gpu::new(next));
    assert!(cached.contains("from the tuning cache"), "{cached}");
}

fn mmgcn_cli(cache: &Path, backend: Option<&str>) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_mmgcn"));
    c.env("MMGCN_TUNE_CACHE", cache)
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .env_remove("MMGCN_TUNE");
    if let Some(b) = backend {
        c.env("WGPU_BACKEND", b);
    }
    c
}

/// `mmgcn tune` on llvmpipe through wgpu's GL backend: it measures, writes the cache, and
/// `mmgcn info` then says which choices came from it, and ignores the cache once corrupt.
/// (On Vulkan, `tests/gpu_run.rs` runs `mmgcn tune` inside run.sh, and the tests above run
/// the same code in-process: a second CLI run would compile the same pipelines again.)
#[test]
fn tune_command_writes_what_info_reads_on_gl() {
    if fresh(KernelChoice::Auto, Precision::F32, None).is_none() {
        return;
    }
    for backend in [Some("gl")] {
        let cache = temp(&format!("cli-{}.json", backend.unwrap_or("vulkan")));
        let run = mmgcn_cli(&cache, backend)
            .args([
                "tune", "--device", "fallback", "--model", "pgcn", "--n", "1", "--t", "8",
            ])
            .args(["--runs", "1", "--no-compare"])
            .output()
            .unwrap();
        let (stdout, stderr) = (
            String::from_utf8_lossy(&run.stdout),
            String::from_utf8_lossy(&run.stderr),
        );
        if backend.is_some() && !run.status.success() && !in_ci() {
            eprintln!("skipping the GL backend tuning run (no GL adapter?): {stderr}");
            continue;
        }
        assert!(run.status.success(), "{backend:?}: {stdout}\n{stderr}");
        assert!(
            stdout.contains("wrote ") && stdout.contains("timer: "),
            "{stdout}"
        );
        if backend == Some("gl") {
            assert!(stdout.contains("(Gl, "), "{stdout}");
        }
        let written = entries(&cache);
        assert!(!written.is_empty());
        let info = mmgcn_cli(&cache, backend)
            .args(["info", "--device", "fallback"])
            .output()
            .unwrap();
        let said = String::from_utf8_lossy(&info.stdout);
        assert!(info.status.success(), "{said}");
        assert!(
            said.contains(&format!("{} choice(s)", written.len()))
                && said.contains("(from the cache"),
            "{said}"
        );
        // The same file cut in half: info still runs, on the rule's tiles, with one warning.
        let text = std::fs::read(&cache).unwrap();
        std::fs::write(&cache, &text[..text.len() / 2]).unwrap();
        let info = mmgcn_cli(&cache, backend)
            .args(["info", "--device", "fallback"])
            .output()
            .unwrap();
        let (said, warned) = (
            String::from_utf8_lossy(&info.stdout),
            String::from_utf8_lossy(&info.stderr),
        );
        assert!(info.status.success(), "{said}{warned}");
        assert!(said.contains(" 0 choice(s)"), "{said}");
        assert_eq!(
            warned.matches("warning: ignoring the tuning cache").count(),
            1,
            "{warned}"
        );
        assert!(warned.contains("corrupt"), "{warned}");
    }
}

#[test]
fn a_bad_tuning_mode_is_refused_naming_the_variable() {
    let cache = temp("mode.json");
    let run = mmgcn_cli(&cache, None)
        .env("MMGCN_TUNE", "always")
        .args(["info", "--device", "fallback"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("MMGCN_TUNE") && stderr.contains("always"),
        "{stderr}"
    );
}

/// A context's choice decides the kernel its op runs: the rule takes the vec4 variant for
/// an aligned pointwise conv, a choice of the plain kernel makes it run that one.
#[test]
fn a_choice_decides_the_kernel_that_runs() {
    let Some(ctx) = fresh(KernelChoice::Tiled, Precision::F32, None) else {
        return;
    };
    let gpu = Gpu::new(Arc::clone(&ctx));
    let call = &calls()[0];
    let ran = |gpu: &Gpu| {
        ctx.set_profiling(true).unwrap();
        check_op(gpu, call);
        let names: Vec<&str> = ctx.profile().iter().map(|(n, _)| *n).collect();
        ctx.set_profiling(false).unwrap();
        names
    };
    assert!(
        ran(&gpu).contains(&"tiled/pointwise_conv_vec4"),
        "{:?}",
        ran(&gpu)
    );
    ctx.tuned().insert(
        call.class(),
        mmgcn::device::TunedChoice {
            candidate: "tiled 8/16".into(),
            source: ChoiceSource::Measured,
            seconds: 1.0,
            default_seconds: 1.0,
        },
    );
    let names = ran(&gpu);
    assert!(
        names.contains(&"tiled/pointwise_conv") && !names.contains(&"tiled/pointwise_conv_vec4"),
        "{names:?}"
    );
}
