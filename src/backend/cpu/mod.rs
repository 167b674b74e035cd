//! The native CPU executor: f32 throughout, threads from rayon, the convolutions and graph
//! products as packed SIMD GEMMs (its own AVX-512 or AVX2 + FMA GEMM for the 1x1 and K x 1
//! convs, by [`CpuKernels`] level, the `gemm` crate elsewhere), everything else as direct loops over
//! contiguous memory. It runs the same ops as the other executors with the same shape rules
//! and errors (`crate::ops`), so a model written once runs here unchanged. Buffers are
//! recycled by size: after the first forward at an (N, T) a forward allocates nothing.
//!
//! One file per op group, named as in `crate::ops`: `conv` (1x1, K x 1 and node convs),
//! `graph_conv` (the PGCN and CTR-GC graph ops), `elementwise`, `encoding`, `layout`,
//! `normalization` (the channel affine, LayerNorm), `pool`, `resize`, `volume` (conv3d, 3D
//! pooling). Their engines: `packed_gemm` (the AVX-512 / AVX2 conv GEMM with fused
//! epilogues), `matmul` (the `gemm` crate), `winograd` and `temporal_shape` (the K x 1
//! convs' Winograd form and shared shapes), `direct3d` (the direct conv3d), `arena` (buffer
//! reuse); `backend_impl.rs` implements `BackendImpl` over them.

mod arena;
mod conv;
mod direct3d;
mod elementwise;
mod encoding;
mod graph_conv;
mod layout;
mod matmul;
mod normalization;
mod packed_gemm;
mod pool;
mod resize;
mod temporal_shape;
mod volume;
mod winograd;

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

pub use arena::ArenaStats;
use arena::{AlignedVec, Arena, PackedOnly, Storage};
use mmgcn_reference::HostTensor;

use crate::device::KernelTime;
use crate::error::{Error, Result};

/// A tensor of the CPU executor: a shape over shared, recycled f32 storage (row-major).
#[derive(Clone)]
pub struct CpuTensor {
    shape: Vec<usize>,
    storage: Arc<Storage>,
}

impl CpuTensor {
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    pub fn data(&self) -> &[f32] {
        self.storage.data()
    }

    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

impl std::fmt::Debug for CpuTensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "CpuTensor{:?}", self.shape)
    }
}

struct Inner {
    arena: Arc<Arena>,
    /// A pool of its own when a thread count was asked for; rayon's global pool (which
    /// honours `RAYON_NUM_THREADS`) otherwise.
    threads: Option<rayon::ThreadPool>,
    /// Per-op (calls, wall time) while profiling.
    profile: Mutex<Option<BTreeMap<&'static str, KernelTime>>>,
    /// Bytes of host memory the executor may hold (0: no limit).
    memory_limit: std::sync::atomic::AtomicU64,
    /// Weights repacked for a kernel, kept while their tensor lives (see `packed_weights`).
    packed: Mutex<HashMap<(usize, &'static str), PackedWeights>>,
}

/// A weight tensor's packed copy, and a handle telling whether that tensor still exists.
struct PackedWeights {
    source: std::sync::Weak<Storage>,
    packed: Arc<AlignedVec>,
}

/// The old name of [`CpuKernels`], kept for one release.
#[deprecated(note = "renamed CpuKernels")]
pub type Simd = CpuKernels;

/// Which of the executor's hand-written SIMD kernels it runs (where they do not, the products
/// are the `gemm` crate's, whose micro-kernels it picks at run time, up to AVX-512).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CpuKernels {
    /// The widest level this CPU has: [`CpuKernels::Avx512`] where AVX-512F exists, else
    /// [`CpuKernels::Avx2`] where AVX2 and FMA do, else [`CpuKernels::Portable`].
    Widest,
    /// The AVX-512 kernels: the 1x1 / K x 1 conv GEMM, the direct conv3d, the graph
    /// aggregations.
    Avx512,
    /// The AVX2 + FMA kernels: the K x 1 conv GEMM (and its Winograd form), the direct
    /// conv3d, the graph aggregations and PGCN's attention adjacency, each equal to its
    /// AVX-512 twin to the bit (1x1 convs take the `gemm` crate's GEMM, measured faster at
    /// this level).
    Avx2,
    /// None: every op as GEMMs and plain loops.
    Portable,
}

