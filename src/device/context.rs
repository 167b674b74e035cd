//! `Context`: one adapter's device and queue, the pipeline cache, the buffer pool, and the
//! open command encoder into which every op records its dispatches until a submit.

use super::adapter::{AdapterChoice, AdapterSummary, OPTIONAL_FEATURES};
use super::binding::{Binding, binding_precision};
use super::counters::{DeviceStats, KernelTime};
use super::family::{CoopSupport, DeviceOptions, KernelFamily};
use super::features::{check_coop_f16, check_precision};
use super::limits::Bounds;
use super::params::Overrides;
use super::pipeline::Kernel;
use super::pool::{PooledBuffer, Reuse};
use super::precision::Precision;
use super::recording::Recording;
use super::tuned::{TuneMode, TunedChoices};
use crate::error::{Error, Result};

/// Device, queue, caches and pools for one adapter.
///
/// `Send + Sync`: one context (and the models loaded on it) may serve forwards from several
/// threads at once (`tests/threads.rs`). Their dispatches interleave in the one open encoder,
/// each thread's in its own order, so every thread gets the logits it would get alone. What is
/// shared: a submit (any thread's download) runs everything recorded so far; profiling and
/// the counters are per context, not per thread; and a device error (validation, out of
/// memory) is reported to whichever thread submits next.
pub struct Context {
    summary: AdapterSummary,
    reason: String,
    family: KernelFamily,
    precision: Precision,
    features: wgpu::Features,
    /// The cooperative-matrix (tensor core) configurations the adapter reports.
    cooperative_matrices: Vec<wgpu::CooperativeMatrixProperties>,
    /// The coop family's self-check, once it has run: `Err` says why the family is off.
    coop_check: std::sync::OnceLock<std::result::Result<(), String>>,
    /// The adapter's limits and the caps set below them (`limits.rs`).
    bounds: Bounds,
    /// Device, queue, pool, pipelines, open encoder and counters (`recording.rs`).
    rec: Recording,
    /// The tuned tilings this context runs (`tuned.rs`; `MMGCN_TUNE`).
    tuned: TunedChoices,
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
    /// type's family ([`KernelChoice::Auto`](super::KernelChoice::Auto)) and f32 ([`DeviceOptions::from_env`]).
    pub fn new(choice: &AdapterChoice) -> Result<Self> {
        Self::with_options(choice, DeviceOptions::from_env()?)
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
        let tune_mode = TuneMode::from_env()?;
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

        let rec = Recording::new(device, queue, limits.max_buffer_size)?;
        let tuned = TunedChoices::new(tune_mode);
        Ok(Self {
            tuned,
            family,
            precision,
            bounds: Bounds::new(limits, &summary),
            summary,
            reason,
            features,
            cooperative_matrices,
            coop_check: std::sync::OnceLock::new(),
            rec,
        })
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
        &self.bounds.limits
    }

    pub fn device(&self) -> &wgpu::Device {
        &self.rec.device
    }

    pub fn queue(&self) -> &wgpu::Queue {
        &self.rec.queue
    }

    /// Names each pipeline on stderr just before it is created
    /// ([`pipeline_label`](crate::device::pipeline_label): kernel, entry point,
    /// precision, override constants), so that what a driver prints while it compiles the
    /// pipeline (RADV's shader statistics) can be told apart. `mmgcn kernels --compile`
    /// turns it on.
    pub fn set_label_pipelines(&self, on: bool) {
        self.rec.pipelines.set_label(on);
    }

    /// Pipelines created so far (one per kernel, entry point, precision and override set).
    pub fn pipelines_created(&self) -> usize {
        self.rec.pipelines.len()
    }

    /// Tests set this so that every kernel output starts as NaN: an element a kernel fails to
    /// write then fails the comparison instead of passing on stale data.
    pub fn set_poison_outputs(&self, on: bool) {
        self.rec.set_poison(on);
    }

    pub fn poisons_outputs(&self) -> bool {
        self.rec.poisons()
    }

