//! `Context`: one adapter's device and queue, the pipeline cache, the buffer pool, and the
//! open command encoder into which every op records its dispatches until a submit.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use super::adapter::{AdapterChoice, AdapterSummary, OPTIONAL_FEATURES};
use super::counters::KernelTime;
use super::family::{CoopSupport, DeviceOptions, KernelChoice, KernelFamily};
use super::limits::loop_budget_of;
use super::pipeline::PipelineCache;
use super::pool::{BufferPool, PooledBuffer, Reuse};
use super::precision::Precision;
use super::recording::{check_coop_f16, check_precision};
use crate::error::{Error, Result};

/// Usage of every tensor buffer: bound as storage, filled by the queue or by copies, read back.
pub(crate) const STORAGE_USAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    .union(wgpu::BufferUsages::COPY_DST)
    .union(wgpu::BufferUsages::COPY_SRC);

#[derive(Default)]
pub(super) struct Recorder {
    pub(super) encoder: Option<wgpu::CommandEncoder>,
    /// Uniform buffers written by the queue for dispatches in the open encoder: they must not
    /// be rewritten before that encoder is submitted.
    pub(super) keep_alive: Vec<PooledBuffer>,
}

/// Device, queue, caches and pools for one adapter.
///
/// `Send + Sync`: one context (and the models loaded on it) may serve forwards from several
/// threads at once (`tests/threads.rs`). Their dispatches interleave in the one open encoder,
/// each thread's in its own order, so every thread gets the logits it would get alone. What is
/// shared: a submit (any thread's download) runs everything recorded so far; profiling and
/// the counters are per context, not per thread; and a device error (validation, out of
/// memory) is reported to whichever thread submits next.
pub struct Context {
    pub(super) summary: AdapterSummary,
    pub(super) reason: String,
    pub(super) family: KernelFamily,
    pub(super) precision: Precision,
    pub(super) device: wgpu::Device,
    pub(super) queue: wgpu::Queue,
    pub(super) features: wgpu::Features,
    pub(super) limits: wgpu::Limits,
    /// The cooperative-matrix (tensor core) configurations the adapter reports.
    pub(super) cooperative_matrices: Vec<wgpu::CooperativeMatrixProperties>,
    /// The coop family's self-check, once it has run: `Err` says why the family is off.
    pub(super) coop_check: std::sync::OnceLock<std::result::Result<(), String>>,
    pub(super) pipelines: PipelineCache,
    pub(super) pool: Arc<BufferPool>,
    pub(super) recorder: Mutex<Recorder>,
    pub(super) counters: Mutex<(u64, u64)>,
    pub(super) flops: std::sync::atomic::AtomicU64,
    pub(super) bytes_bound: std::sync::atomic::AtomicU64,
    pub(super) errors: Arc<Mutex<Vec<String>>>,
    /// Why the device was lost, once it is.
    pub(super) lost: Arc<Mutex<Option<String>>>,
    pub(super) dummy: PooledBuffer,
    pub(super) poison: std::sync::atomic::AtomicBool,
    /// A lower storage-binding limit than the adapter's, when set (0: none).
    pub(super) binding_cap: std::sync::atomic::AtomicU64,
    /// Loop iterations one invocation may run in all (see [`Context::loop_budget`]); 0: none.
    pub(super) loop_budget: std::sync::atomic::AtomicU64,
    /// Per-kernel (dispatches, wall time) when profiling; `None` when not.
    pub(super) profile: Mutex<Option<BTreeMap<&'static str, KernelTime>>>,
}

fn backends() -> wgpu::Backends {
    // Vulkan / Metal / DX12 by default: wgpu's GL backend lacks what compute needs on many
    // drivers. WGPU_BACKEND=gl (wgpu's own variable) still selects it.
    wgpu::Backends::from_env().unwrap_or(wgpu::Backends::PRIMARY)
}

fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = backends();
    desc.flags = wgpu::InstanceFlags::from_build_config().with_env();
    wgpu::Instance::new(desc)
}

impl Context {
    /// Every adapter wgpu can see, in enumeration order.
    pub fn list_adapters() -> Vec<AdapterSummary> {
        let instance = instance();
        pollster::block_on(instance.enumerate_adapters(backends()))
            .iter()
            .map(|a| AdapterSummary::of(&a.get_info()))
            .collect()
    }