impl CpuKernels {
    /// The environment variable that picks the level: `native` (the default), `avx512`,
    /// `avx2` or `portable`. Its other name `MMGCN_SIMD` is read too.
    pub const ENV: &'static str = "MMGCN_CPU_KERNELS";

    /// `native`, `avx512`, `avx2` or `portable` (also `auto` for native).
    pub fn parse(name: &str) -> Result<Self> {
        Ok(match name.trim().to_ascii_lowercase().as_str() {
            // "native" and "auto": the old spellings, read for one more release.
            "widest" | "native" | "auto" => CpuKernels::Widest,
            "avx512" | "avx-512" => CpuKernels::Avx512,
            "avx2" => CpuKernels::Avx2,
            "portable" => CpuKernels::Portable,
            other => {
                return Err(Error::param(
                    "cpu kernels",
                    format!("expected widest, avx512, avx2 or portable; found {other:?}"),
                ));
            }
        })
    }

    /// The level `MMGCN_CPU_KERNELS` (else `MMGCN_SIMD`) names; native when neither is set.
    /// A value that is none of the four is said on stderr (once) and runs native.
    fn from_env() -> Self {
        for var in [Self::ENV, "MMGCN_SIMD"] {
            let Ok(value) = std::env::var(var) else {
                continue;
            };
            match CpuKernels::parse(&value) {
                Ok(level) => return level,
                // `Cpu::new` cannot fail, so a value it cannot read is said once, not
                // dropped in silence.
                Err(e) => {
                    static SAID: std::sync::Once = std::sync::Once::new();
                    SAID.call_once(|| eprintln!("mmgcn: {var}: {e}; running the widest level"));
                }
            }
        }
        CpuKernels::Widest
    }

    /// The widest level this CPU runs.
    pub fn detected() -> Self {
        if avx512_detected() {
            CpuKernels::Avx512
        } else if avx2_detected() {
            CpuKernels::Avx2
        } else {
            CpuKernels::Portable
        }
    }

    /// The level that runs when this one is asked for: native is the detected one, and a
    /// level the CPU lacks comes down to the widest it has.
    pub fn effective(self) -> Self {
        let rank = |s: CpuKernels| match s {
            CpuKernels::Portable => 0,
            CpuKernels::Avx2 => 1,
            CpuKernels::Avx512 | CpuKernels::Widest => 2,
        };
        let detected = Self::detected();
        if self == CpuKernels::Widest || rank(self) > rank(detected) {
            detected
        } else {
            self
        }
    }
}

impl std::fmt::Display for CpuKernels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            CpuKernels::Widest => "widest",
            CpuKernels::Avx512 => "avx512",
            CpuKernels::Avx2 => "avx2",
            CpuKernels::Portable => "portable",
        })
    }
}

/// Which instruction set a hand-written kernel runs; the caller has checked that the CPU has
/// it (`Cpu::isa`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Isa {
    /// AVX-512F.
    Avx512,
    /// AVX2 + FMA: 16 registers of 8 lanes, so each kernel's register tile is split in parts
    /// that sum every element in the AVX-512 kernel's order (the two agree to the bit).
    Avx2,
}

/// Ops that chose an AVX-512 kernel, over the process ([`Cpu::avx512_ops`]).
static AVX512_OPS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Convs that took the Winograd form, over the process ([`Cpu::winograd_convs`]).
static WINOGRAD_CONVS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// The native CPU executor (`--device cpu`). Cheap to clone: clones share buffers and threads.
#[derive(Clone)]
pub struct Cpu {
    inner: Arc<Inner>,
    simd: CpuKernels,
    winograd: bool,
}

impl Default for Cpu {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for Cpu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Cpu({} threads, {:?} SIMD kernels)",
            self.threads(),
            self.simd
        )
    }
}

impl Cpu {
    /// On rayon's global pool: as many threads as cores, or `RAYON_NUM_THREADS`.
    pub fn new() -> Self {
        Self {
            inner: Arc::new(Inner {
                arena: Arc::default(),
                threads: None,
                profile: Mutex::default(),
                memory_limit: crate::host_memory::available().unwrap_or(0).into(),
                packed: Mutex::default(),
            }),
            simd: CpuKernels::from_env(),
            winograd: true,
        }
    }

    /// The most threads an executor's pool may have. More than a few per core only adds
    /// switching; the bound is there so that a mistyped count (100000, `SIZE_MAX`) is refused
    /// before a thread starts instead of spawning threads without end.
    pub const MAX_THREADS: usize = 1024;