    /// A storage buffer of at least `bytes` bytes from the pool.
    pub fn storage_buffer(&self, bytes: u64, reuse: Reuse) -> Result<PooledBuffer> {
        self.rec.storage_buffer(bytes, reuse)
    }

    /// An error once the device is lost (destroyed, driver reset, GPU removed): the context
    /// cannot come back, so every later call fails at once; make a new `Context` to go on.
    pub fn check_lost(&self) -> Result<()> {
        self.rec.check_lost()
    }

    // Recording (`recording.rs`).

    /// Writes `data` at the start of `buffer` through the queue. The buffer must have been
    /// acquired with [`Reuse::ByQueue`].
    pub fn write(&self, buffer: &PooledBuffer, data: &[u8]) {
        self.rec.write(buffer, data)
    }

    /// A buffer bound where a kernel declares a binding that this dispatch does not use
    /// (an absent bias, say).
    pub fn unused_binding(&self) -> Binding<'_> {
        self.rec.unused_binding()
    }

    /// Records one dispatch of `kernel` into the open encoder. Binding 0 is `params` as a
    /// uniform (skipped when empty); bindings 1.. are `storage`. The kernel is compiled for
    /// the precision of the tensors bound (one for all, else an error; the context's when
    /// none is a tensor); a dispatch beyond the adapter's limits is refused.
    pub fn dispatch(
        &self,
        kernel: &Kernel,
        constants: &Overrides,
        params: &[u8],
        storage: &[Binding<'_>],
        workgroups: [u32; 3],
    ) -> Result<()> {
        let precision = binding_precision(kernel, storage)?.unwrap_or(self.precision);
        self.bounds.check_dispatch(kernel, storage, workgroups)?;
        self.rec
            .dispatch(kernel, precision, constants, params, storage, workgroups)
    }

    /// Records a buffer-to-buffer copy into the open encoder.
    pub fn copy(
        &self,
        src: &wgpu::Buffer,
        src_at: u64,
        dst: &wgpu::Buffer,
        dst_at: u64,
        bytes: u64,
    ) {
        self.rec.copy(src, src_at, dst, dst_at, bytes)
    }

    /// Submits the open encoder, if anything was recorded.
    pub fn submit(&self) -> Result<()> {
        self.rec.submit()
    }

    /// Submits what is recorded, then copies the first `bytes` of `buffer` back to the host.
    pub fn read(&self, buffer: &wgpu::Buffer, bytes: u64) -> Result<Vec<u8>> {
        self.rec.read_at(buffer, 0, bytes)
    }

    /// [`Self::read`] of the `bytes` from `offset` (both multiples of 4).
    pub fn read_at(&self, buffer: &wgpu::Buffer, offset: u64, bytes: u64) -> Result<Vec<u8>> {
        self.rec.read_at(buffer, offset, bytes)
    }

    /// Waits until the device has finished all submitted work.
    pub fn wait(&self) -> Result<()> {
        self.rec.wait()
    }

    // Tuning (`tuned.rs`, `timestamps.rs`).

    /// The tuned tilings this context runs, and its tuning mode.
    pub fn tuned(&self) -> &TunedChoices {
        &self.tuned
    }

    /// Whether dispatches can be timed on the GPU (the adapter has `TIMESTAMP_QUERY`).
    pub fn has_timestamps(&self) -> bool {
        self.features.contains(wgpu::Features::TIMESTAMP_QUERY)
    }

    /// Logs the GPU time of each of the next `dispatches` dispatches (what was recorded before
    /// is submitted and waited for first); an error where the adapter has no timestamps.
    pub fn start_timestamps(&self, dispatches: u32) -> Result<()> {
        if !self.has_timestamps() {
            return Err(Error::Invalid {
                what: "GPU timestamps".into(),
                message: format!(
                    "expected an adapter with TIMESTAMP_QUERY; {} has none",
                    self.summary.name
                ),
            });
        }
        self.rec.start_timestamps(dispatches)
    }

    /// Seconds on the GPU of each dispatch logged since [`Context::start_timestamps`].
    pub fn finish_timestamps(&self) -> Result<Vec<f64>> {
        self.rec.finish_timestamps()
    }

    // Counters (`counters.rs`).

    pub fn stats(&self) -> DeviceStats {
        self.rec.stats()
    }

    /// Counts the FLOPs of a dispatch just recorded (see [`DeviceStats::flops`]).
    pub fn add_flops(&self, flops: u64) {
        self.rec.add_flops(flops)
    }

    /// Profiling: every dispatch (and copy) is submitted and waited for on its own, and its
    /// wall time added to its kernel's total. This serialises the device, so the figures are
    /// each kernel's cost in isolation (plus one submit's overhead, which is what a CPU
    /// adapter pays anyway); turning it on resets the totals.
    pub fn set_profiling(&self, on: bool) -> Result<()> {
        self.rec.set_profiling(on)
    }

    /// Per-kernel totals since profiling was turned on, slowest first.
    pub fn profile(&self) -> Vec<(&'static str, KernelTime)> {
        self.rec.profile()
    }

    // Limits (`limits.rs`).

    /// An error unless a workgroup of `invocations` using `bytes` of workgroup memory fits
    /// the adapter's limits (validation does not check the memory; a kernel over it fails
    /// at dispatch, or worse, silently).
    pub fn check_workgroup(&self, op: &'static str, invocations: u32, bytes: u32) -> Result<()> {
        self.bounds.check_workgroup(op, invocations, bytes)
    }

    /// The alignment a storage binding's offset needs on this adapter (bytes).
    pub fn storage_offset_alignment(&self) -> u64 {
        self.bounds.storage_offset_alignment()
    }

    /// The largest storage binding (one tensor) this context allows: the adapter's limit, or
    /// the cap set by [`Self::cap_binding_size`].
    pub fn max_binding_size(&self) -> u64 {
        self.bounds.max_binding_size()
    }

    /// Behave as an adapter whose storage bindings hold at most `bytes` (e.g. WebGPU's default
    /// 128 MiB on a large GPU), so work that must split to fit can be checked anywhere.
    pub fn cap_binding_size(&self, bytes: u64) {
        self.bounds.cap_binding_size(bytes)
    }

    /// Behave as a device whose buffers hold at most `bytes` (0 lifts the cap; never above
    /// the device's `max_buffer_size`), so that a buffer beyond the limit can be provoked
    /// without allocating one: uploads and op outputs above it are refused with
    /// [`Error::Limit`](crate::error::Error::Limit), and the context stays usable.
    pub fn cap_buffer_size(&self, bytes: u64) {
        self.rec.pool.cap_buffer_size(bytes);
    }

    /// How many loop iterations (all loops together, every branch counted) one kernel
    /// invocation may run before the adapter cuts its loops short, or `None` where there is no
    /// such limit. Every op counts its kernel's iterations ([`Self::check_loop_trips`]) and
    /// splits its work, or refuses, rather than return a silently truncated sum.
    pub fn loop_budget(&self) -> Option<u64> {
        self.bounds.loop_budget()
    }

    /// Behave as an adapter whose invocations may run at most `trips` loop iterations (lower
    /// than the adapter's own budget only), so that work which splits to fit can be tested at
    /// small sizes.
    pub fn cap_loop_budget(&self, trips: u64) {
        self.bounds.cap_loop_budget(trips)
    }

    /// Refuses a dispatch whose invocations would run more than [`Self::loop_budget`] loop
    /// iterations (the op's own count of its kernel's loops).
    pub fn check_loop_trips(&self, op: &'static str, trips: u64) -> Result<()> {
        self.bounds.check_loop_trips(op, trips)
    }

    /// Splits `groups` workgroups of a 1D kernel over x and y so neither exceeds the
    /// per-dimension limit; the kernel computes `id = gid.x + gid.y * num_workgroups.x * WG`.
    pub fn grid_1d(&self, op: &'static str, groups: u64) -> Result<[u32; 3]> {
        self.bounds.grid_1d(op, groups)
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