    /// Opens a device on the adapter `choice` picks, with the adapter's own limits (wgpu's
    /// defaults are smaller) and whichever optional features it has; the kernel family and
    /// the precision are `MMGCN_KERNELS` and `MMGCN_PRECISION` when set, else the adapter
    /// type's family ([`KernelChoice::Auto`]) and f32 ([`DeviceOptions::from_env`]).
    pub fn new(choice: &AdapterChoice) -> Result<Self> {
        Self::with_options(choice, DeviceOptions::from_env()?)
    }

    /// [`Context::new`] with the kernel family chosen by `kernels`, storing f32.
    pub fn with_kernels(choice: &AdapterChoice, kernels: KernelChoice) -> Result<Self> {
        Self::with_options(
            choice,
            DeviceOptions {
                kernels,
                ..DeviceOptions::default()
            },
        )
    }

    /// [`Context::new`] with the kernel family, storage precision and limit ceiling of
    /// `options`. f16 on an adapter without `SHADER_F16` is an error naming the adapter,
    /// never a silent f32.
    pub fn with_options(choice: &AdapterChoice, options: DeviceOptions) -> Result<Self> {
        let DeviceOptions {
            kernels,
            precision,
            limits: ceiling,
        } = options;
        let instance = instance();
        let adapters = pollster::block_on(instance.enumerate_adapters(backends()));
        let summaries: Vec<AdapterSummary> = adapters
            .iter()
            .map(|a| AdapterSummary::of(&a.get_info()))
            .collect();
        let (index, reason) = choice.pick(&summaries).map_err(|e| match e {
            Error::NoAdapter { .. } => Error::NoAdapter {
                backends: format!("{:?}", backends()),
            },
            other => other,
        })?;
        let adapter = &adapters[index];
        let summary = summaries[index].clone();
        let mut features = adapter.features() & OPTIONAL_FEATURES;
        check_precision(precision, features, &summary)?;
        let limits = ceiling.apply(adapter.limits());
        let cooperative_matrices = adapter.cooperative_matrix_properties();
        let coop = CoopSupport::of(&cooperative_matrices, adapter.features());
        let family = kernels.resolve(summary.device_type, &coop)?;
        check_coop_f16(family, features, &summary)?;
        let experimental = if family == KernelFamily::Coop {
            features |= wgpu::Features::EXPERIMENTAL_COOPERATIVE_MATRIX;
            // SAFETY: wgpu's experimental features may have bugs; the only one this enables
            // is cooperative matrices, whose kernels the context checks against the tiled
            // family before first use (`backend::gpu::coop_check`).
            unsafe { wgpu::ExperimentalFeatures::enabled() }
        } else {
            wgpu::ExperimentalFeatures::disabled()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("mmgcn"),
            required_features: features,
            required_limits: limits.clone(),
            default_queue: wgpu::QueueDescriptor {
                label: Some("mmgcn"),
            },
            experimental_features: experimental,
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| Error::RequestDevice {
            adapter: summary.name.clone(),
            reason: e.to_string(),
        })?;

        // wgpu's default handler panics; keep the message and return it as an error instead.
        let errors = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&errors);
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            sink.lock()
                .unwrap_or_else(|p| p.into_inner())
                .push(e.to_string());
        }));

        let lost = Arc::new(Mutex::new(None));
        let lost_sink = Arc::clone(&lost);
        device.set_device_lost_callback(move |reason, message| {
            *lost_sink.lock().unwrap_or_else(|p| p.into_inner()) =
                Some(format!("{reason:?}: {message}"));
        });

        let pool = BufferPool::new(device.clone(), limits.max_buffer_size);
        let dummy = pool.acquire(16, STORAGE_USAGE, Reuse::ByQueue, "unused binding")?;
        let loop_budget = loop_budget_of(&summary);
        Ok(Self {
            family,
            precision,
            summary,
            reason,
            device,
            queue,
            features,
            limits,
            cooperative_matrices,
            coop_check: std::sync::OnceLock::new(),
            pipelines: PipelineCache::default(),
            pool,
            recorder: Mutex::new(Recorder::default()),
            counters: Mutex::new((0, 0)),
            errors,
            lost,
            dummy,
            poison: std::sync::atomic::AtomicBool::new(false),
            profile: Mutex::new(None),
            binding_cap: std::sync::atomic::AtomicU64::new(0),
            loop_budget: std::sync::atomic::AtomicU64::new(loop_budget),
            flops: std::sync::atomic::AtomicU64::new(0),
            bytes_bound: std::sync::atomic::AtomicU64::new(0),
        })
    }

    /// `MMGCN_ADAPTER` when set, else `default`.
    pub fn from_env_or(default: AdapterChoice) -> Result<Self> {
        Self::new(&AdapterChoice::from_env().unwrap_or(default))
    }

    /// The kernel family this context runs.
    pub fn kernel_family(&self) -> KernelFamily {
        self.family
    }

    /// How this context stores every tensor.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The cooperative-matrix configurations (M x N x K, input and accumulator types) the
    /// adapter reports: tensor cores on NVIDIA through `VK_KHR_cooperative_matrix`, AMD's
    /// WMMA, Metal's simdgroup matrices; none on lavapipe. The coop family runs on them.
    pub fn cooperative_matrices(&self) -> &[wgpu::CooperativeMatrixProperties] {
        &self.cooperative_matrices
    }

    /// Where the coop family's self-check is kept: run once, before the family's first
    /// kernel (`backend::gpu::coop_check` runs it and reads it).
    pub fn coop_check_cell(&self) -> &std::sync::OnceLock<std::result::Result<(), String>> {
        &self.coop_check
    }

    pub fn adapter(&self) -> &AdapterSummary {
        &self.summary
    }

    /// Why this adapter was chosen.
    pub fn reason(&self) -> &str {
        &self.reason
    }

    pub fn features(&self) -> wgpu::Features {
        self.features
    }

    pub fn limits(&self) -> &wgpu::Limits {
        &self.limits
    }

    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    /// Names each pipeline on stderr just before it is created
    /// ([`pipeline_label`](crate::device::pipeline_label): kernel, entry point,
    /// precision, override constants), so that what a driver prints while it compiles the
    /// pipeline (RADV's shader statistics) can be told apart. `mmgcn kernels --compile`
    /// turns it on.
    pub fn set_label_pipelines(&self, on: bool) {
        self.pipelines.set_label(on);
    }

    /// Pipelines created so far (one per kernel, entry point, precision and override set).
    pub fn pipelines_created(&self) -> usize {
        self.pipelines.len()
    }

    /// Tests set this so that every kernel output starts as NaN: an element a kernel fails to
    /// write then fails the comparison instead of passing on stale data.
    pub fn set_poison_outputs(&self, on: bool) {
        self.poison.store(on, std::sync::atomic::Ordering::Relaxed);
    }

    pub fn poisons_outputs(&self) -> bool {
        self.poison.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// A storage buffer of at least `bytes` bytes from the pool.
    pub fn storage_buffer(&self, bytes: u64, reuse: Reuse) -> Result<PooledBuffer> {
        self.check_lost()?;
        self.pool.acquire(bytes, STORAGE_USAGE, reuse, "tensor")
    }

    /// An error once the device is lost (destroyed, driver reset, GPU removed): the context
    /// cannot come back, so every later call fails at once; make a new `Context` to go on.
    pub fn check_lost(&self) -> Result<()> {
        match &*self.lost.lock().unwrap_or_else(|e| e.into_inner()) {
            Some(reason) => Err(Error::gpu(
                "device lost (make a new Context to go on)",
                reason,
            )),
            None => Ok(()),
        }
    }
}

impl std::fmt::Debug for Context {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Context({})", self.summary)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f16_on_an_adapter_without_shader_f16_is_refused_by_name() {
        let gl = AdapterSummary {
            name: "llvmpipe (LLVM 15.0.6, 256 bits)".into(),
            backend: wgpu::Backend::Gl,
            device_type: wgpu::DeviceType::Cpu,
            driver: String::new(),
            driver_info: String::new(),
            subgroup_sizes: (8, 8),
        };
        let e = check_precision(Precision::F16, wgpu::Features::empty(), &gl)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("SHADER_F16") && e.contains("llvmpipe") && e.contains("Gl"),
            "{e}"
        );
        assert!(check_precision(Precision::F32, wgpu::Features::empty(), &gl).is_ok());
        assert!(check_precision(Precision::F16, wgpu::Features::SHADER_F16, &gl).is_ok());
    }
}