    /// Ok when `threads` is 1 ..= [`Cpu::MAX_THREADS`]; `what` names where the count came
    /// from in the error.
    pub fn check_threads(threads: usize, what: &str) -> Result<()> {
        if (1..=Self::MAX_THREADS).contains(&threads) {
            return Ok(());
        }
        Err(Error::param(
            "threads",
            format!(
                "{what}: expected 1 to {} threads, found {threads}",
                Self::MAX_THREADS
            ),
        ))
    }

    /// `RAYON_NUM_THREADS` when it is set (what rayon's global pool starts with), checked as
    /// [`Cpu::check_threads`]; unset, empty or 0 (rayon's "every core") is `None`.
    pub fn env_threads() -> Result<Option<usize>> {
        let Ok(raw) = std::env::var("RAYON_NUM_THREADS") else {
            return Ok(None);
        };
        match raw.trim().parse::<usize>() {
            Ok(0) => Ok(None),
            Ok(n) => Self::check_threads(n, "RAYON_NUM_THREADS").map(|()| Some(n)),
            Err(_) if raw.trim().is_empty() => Ok(None),
            Err(_) => Err(Error::param(
                "threads",
                format!(
                    "RAYON_NUM_THREADS: expected a count of 1 to {}, found {raw:?}",
                    Self::MAX_THREADS
                ),
            )),
        }
    }

