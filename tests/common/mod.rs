//! Shared by the integration tests: the test adapter, seeded inputs, comparisons, fixtures.
#![allow(dead_code)]

pub mod cli;
pub mod fixtures;

use std::sync::{Arc, OnceLock};

use mmgcn::HostTensor;
use mmgcn::backend::{Cpu, Gpu};
use mmgcn::device::{AdapterChoice, Context, KernelChoice};
use mmgcn_reference::ErrorStats;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// True under CI, where a missing adapter or fixture must fail rather than skip.
pub fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v == "true" || v == "1")
}

/// The adapter the GPU tests run on: `MMGCN_ADAPTER` if set (auto, gpu, fallback or a name),
/// else the CPU fallback adapter (lavapipe in CI). `None` means skip: no adapter outside CI.
/// Outputs are poisoned with NaN so that a skipped element cannot pass.
pub fn gpu() -> Option<Gpu> {
    static CTX: OnceLock<Result<Arc<Context>, String>> = OnceLock::new();
    test_gpu(&CTX, KernelChoice::Auto)
}

/// The test adapter of [`gpu`] with the GPU kernel family forced (`kernels/gpu/`), so that
/// family passes the whole suite on lavapipe too.
pub fn gpu_family() -> Option<Gpu> {
    static CTX: OnceLock<Result<Arc<Context>, String>> = OnceLock::new();
    test_gpu(&CTX, KernelChoice::Gpu)
}

fn test_gpu(
    cell: &'static OnceLock<Result<Arc<Context>, String>>,
    kernels: KernelChoice,
) -> Option<Gpu> {
    let ctx = cell.get_or_init(|| {
        let choice = AdapterChoice::from_env().unwrap_or(AdapterChoice::Fallback);
        Context::with_kernels(&choice, kernels)
            .map(Arc::new)
            .map_err(|e| e.to_string())
    });
    match ctx {
        Ok(ctx) => {
            ctx.set_poison_outputs(true);
            Some(Gpu::new(Arc::clone(ctx)))
        }
        Err(e) if in_ci() => panic!("CI=true but no adapter for the GPU tests: {e}"),
        Err(e) => {
            eprintln!("skipping GPU test: {e}");
            None
        }
    }
}

/// The native CPU executor the tests run on, outputs poisoned with NaN as on the GPU.
/// (`Option` so that every executor is taken the same way.)
pub fn cpu() -> Option<Cpu> {
    static CPU: OnceLock<Cpu> = OnceLock::new();
    let cpu = CPU.get_or_init(|| {
        let c = Cpu::new();
        c.set_poison_outputs(true);
        c
    });
    Some(cpu.clone())
}

/// The native CPU executor with its hand-written SIMD kernels off (`CpuKernels::Portable`):
/// the GEMM-and-loops path that CPUs without AVX-512 run, checked on every machine.
pub fn cpu_portable() -> Option<Cpu> {
    cpu().map(|c| c.with_kernels(mmgcn::backend::CpuKernels::Portable))
}

/// Instantiates test functions `fn name<B: Backend>(b: &B)` once per executor under test, as
/// `gpu::name` (the test adapter with its own kernel family: `cpu` on lavapipe; skipped
/// outside CI when there is none), `gpu_family::name` (the same adapter running the GPU kernel
/// family), `cpu::name` (the
/// native CPU executor) and `cpu_portable::name` (the same without its SIMD kernels), each
/// checked against the reference inside. `reference;` first adds
/// `reference::name` too, for tests whose ground truth is not the reference itself (golden
/// fixtures). A new executor is one more arm here, not a new suite.
#[macro_export]
macro_rules! per_executor {
    (reference; $($name:ident),* $(,)?) => {
        mod reference {
            $( #[test] fn $name() { super::$name(&mmgcn::backend::Reference) } )*
        }
        $crate::per_executor!($($name),*);
    };
    ($($name:ident),* $(,)?) => {
        mod gpu {
            $( #[test] fn $name() { if let Some(b) = $crate::common::gpu() { super::$name(&b) } } )*
        }
        mod gpu_family {
            $( #[test] fn $name() { if let Some(b) = $crate::common::gpu_family() { super::$name(&b) } } )*
        }
        mod cpu {
            $( #[test] fn $name() { if let Some(b) = $crate::common::cpu() { super::$name(&b) } } )*
        }
        mod cpu_portable {
            $( #[test] fn $name() { if let Some(b) = $crate::common::cpu_portable() { super::$name(&b) } } )*
        }
    };
}

/// Every `.wgsl` file of `kernels/` and its family folders (`kernels/gpu/`), sorted.
pub fn kernel_files() -> Vec<std::path::PathBuf> {
    let mut files = Vec::new();
    let mut dirs = vec![std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("kernels")];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).expect("kernels/ exists") {
            let p = entry.unwrap().path();
            if p.is_dir() {
                dirs.push(p);
            } else if p.extension().is_some_and(|e| e == "wgsl") {
                files.push(p);
            }
        }
    }
    files.sort();
    files
}

/// A kernel file's path under `kernels/`, e.g. `gpu/pointwise_conv.wgsl`.
pub fn kernel_name(path: &std::path::Path) -> String {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("kernels");
    path.strip_prefix(&root)
        .unwrap_or(path)
        .to_string_lossy()
        .replace('\\', "/")
}

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// Uniform in [-scale, scale).
pub fn random(rng: &mut ChaCha8Rng, shape: &[usize], scale: f32) -> HostTensor {
    HostTensor::from_fn(shape.to_vec(), |_| rng.random_range(-scale..scale))
}

/// Fails with both error measures unless max-abs <= abs_tol and relative <= rel_tol.
pub fn assert_close(
    what: &str,
    got: &HostTensor,
    want: &HostTensor,
    abs_tol: f64,
    rel_tol: f64,
) -> ErrorStats {
    assert_eq!(got.shape(), want.shape(), "{what}: shapes");
    let e = ErrorStats::between(got.data(), want.data());
    eprintln!("{what}: {e}");
    assert!(
        e.max_abs <= abs_tol && e.rel <= rel_tol,
        "{what}: {e} exceeds max abs {abs_tol:e} / rel {rel_tol:e}"
    );
    e
}
