//! Shared by the integration tests: the test adapter, seeded inputs, comparisons, fixtures.
#![allow(dead_code)]

pub mod bvh;
#[cfg(all(feature = "gpu", feature = "cli"))]
pub mod cli;
pub mod fixtures;

#[cfg(feature = "gpu")]
use std::sync::Arc;
use std::sync::OnceLock;

use mmgcn::HostTensor;
use mmgcn::backend::Cpu;
#[cfg(feature = "gpu")]
use mmgcn::backend::Gpu;
use mmgcn::device::Precision;
#[cfg(feature = "gpu")]
use mmgcn::device::{AdapterChoice, Context, DeviceOptions, KernelChoice, LimitCeiling};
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
#[cfg(feature = "gpu")]
pub fn gpu() -> Option<Gpu> {
    static CTX: OnceLock<Result<Arc<Context>, String>> = OnceLock::new();
    test_gpu(&CTX, KernelChoice::Auto, Precision::F32)
}

/// The test adapter of [`gpu`] with the tiled kernel family forced (`kernels/tiled/`), so that
/// family passes the whole suite on lavapipe too; its device is opened at limits no higher
/// than an NVIDIA H100's ([`LimitCeiling::H100`]), so that the family the first real GPU runs
/// fits that GPU's workgroup memory and sizes as well as the adapter's.
#[cfg(feature = "gpu")]
pub fn gpu_tiled() -> Option<Gpu> {
    static CTX: OnceLock<Result<Arc<Context>, String>> = OnceLock::new();
    test_gpu(&CTX, KernelChoice::Tiled, Precision::F32)
}

/// The test adapter storing f16 (`--precision f16`), with the tiled kernel family (what a
/// hardware GPU runs f16 with), at limits no higher than an H100's as [`gpu_tiled`]. Comparisons on this thread take the f16 bound
/// ([`F16_REL`]), not the f32 one.
#[cfg(feature = "gpu")]
pub fn gpu_f16() -> Option<Gpu> {
    static CTX: OnceLock<Result<Arc<Context>, String>> = OnceLock::new();
    F16_TOLERANCE.with(|t| t.set(true));
    test_gpu(&CTX, KernelChoice::Tiled, Precision::F16)
}

/// The test adapter storing f16 with the blocked kernel family (lavapipe's register-blocked
/// convs), for the tests of that family's own kernels in f16; f16 bounds, as [`gpu_f16`].
#[cfg(feature = "gpu")]
pub fn gpu_blocked_f16() -> Option<Gpu> {
    static CTX: OnceLock<Result<Arc<Context>, String>> = OnceLock::new();
    F16_TOLERANCE.with(|t| t.set(true));
    test_gpu(&CTX, KernelChoice::Blocked, Precision::F16)
}

/// The test adapter running the coop family's emulated twins (`--kernels coop-emulated`: the
/// real family's tiling, indexing and staging, its cooperative operations emulated), storing
/// f32, at an H100's limits as [`gpu_tiled`]. Its f16 halves carry about 22 bits of each
/// operand, so it is held to the f32 bounds.
#[cfg(feature = "gpu")]
pub fn gpu_coop() -> Option<Gpu> {
    static CTX: OnceLock<Result<Arc<Context>, String>> = OnceLock::new();
    test_gpu(&CTX, KernelChoice::CoopEmulated, Precision::F32)
}

/// [`gpu_coop`] storing f16, under the f16 bounds as [`gpu_f16`].
#[cfg(feature = "gpu")]
pub fn gpu_coop_f16() -> Option<Gpu> {
    static CTX: OnceLock<Result<Arc<Context>, String>> = OnceLock::new();
    F16_TOLERANCE.with(|t| t.set(true));
    test_gpu(&CTX, KernelChoice::CoopEmulated, Precision::F16)
}

/// The relative error (to the largest |reference|) an op may have when it stores f16 and
/// computes in f32. On this executor [`random`] draws values f16 holds exactly, so the
/// reference sees the very inputs the kernel reads, and what is left is the rounding of what
/// the op stores: at most 2^-11 = 4.9e-4 of the largest output per store, and a reduction
/// split over dispatches (the loop budget, conv3d's channel chunks) stores a partial sum per
/// dispatch. 2e-3 is four such roundings.
pub const F16_REL: f64 = 2e-3;

/// What a whole random-weight model may be off by when it stores f16 (relative to its logits'
/// scale). Random weights amplify rounding far more than trained ones (the trained demo
/// model is held to 1e-2 and shows 1.5e-3); PyTorch's own float16 forward of the TFGCN
/// golden fixture is off by 3.1e-2, and this path by 3.4e-2 there.
pub const F16_MODEL_REL: f64 = mmgcn::parity::LOGITS_REL_F16;