    /// On a pool of its own of `threads` threads (1 ..= [`Cpu::MAX_THREADS`]).
    pub fn with_threads(threads: usize) -> Result<Self> {
        Self::check_threads(threads, "the native CPU executor")?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("mmgcn-cpu-{i}"))
            .build()
            .map_err(|e| Error::param("cpu", format!("cannot start {threads} threads: {e}")))?;
        Ok(Self {
            inner: Arc::new(Inner {
                arena: Arc::default(),
                threads: Some(pool),
                profile: Mutex::default(),
                memory_limit: crate::host_memory::available().unwrap_or(0).into(),
                packed: Mutex::default(),
            }),
            simd: CpuKernels::from_env(),
            winograd: true,
        })
    }

    /// The same executor (buffers, threads) running `simd`'s kernels.
    pub fn with_cpu_kernels(mut self, simd: CpuKernels) -> Self {
        self.simd = simd;
        self
    }

    /// The same executor with the Winograd form of the stride-1 K x 1 convs (K a multiple of
    /// 3, at least 32 channels each way; on by default wherever the SIMD level has a conv
    /// GEMM) on or off. Off, they run as direct GEMMs: 9/5 the FLOPs, a different rounding.
    pub fn with_winograd(mut self, on: bool) -> Self {
        self.winograd = on;
        self
    }

    /// Whether the Winograd form of the K x 1 convs is on ([`Cpu::with_winograd`]).
    pub fn winograd(&self) -> bool {
        self.winograd
    }

    /// Convs (of every CPU executor in this process) that took the Winograd form so far, so
    /// a test can tell that it ran. A test hook, not part of the API.
    #[doc(hidden)]
    pub fn winograd_convs() -> u64 {
        WINOGRAD_CONVS.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The hand-written SIMD kernels this executor runs.
    pub fn cpu_kernels(&self) -> CpuKernels {
        self.simd
    }

    /// The level that runs ([`CpuKernels::effective`] of the one asked for).
    pub fn cpu_kernels_level(&self) -> CpuKernels {
        self.simd.effective()
    }

    /// Whether the AVX-512 kernels (the conv GEMM, the direct conv3d, the aggregations) run
    /// here.
    pub fn runs_avx512(&self) -> bool {
        self.cpu_kernels_level() == CpuKernels::Avx512
    }

    /// [`Cpu::runs_avx512`], asked by an op choosing its kernel: a yes is counted
    /// ([`Cpu::avx512_ops`]), so a test can tell that the AVX-512 kernels really ran.
    fn avx512(&self) -> bool {
        let on = self.runs_avx512();
        if on {
            AVX512_OPS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        on
    }

    /// The instruction set of the hand-written kernels at this level (None: the `gemm`
    /// crate's products and plain loops). An AVX-512 choice is counted as [`Cpu::avx512`]'s.
    fn isa(&self) -> Option<Isa> {
        match self.cpu_kernels_level() {
            CpuKernels::Avx512 => self.avx512().then_some(Isa::Avx512),
            CpuKernels::Avx2 => Some(Isa::Avx2),
            CpuKernels::Widest | CpuKernels::Portable => None,
        }
    }

    /// Ops (of every CPU executor in this process) that chose an AVX-512 kernel so far.
    #[doc(hidden)]
    pub fn avx512_ops() -> u64 {
        AVX512_OPS.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The threads ops run on.
    pub fn threads(&self) -> usize {
        match &self.inner.threads {
            Some(p) => p.current_num_threads(),
            None => rayon::current_num_threads(),
        }
    }

    /// Buffer counters: a forward repeated at the same shapes adds reuses, not allocations.
    pub fn stats(&self) -> ArenaStats {
        self.inner.arena.stats()
    }

    /// Tests set this so every op output starts as NaN (see the GPU context's poisoning).
    pub fn set_poison_outputs(&self, on: bool) {
        self.inner.arena.set_poison(on);
    }

    /// Refuse ops that would take the host's memory beyond this many bytes (outputs and
    /// scratch on top of what live tensors hold); `None` lifts the limit. The default is the
    /// memory the process could take when the executor was made ([`crate::host_memory`]:
    /// `MemAvailable` and what is left under `ulimit -v`, on Linux; none elsewhere). Under an
    /// address-space limit each op also checks what is left of it when it runs.
    pub fn set_memory_limit(&self, bytes: Option<u64>) {
        self.inner
            .memory_limit
            .store(bytes.unwrap_or(0), std::sync::atomic::Ordering::Relaxed);
    }

    /// The limit [`Self::set_memory_limit`] set, if any.
    pub fn memory_limit(&self) -> Option<u64> {
        match self
            .inner
            .memory_limit
            .load(std::sync::atomic::Ordering::Relaxed)
        {
            0 => None,
            b => Some(b),
        }
    }

    /// `w` packed by `pack` into `len` floats (starting on a cache line, see [`AlignedVec`])
    /// for the kernel `kind`: made on the first call for a weight tensor and kept while the
    /// tensor lives (weights are immutable), so a forward does not repack its weights; entries
    /// of dropped tensors are released on the next miss.
    ///
    /// The cache's lock is not held while packing: `pack` runs on the pool, where a waiting
    /// worker may take up another forward's op that wants this lock (a deadlock, seen with
    /// golden tests of two threads on one executor once forwards ran on the pool). Two
    /// forwards missing at once both pack; the first to finish is kept.
    fn packed_weights(
        &self,
        w: &CpuTensor,
        kind: &'static str,
        len: usize,
        pack: impl FnOnce(&mut [f32]),
    ) -> Arc<AlignedVec> {
        if let Some(p) = w
            .storage
            .packed()
            .filter(|p| p.kind == kind && p.packed.len() == len)
        {
            return Arc::clone(&p.packed);
        }
        let key = (Arc::as_ptr(&w.storage) as usize, kind);
        let cached = |cache: &HashMap<(usize, &'static str), PackedWeights>| {
            cache
                .get(&key)
                .filter(|e| {
                    e.source
                        .upgrade()
                        .is_some_and(|s| Arc::ptr_eq(&s, &w.storage))
                        && e.packed.len() == len
                })
                .map(|e| Arc::clone(&e.packed))
        };
        if let Some(p) = cached(&self.packed_cache()) {
            return p;
        }
        let mut packed = AlignedVec::zeroed(len);
        pack(&mut packed);
        let mut cache = self.packed_cache();
        if let Some(p) = cached(&cache) {
            return p;
        }
        cache.retain(|_, e| e.source.strong_count() > 0);
        let packed = Arc::new(packed);
        cache.insert(
            key,
            PackedWeights {
                source: Arc::downgrade(&w.storage),
                packed: Arc::clone(&packed),
            },
        );
        packed
    }

    fn packed_cache(
        &self,
    ) -> std::sync::MutexGuard<'_, HashMap<(usize, &'static str), PackedWeights>> {
        self.inner.packed.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Bytes live tensors and scratch of this executor hold now.
    pub fn held_bytes(&self) -> u64 {
        self.inner.arena.held_bytes()
    }

    /// Refuses an op needing `elems` more f32 elements when they would take the executor past
    /// its memory limit, after returning its free vectors to the allocator if that helps.
    fn reserve(&self, op: &'static str, elems: usize) -> Result<()> {
        let Some(limit) = self.memory_limit() else {
            return Ok(());
        };
        let arena = &self.inner.arena;
        let needed = 4 * elems as u64;
        let held = arena.held_bytes();
        if held.saturating_add(needed) > limit {
            return Err(Error::Limit {
                kind: crate::error::LimitKind::HostMemory,
                op,
                what: "host memory (bytes) for its output and scratch beyond the live tensors",
                needed,
                limit: limit.saturating_sub(held),
            });
        }
        let free = arena.free_bytes();
        if held + free + needed > limit {
            arena.release_free(limit.saturating_sub(held + needed));
        }
        // Under an address-space limit (`ulimit -v`) what is left of it now, after giving
        // back every free vector if that is what it takes: past it the allocation would
        // abort the process.
        if crate::host_memory::check(op, needed).is_err() {
            arena.release_free(0);
            crate::host_memory::check(op, needed)?;
        }
        Ok(())
    }

    /// Runs op `op` on this executor's threads (once `reserve` allows `elems` elements of
    /// output and scratch), timing it when profiling.
    fn run_op<R: Send>(
        &self,
        op: &'static str,
        elems: usize,
        f: impl FnOnce() -> R + Send,
    ) -> Result<R> {
        self.run_counted(op, elems, 0, f)
    }

    /// [`Self::run_op`] for an op of `flops` FLOPs, which its profile entry adds up.
    fn run_counted<R: Send>(
        &self,
        op: &'static str,
        elems: usize,
        flops: u64,
        f: impl FnOnce() -> R + Send,
    ) -> Result<R> {
        self.reserve(op, elems)?;
        let profiling = self.profiling();
        let t0 = std::time::Instant::now();
        let r = match &self.inner.threads {
            Some(pool) => pool.install(f),
            None => f(),
        };
        if profiling {
            let mut p = self.inner.profile.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(map) = p.as_mut() {
                let e = map.entry(op).or_default();
                e.dispatches += 1;
                e.seconds += t0.elapsed().as_secs_f64();
                e.flops += flops;
            }
        }
        Ok(r)
    }

    fn profiling(&self) -> bool {
        self.inner
            .profile
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .is_some()
    }

    /// A buffer of `len` elements whose every element the caller writes.
    fn buffer(&self, len: usize) -> Vec<f32> {
        self.inner.arena.take(len)
    }

    fn tensor(&self, shape: &[usize], data: Vec<f32>) -> CpuTensor {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        CpuTensor {
            shape: shape.to_vec(),
            storage: Arc::new(Storage::new(data, Arc::clone(&self.inner.arena))),
        }
    }

    /// Weights of `shape` held only in a kernel's packed layout (see [`PackedOnly`]).
    fn packed_tensor(&self, shape: &[usize], packed: PackedOnly) -> CpuTensor {
        CpuTensor {
            shape: shape.to_vec(),
            storage: Arc::new(Storage::packed_only(packed, Arc::clone(&self.inner.arena))),
        }
    }

    /// Scratch space (im2col columns, gathered rows) that goes back to the arena after use.
    fn scratch(&self, len: usize) -> Scratch<'_> {
        Scratch {
            data: self.inner.arena.take(len),
            arena: &self.inner.arena,
        }
    }
}

/// Whether this CPU has AVX2 and FMA (checked once; false off x86-64).
pub(super) fn avx2_detected() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static HAS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *HAS.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether this CPU has AVX-512F (checked once; false off x86-64).
fn avx512_detected() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static HAS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *HAS.get_or_init(|| std::arch::is_x86_feature_detected!("avx512f"))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Runs `part(i, y_i, scratch, threaded)` for each of the `n` equal parts of `y` (the windows
/// of a batch, the planes of a pooling). The rule: parts go to the threads whole (`threaded`
/// false: a GEMM inside stays on its thread) in rounds of one part per thread; the `n mod
/// threads` parts left over run one after another with every thread inside their GEMMs
/// (`threaded` true), as a single part does, unless they would keep more than half the
/// threads busy whole. So 3 windows on 2 threads are a round of two, then one window split
/// two ways, where whole windows alone leave a thread idle for a third of the op; 15 windows
/// on 16 threads stay whole. One scratch buffer of `scratch` elements per thread busy in a
/// round (at least one) is taken up front, so how many exist does not depend on scheduling
/// (a forward repeated at a shape then allocates nothing).
fn for_parts(
    cpu: &Cpu,
    y: &mut [f32],
    n: usize,
    scratch: usize,
    part: impl Fn(usize, &mut [f32], &mut [f32], bool) + Sync,
) {
    use rayon::prelude::*;
    let per = y.len() / n;
    let (whole, groups) = whole_parts(n, cpu.threads());
    let (rounds, rest) = y.split_at_mut(whole * per);
    let mut scratches: Vec<_> = (0..groups.max(1)).map(|_| cpu.scratch(scratch)).collect();
    if whole > 0 {
        let per_group = whole.div_ceil(groups);
        rounds
            .par_chunks_mut(per_group * per)
            .zip(scratches.par_iter_mut())
            .enumerate()
            .for_each(|(g, (ys, s))| {
                for (i, yi) in ys.chunks_mut(per).enumerate() {
                    part(g * per_group + i, yi, &mut s.data, false);
                }
            });
    }
    for (i, yi) in rest.chunks_mut(per).enumerate() {
        part(whole + i, yi, &mut scratches[0].data, true);
    }
}

/// [`for_parts`]' split of `n` parts over `threads`: how many go to the threads whole (the
/// first ones), and in how many groups (one per busy thread).
fn whole_parts(n: usize, threads: usize) -> (usize, usize) {
    if threads < 2 || n < 2 {
        return (0, 0);
    }
    let left = n % threads;
    let whole = if 2 * left > threads { n } else { n - left };
    (whole, whole.min(threads))
}

/// An output pointer shared by the threads of one op, each writing its own disjoint part of
/// it (every use says which part is whose).
#[derive(Clone, Copy)]
struct SendPtr(*mut f32);
// SAFETY: a plain address; every dereference is under its user's proof of disjoint writes.
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}

impl SendPtr {
    /// The address (a method, so closures capture the whole `SendPtr`, not its field).
    fn get(self) -> *mut f32 {
        self.0
    }
}

struct Scratch<'a> {
    data: Vec<f32>,
    arena: &'a Arena,
}

impl Drop for Scratch<'_> {
    fn drop(&mut self) {
        self.arena.give(std::mem::take(&mut self.data));
    }
}

mod backend_impl;

/// Copies host data into a new tensor of the executor.
/// `host` as this executor's tensor; [`Backend::upload`] has checked its shape.
fn upload(cpu: &Cpu, host: &HostTensor) -> Result<CpuTensor> {
    cpu.reserve("upload", host.numel())?;
    let mut data = cpu.buffer(host.numel());
    data.copy_from_slice(host.data());
    Ok(cpu.tensor(host.shape(), data))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::Backend;
    use crate::ops::conv::ConvWeights;

    /// The split rule at the thresholds: rounds of one part per thread, the rest threaded
    /// inside unless more than half the threads would be busy with them whole.
    #[test]
    fn parts_go_whole_in_rounds_and_the_rest_threaded() {
        for (n, threads, want) in [
            (1, 2, (0, 0)),
            (2, 2, (2, 2)),
            (3, 2, (2, 2)),
            (5, 2, (4, 2)),
            (9, 2, (8, 2)),
            (3, 1, (0, 0)),
            (2, 3, (2, 2)),
            (4, 3, (3, 3)),
            (5, 3, (5, 3)),
            (15, 16, (15, 15)),
            (20, 16, (16, 16)),
            (24, 16, (16, 16)),
            (25, 16, (25, 16)),
        ] {
            assert_eq!(
                whole_parts(n, threads),
                want,
                "{n} parts on {threads} threads"
            );
        }
    }

    /// A pool worker waiting inside `pack` may take up another forward's op, which packs
    /// weights of its own: with the cache's lock held over `pack` that is a deadlock (it
    /// happened with golden tests running in parallel on one executor). The nested call stands
    /// for that op; a watchdog turns a hang into a failure.
    #[test]
    fn packing_runs_without_the_cache_lock() {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let cpu = Cpu::new();
            let up = |v: f32| cpu.upload(&HostTensor::new(vec![4], vec![v; 4])).unwrap();
            let (outer, inner) = (up(1.0), up(2.0));
            let packed = cpu.packed_weights(&outer, "outer", 4, |dst| {
                let nested = cpu.packed_weights(&inner, "inner", 4, |d| d.fill(2.0));
                dst.fill(nested[0] + 1.0);
            });
            // A second call finds the packed copy (the pack closure must not run again).
            let again = cpu.packed_weights(&outer, "outer", 4, |_| unreachable!("repacked"));
            tx.send((packed.to_vec(), Arc::ptr_eq(&packed, &again)))
                .unwrap();
        });
        let got = rx.recv_timeout(std::time::Duration::from_secs(60));
        assert_eq!(
            got.expect("packing with a nested pack did not finish (the cache lock is held)"),
            (vec![3.0; 4], true)
        );
    }

    /// Conv3d weights uploaded for the direct kernel are held packed alone (no row-major copy
    /// beside them, none made by the conv), compute what row-major ones do to the bit, and
    /// read back exactly (rebuilt only then); at the portable level they are plain.
    #[test]
    fn conv3d_weights_are_held_packed_alone_and_read_back_exactly() {
        use crate::backend::BackendImpl;
        use crate::ops::Activation;
        use crate::ops::volume::Conv3d;
        let x = HostTensor::seeded_uniform([1, 5, 4, 9, 11], 1, 1.0);
        let w = HostTensor::seeded_uniform([37, 5, 3, 3, 3], 2, 0.2);
        let p = Conv3d {
            stride: [1, 2, 2],
            padding: [1, 1, 1],
            act: Activation::Relu,
        };
        let cpu = Cpu::with_threads(2).unwrap();
        if cpu.isa().is_none() {
            return;
        }
        let xt = cpu.upload(&x).unwrap();
        let packed = cpu.upload_conv_weights(&w, ConvWeights::Volume).unwrap();
        let plain = cpu.upload(&w).unwrap();
        let held = packed.storage.packed().expect("held packed");
        assert!(packed.storage.row_major_len() == 0 && held.kind == "direct3d");
        let got = cpu.conv3d(&xt, &packed, None, p).unwrap();
        assert!(!held.was_unpacked(), "the conv read the row-major data");
        let want = cpu.conv3d(&xt, &plain, None, p).unwrap();
        assert_eq!(got.data(), want.data());
        assert_eq!(cpu.download(&packed).unwrap().data(), w.data());
        assert!(held.was_unpacked());
        let portable = Cpu::new().with_cpu_kernels(CpuKernels::Portable);
        assert!(
            portable
                .upload_conv_weights(&w, ConvWeights::Volume)
                .unwrap()
                .storage
                .packed()
                .is_none()
        );
    }

    /// 1x1 conv weights uploaded at the AVX-512 level are held in the packed GEMM's layout
    /// alone, the conv reads that copy, and anything else gets the row-major data exactly;
    /// at the AVX2 level (the `gemm` crate reads them row-major) they stay as they are.
    #[test]
    fn pointwise_weights_are_held_packed_alone_at_avx512() {
        use crate::backend::BackendImpl;
        use crate::ops::Activation;
        use crate::ops::conv::Pointwise;
        let x = HostTensor::from_fn(vec![2, 19, 7, 5], |i| ((i * 37) % 23) as f32 / 11.0 - 1.0);
        // 13 output rows: one whole 8-row tile and one cut short.
        let w = HostTensor::from_fn(vec![13, 19], |i| ((i * 53) % 29) as f32 / 14.0 - 1.0);
        let p = Pointwise {
            act: Activation::Relu,
            ..Pointwise::default()
        };
        let cpu = Cpu::with_threads(2).unwrap();
        let level = cpu.cpu_kernels_level();
        let packed = cpu.upload_conv_weights(&w, ConvWeights::Pointwise).unwrap();
        if level != CpuKernels::Avx512 {
            assert!(packed.storage.packed().is_none(), "packed at {level:?}");
            return;
        }
        let held = packed.storage.packed().expect("held packed");
        assert!(packed.storage.row_major_len() == 0 && held.kind == "packed_gemm");
        let xt = cpu.upload(&x).unwrap();
        let got = cpu.pointwise_conv(&xt, &packed, None, None, p).unwrap();
        assert!(!held.was_unpacked(), "the conv read the row-major data");
        let plain = cpu.upload(&w).unwrap();
        let want = cpu.pointwise_conv(&xt, &plain, None, None, p).unwrap();
        assert_eq!(got.data(), want.data());
        assert_eq!(cpu.download(&packed).unwrap().data(), w.data());
        assert!(held.was_unpacked());
    }
}