thread_local! {
    /// Set on a test's thread by [`gpu_f16`]: [`assert_close`] then takes the f16 bound.
    static F16_TOLERANCE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// True on a thread whose test runs the f16 executor.
pub fn f16_tolerance() -> bool {
    F16_TOLERANCE.with(|t| t.get())
}

/// A relative bound for this thread's executor: `f32_rel` (an f32 executor's), or at least
/// [`F16_REL`] on the f16 one.
pub fn rel_bound(f32_rel: f64) -> f64 {
    if f16_tolerance() {
        f32_rel.max(F16_REL)
    } else {
        f32_rel
    }
}

/// `x` as this thread's executor stores it: itself, or each value rounded to f16 on the f16
/// executor, so that the reference computes on exactly what the kernels read.
pub fn stored(x: HostTensor) -> HostTensor {
    if !f16_tolerance() {
        return x;
    }
    HostTensor::new(x.shape().to_vec(), Precision::F16.round(x.data()))
}

#[cfg(feature = "gpu")]
fn test_gpu(
    cell: &'static OnceLock<Result<Arc<Context>, String>>,
    kernels: KernelChoice,
    precision: Precision,
) -> Option<Gpu> {
    let ctx = cell.get_or_init(|| {
        let choice = AdapterChoice::from_env().unwrap_or(AdapterChoice::Fallback);
        // The tiled family is what hardware GPUs run: held to an H100's limits as well.
        let limits = match kernels {
            KernelChoice::Tiled | KernelChoice::CoopEmulated => LimitCeiling::H100,
            _ => LimitCeiling::Adapter,
        };
        let options = DeviceOptions {
            kernels,
            precision,
            limits,
        };
        Context::with_options(&choice, options)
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
    cpu().map(|c| c.with_cpu_kernels(mmgcn::backend::CpuKernels::Portable))
}

/// The native CPU executor held to its AVX2 + FMA kernels (`CpuKernels::Avx2`), as on a CPU without
/// AVX-512; None (the arm skips) on a CPU without AVX2 and FMA.
pub fn cpu_avx2() -> Option<Cpu> {
    use mmgcn::backend::CpuKernels;
    (CpuKernels::Avx2.effective() == CpuKernels::Avx2)
        .then(|| cpu().unwrap().with_cpu_kernels(CpuKernels::Avx2))
}

/// Instantiates test functions `fn name<B: Backend>(b: &B)` once per executor under test, as
/// `gpu::name` (the test adapter with its own kernel family: `cpu` on lavapipe; skipped
/// outside CI when there is none), `gpu_tiled::name` (the same adapter running the GPU kernel
/// family), `gpu_f16::name` (that family storing f16, under the f16 bounds), `cpu::name` (the
/// native CPU executor at its widest SIMD level), `cpu_portable::name` (the same without its
/// SIMD kernels) and `cpu_avx2::name` (held to its AVX2 kernels), each checked against the
/// reference inside. `reference;` first adds
/// `reference::name` too, for tests whose ground truth is not the reference itself (golden
/// fixtures). `storage_independent;` first leaves out `gpu_f16::name`, for tests of logic that
/// does not change with how tensors are stored (threads sharing a context, windowing), where
/// the f16 arm would add a minute of lavapipe time and no coverage. `kernel_independent;`
/// first leaves out `gpu_tiled::name` as well, for logic above the kernels that drives every
/// family's dispatches alike (threads sharing a context, the segmenter's windowing): what a
/// family's kernels compute is the parity and golden suites' to check, and on lavapipe, where
/// the tiled family's barriers are slow, its arm of those two suites took five minutes of CI
/// for no coverage the `gpu` arm does not give. `f16_storage;` first
/// instantiates only the executors that store f16: both kernel families on the test adapter;
/// `f16_golden;` adds the coop family's emulated twins storing f16 (`gpu_coop_f16::name`),
/// for the golden fixtures. `coop;` first adds `gpu_coop::name` (the coop twins storing
/// f32) to the default arms, for the parity suites of the kernels that family has (the
/// convs); everywhere else it runs the tiled family's kernels, which `gpu_tiled` covers. A new executor is one
/// more arm here, not a new suite.
#[macro_export]
macro_rules! per_executor {
    (reference; $($name:ident),* $(,)?) => {
        mod reference {
            $( #[test] fn $name() { super::$name(&mmgcn::backend::Reference) } )*
        }
        $crate::per_executor!($($name),*);
    };
    (coop; $($name:ident),* $(,)?) => {
        #[cfg(feature = "gpu")]
        mod gpu_coop {
            $( #[test] fn $name() { if let Some(b) = $crate::common::gpu_coop() { super::$name(&b) } } )*
        }
        $crate::per_executor!($($name),*);
    };
    (f16_golden; $($name:ident),* $(,)?) => {
        #[cfg(feature = "gpu")]
        mod gpu_coop_f16 {
            $( #[test] fn $name() { if let Some(b) = $crate::common::gpu_coop_f16() { super::$name(&b) } } )*
        }
        $crate::per_executor!(f16_storage; $($name),*);
    };
    (f16_storage; $($name:ident),* $(,)?) => {
        #[cfg(feature = "gpu")]
        mod gpu_f16 {
            $( #[test] fn $name() { if let Some(b) = $crate::common::gpu_f16() { super::$name(&b) } } )*
        }
        #[cfg(feature = "gpu")]
        mod gpu_blocked_f16 {
            $( #[test] fn $name() { if let Some(b) = $crate::common::gpu_blocked_f16() { super::$name(&b) } } )*
        }
    };
    (storage_independent; $($name:ident),* $(,)?) => {
        #[cfg(feature = "gpu")]
        mod gpu_tiled {
            $( #[test] fn $name() { if let Some(b) = $crate::common::gpu_tiled() { super::$name(&b) } } )*
        }
        $crate::per_executor!(@adapter_family $($name),*);
    };
    (kernel_independent; $($name:ident),* $(,)?) => {
        $crate::per_executor!(@adapter_family $($name),*);
    };
    ($($name:ident),* $(,)?) => {
        #[cfg(feature = "gpu")]
        mod gpu_f16 {
            $( #[test] fn $name() { if let Some(b) = $crate::common::gpu_f16() { super::$name(&b) } } )*
        }
        $crate::per_executor!(storage_independent; $($name),*);
    };
    (@adapter_family $($name:ident),* $(,)?) => {
        #[cfg(feature = "gpu")]
        mod gpu {
            $( #[test] fn $name() { if let Some(b) = $crate::common::gpu() { super::$name(&b) } } )*
        }
        mod cpu {
            $( #[test] fn $name() { if let Some(b) = $crate::common::cpu() { super::$name(&b) } } )*
        }
        mod cpu_portable {
            $( #[test] fn $name() { if let Some(b) = $crate::common::cpu_portable() { super::$name(&b) } } )*
        }
        mod cpu_avx2 {
            $( #[test] fn $name() { if let Some(b) = $crate::common::cpu_avx2() { super::$name(&b) } } )*
        }
    };
}

/// Every `.wgsl` file of `kernels/shared/`, `kernels/blocked/` and `kernels/tiled/`, sorted.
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
    // A wrong working directory or a moved folder must not pass as "no kernels to check".
    assert!(
        files.len() >= 8,
        "expected the kernel files, found {files:?}"
    );
    files
}

/// A kernel file's path under `kernels/`, e.g. `tiled/pointwise_conv.wgsl`.
/// What a kernel's family requires of an adapter: nothing for blocked, tiled and shared; f16
/// for the coop family's emulated twins; f16, subgroups and cooperative matrices for its real
/// kernels.
pub fn family_capabilities(path: &std::path::Path) -> naga::valid::Capabilities {
    use naga::valid::Capabilities as C;
    let name = kernel_name(path);
    match name.strip_prefix("coop/") {
        Some(file) if file.ends_with("_emulated.wgsl") => C::SHADER_FLOAT16,
        Some(_) => C::SHADER_FLOAT16 | C::SUBGROUP | C::COOPERATIVE_MATRIX,
        None => C::empty(),
    }
}

pub fn kernel_name(path: &std::path::Path) -> String {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("kernels");
    path.strip_prefix(&root)
        .unwrap_or(path)
        .to_string_lossy()
        .replace('\\', "/")
}

/// A fresh scratch directory per test name and process, under the system's temporary one.
pub fn scratch_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("mmgcn-test-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// Uniform in [-scale, scale) (values f16 holds exactly on the f16 executor: [`stored`]).
pub fn random(rng: &mut ChaCha8Rng, shape: &[usize], scale: f32) -> HostTensor {
    stored(HostTensor::from_fn(shape.to_vec(), |_| {
        rng.random_range(-scale..scale)
    }))
}

/// Fails with both error measures unless max-abs <= abs_tol and relative <= rel_tol. `want`
/// is f32 or f64 (the reference's own values).
pub fn assert_close<E: mmgcn_reference::Element>(
    what: &str,
    got: &HostTensor,
    want: &HostTensor<E>,
    abs_tol: f64,
    rel_tol: f64,
) -> ErrorStats {
    assert_eq!(got.shape(), want.shape(), "{what}: shapes");
    let e = ErrorStats::between(got.data(), want.data());
    let (abs_tol, rel_tol) = if f16_tolerance() {
        (abs_tol.max(F16_REL * e.ref_max_abs), rel_bound(rel_tol))
    } else {
        (abs_tol, rel_tol)
    };
    eprintln!("{what}: {e}");
    assert!(
        e.max_abs <= abs_tol && e.rel <= rel_tol,
        "{what}: {e} exceeds max abs {abs_tol:e} / rel {rel_tol:e}"
    );
    e
}
