//! `Context`: one adapter's device and queue, the pipeline cache, the buffer pool, and the
//! open command encoder into which every op records its dispatches until a submit.

use std::collections::BTreeMap;
use std::num::NonZeroU64;
use std::sync::{Arc, Mutex};

use super::adapter::{AdapterChoice, AdapterSummary, OPTIONAL_FEATURES};
use super::family::{KernelChoice, KernelFamily};
use super::pipeline::{Kernel, PipelineCache};
use super::pool::{BufferPool, PoolStats, PooledBuffer, Reuse};
use super::precision::Precision;
use crate::error::{Error, Result};

/// Usage of every tensor buffer: bound as storage, filled by the queue or by copies, read back.
pub(crate) const STORAGE_USAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    .union(wgpu::BufferUsages::COPY_DST)
    .union(wgpu::BufferUsages::COPY_SRC);

#[derive(Default)]
struct Recorder {
    encoder: Option<wgpu::CommandEncoder>,
    /// Uniform buffers written by the queue for dispatches in the open encoder: they must not
    /// be rewritten before that encoder is submitted.
    keep_alive: Vec<PooledBuffer>,
}

/// One storage binding of a dispatch: a buffer, the bytes bound from its start, and the
/// precision of the tensor it holds (`None` for words that are no tensor's: the unused
/// binding, the poison fill, a kernel's fixed-f32 input).
#[derive(Clone, Copy, Debug)]
pub struct Binding<'a> {
    pub buffer: &'a wgpu::Buffer,
    /// Where the bound range starts (a multiple of the adapter's storage offset alignment).
    pub offset: u64,
    pub bytes: u64,
    pub precision: Option<Precision>,
}

impl<'a> Binding<'a> {
    /// A binding of raw words, whatever the precision the kernel runs in.
    pub fn raw(buffer: &'a wgpu::Buffer, bytes: u64) -> Self {
        Self {
            buffer,
            offset: 0,
            bytes,
            precision: None,
        }
    }
}

/// How to open a context beyond the adapter: which kernel family runs and how tensors are
/// stored. The default is the adapter type's family, f32.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DeviceOptions {
    pub kernels: KernelChoice,
    pub precision: Precision,
}

impl DeviceOptions {
    /// `MMGCN_KERNELS` and `MMGCN_PRECISION` where set, else the defaults.
    pub fn from_env() -> Result<Self> {
        Ok(Self {
            kernels: KernelChoice::from_env()?.unwrap_or_default(),
            precision: Precision::from_env()?.unwrap_or_default(),
        })
    }
}

/// Counters over a context's life.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DeviceStats {
    pub pool: PoolStats,
    pub pipelines: usize,
    pub dispatches: u64,
    pub submits: u64,
    /// FLOPs recorded by the conv and graph kernels (2 per multiply-add; elementwise ops,
    /// pooling and copies not counted).
    pub flops: u64,
    /// The sizes of every dispatch's storage bindings, summed: an upper bound of the bytes the
    /// kernels read and write (a binding is counted whole, once per dispatch).
    pub bytes_bound: u64,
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
    summary: AdapterSummary,
    reason: String,
    family: KernelFamily,
    precision: Precision,
    device: wgpu::Device,
    queue: wgpu::Queue,
    features: wgpu::Features,
    limits: wgpu::Limits,
    /// The cooperative-matrix (tensor core) configurations the adapter reports.
    cooperative_matrices: Vec<wgpu::CooperativeMatrixProperties>,
    pipelines: PipelineCache,
    pool: Arc<BufferPool>,
    recorder: Mutex<Recorder>,
    counters: Mutex<(u64, u64)>,
    flops: std::sync::atomic::AtomicU64,
    bytes_bound: std::sync::atomic::AtomicU64,
    errors: Arc<Mutex<Vec<String>>>,
    /// Why the device was lost, once it is.
    lost: Arc<Mutex<Option<String>>>,
    dummy: PooledBuffer,
    poison: std::sync::atomic::AtomicBool,
    /// A lower storage-binding limit than the adapter's, when set (0: none).
    binding_cap: std::sync::atomic::AtomicU64,
    /// Loop iterations one invocation may run in all (see [`Context::loop_budget`]); 0: none.
    loop_budget: std::sync::atomic::AtomicU64,
    /// Per-kernel (dispatches, wall time) when profiling; `None` when not.
    profile: Mutex<Option<BTreeMap<&'static str, KernelTime>>>,
}

/// What profiling measured for one kernel.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct KernelTime {
    pub dispatches: u64,
    pub seconds: f64,
}

/// llvmpipe (lavapipe's compiler, gallivm) gives every shader invocation one loop counter
/// shared by all of its loops, starting at 65,535 (`LP_MAX_TGSI_LOOP_ITERATIONS`) and taken
/// down by each iteration of any loop; at zero every loop exits early, silently. SIMD lanes
/// that branch apart run both branches' loops, so those count together too. Measured here:
/// a loop of 100,000 iterations stops at 65,535; nested loops stop at the same total.
pub const LLVMPIPE_LOOP_ITERATIONS: u64 = 65_535;

/// The budget the ops plan for on such adapters: llvmpipe's counter less a margin for loops
/// the shader compilers may add that the ops' own counts leave out.
pub const SOFTWARE_LOOP_BUDGET: u64 = LLVMPIPE_LOOP_ITERATIONS - 4_096;

/// The loop budget of an adapter: llvmpipe's counter on CPU-type adapters (Mesa's lavapipe;
/// other software Vulkan drivers are treated alike, to be safe), none on hardware.
fn loop_budget_of(summary: &AdapterSummary) -> u64 {
    let software = summary.device_type == wgpu::DeviceType::Cpu
        || summary.name.contains("llvmpipe")
        || summary.driver.contains("llvmpipe");
    if software { SOFTWARE_LOOP_BUDGET } else { 0 }
}

/// The one precision of the tensors among `storage`, `None` when none is a tensor; an error
/// naming the kernel when they differ (an op must not read an f32 tensor as f16).
fn binding_precision(kernel: &Kernel, storage: &[Binding<'_>]) -> Result<Option<Precision>> {
    let mut found: Option<Precision> = None;
    for p in storage.iter().filter_map(|b| b.precision) {
        match found {
            Some(q) if q != p => {
                return Err(Error::Invalid {
                    what: kernel.file(),
                    message: format!(
                        "expected every tensor bound in one precision; found {q} and {p} (an f32 \
                         input in an f16 context must be converted first: Backend::to_storage)"
                    ),
                });
            }
            _ => found = Some(p),
        }
    }
    Ok(found)
}

/// An error unless an adapter of `features` can store `precision` (f16 needs SHADER_F16).
fn check_precision(
    precision: Precision,
    features: wgpu::Features,
    adapter: &AdapterSummary,
) -> Result<()> {
    if precision == Precision::F16 && !features.contains(wgpu::Features::SHADER_F16) {
        return Err(Error::Invalid {
            what: "precision f16".into(),
            message: format!(
                "expected an adapter with the SHADER_F16 feature; {} ({:?}) lacks it \
                 (`mmgcn info` lists each adapter's features); use f32 storage on it",
                adapter.name, adapter.backend
            ),
        });
    }
    Ok(())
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
                precision: Precision::F32,
            },
        )
    }

    /// [`Context::new`] with the kernel family and storage precision of `options`. f16 on an
    /// adapter without `SHADER_F16` is an error naming the adapter, never a silent f32.
    pub fn with_options(choice: &AdapterChoice, options: DeviceOptions) -> Result<Self> {
        let DeviceOptions { kernels, precision } = options;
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
        let features = adapter.features() & OPTIONAL_FEATURES;
        check_precision(precision, features, &summary)?;
        let limits = adapter.limits();
        let cooperative_matrices = adapter.cooperative_matrix_properties();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("mmgcn"),
            required_features: features,
            required_limits: limits.clone(),
            default_queue: wgpu::QueueDescriptor {
                label: Some("mmgcn"),
            },
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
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
            family: kernels.resolve(summary.device_type),
            precision,
            summary,
            reason,
            device,
            queue,
            features,
            limits,
            cooperative_matrices,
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

    /// An error unless a workgroup of `invocations` using `bytes` of workgroup memory fits
    /// the adapter's limits (validation does not check the memory; a kernel over it fails
    /// at dispatch, or worse, silently).
    pub fn check_workgroup(&self, op: &'static str, invocations: u32, bytes: u32) -> Result<()> {
        let l = &self.limits;
        let checks = [
            (
                "invocations per workgroup",
                invocations,
                l.max_compute_invocations_per_workgroup,
            ),
            (
                "workgroup storage bytes",
                bytes,
                l.max_compute_workgroup_storage_size,
            ),
        ];
        for (what, needed, limit) in checks {
            if needed > limit {
                return Err(Error::Limit {
                    kind: crate::error::LimitKind::Workgroup,
                    op,
                    what,
                    needed: needed as u64,
                    limit: limit as u64,
                });
            }
        }
        Ok(())
    }

    /// The cooperative-matrix configurations (M x N x K, input and accumulator types) the
    /// adapter reports: tensor cores on NVIDIA through `VK_KHR_cooperative_matrix`, Metal's
    /// simdgroup matrices; none on lavapipe. Reported, not yet used by any kernel.
    pub fn cooperative_matrices(&self) -> &[wgpu::CooperativeMatrixProperties] {
        &self.cooperative_matrices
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

    /// The largest storage binding (one tensor) this context allows: the adapter's limit, or
    /// the cap set by [`Self::cap_binding_size`].
    /// The alignment a storage binding's offset needs on this adapter (bytes).
    pub fn storage_offset_alignment(&self) -> u64 {
        self.limits.min_storage_buffer_offset_alignment as u64
    }

    pub fn max_binding_size(&self) -> u64 {
        match self.binding_cap.load(std::sync::atomic::Ordering::Relaxed) {
            0 => self.limits.max_storage_buffer_binding_size,
            cap => cap.min(self.limits.max_storage_buffer_binding_size),
        }
    }

    /// Behave as an adapter whose storage bindings hold at most `bytes` (e.g. WebGPU's default
    /// 128 MiB on a large GPU), so work that must split to fit can be checked anywhere.
    pub fn cap_binding_size(&self, bytes: u64) {
        self.binding_cap
            .store(bytes, std::sync::atomic::Ordering::Relaxed);
    }

    /// Behave as a device whose buffers hold at most `bytes` (0 lifts the cap; never above
    /// the device's `max_buffer_size`), so that a buffer beyond the limit can be provoked
    /// without allocating one: uploads and op outputs above it are refused with
    /// [`Error::Limit`](crate::Error::Limit), and the context stays usable.
    pub fn cap_buffer_size(&self, bytes: u64) {
        self.pool.cap_buffer_size(bytes);
    }

    /// How many loop iterations (all loops together, every branch counted) one kernel
    /// invocation may run before the adapter cuts its loops short, or `None` where there is no
    /// such limit. Every op counts its kernel's iterations ([`Self::check_loop_trips`]) and
    /// splits its work, or refuses, rather than return a silently truncated sum.
    pub fn loop_budget(&self) -> Option<u64> {
        match self.loop_budget.load(std::sync::atomic::Ordering::Relaxed) {
            0 => None,
            b => Some(b),
        }
    }

    /// Behave as an adapter whose invocations may run at most `trips` loop iterations (lower
    /// than the adapter's own budget only), so that work which splits to fit can be tested at
    /// small sizes.
    pub fn cap_loop_budget(&self, trips: u64) {
        let own = loop_budget_of(&self.summary);
        let cap = if own == 0 { trips } else { trips.min(own) };
        self.loop_budget
            .store(cap, std::sync::atomic::Ordering::Relaxed);
    }

    /// Refuses a dispatch whose invocations would run more than [`Self::loop_budget`] loop
    /// iterations (the op's own count of its kernel's loops).
    pub fn check_loop_trips(&self, op: &'static str, trips: u64) -> Result<()> {
        match self.loop_budget() {
            Some(limit) if trips > limit => Err(Error::Limit {
                kind: crate::error::LimitKind::LoopBudget,
                op,
                what: "loop iterations per kernel invocation",
                needed: trips,
                limit,
            }),
            _ => Ok(()),
        }
    }

    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    pub fn stats(&self) -> DeviceStats {
        let (dispatches, submits) = *self.counters.lock().unwrap_or_else(|e| e.into_inner());
        DeviceStats {
            pool: self.pool.stats(),
            pipelines: self.pipelines.len(),
            dispatches,
            submits,
            flops: self.flops.load(std::sync::atomic::Ordering::Relaxed),
            bytes_bound: self.bytes_bound.load(std::sync::atomic::Ordering::Relaxed),
        }
    }

    /// Counts the FLOPs of a dispatch just recorded (see [`DeviceStats::flops`]).
    pub fn add_flops(&self, flops: u64) {
        self.flops
            .fetch_add(flops, std::sync::atomic::Ordering::Relaxed);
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

    /// Writes `data` at the start of `buffer` through the queue. The buffer must have been
    /// acquired with [`Reuse::ByQueue`].
    pub fn write(&self, buffer: &PooledBuffer, data: &[u8]) {
        self.queue.write_buffer(buffer.buffer(), 0, data);
    }

    /// A buffer bound where a kernel declares a binding that this dispatch does not use
    /// (an absent bias, say).
    pub fn unused_binding(&self) -> Binding<'_> {
        Binding::raw(self.dummy.buffer(), 16)
    }

    /// Splits `groups` workgroups of a 1D kernel over x and y so neither exceeds the
    /// per-dimension limit; the kernel computes `id = gid.x + gid.y * num_workgroups.x * WG`.
    pub fn grid_1d(&self, op: &'static str, groups: u64) -> Result<[u32; 3]> {
        let max = self.limits.max_compute_workgroups_per_dimension as u64;
        let x = groups.min(max).max(1);
        let y = groups.div_ceil(x);
        if y > max {
            return Err(Error::Limit {
                kind: crate::error::LimitKind::Workgroup,
                op,
                what: "workgroups",
                needed: groups,
                limit: max * max,
            });
        }
        Ok([x as u32, y as u32, 1])
    }

    /// Records one dispatch of `kernel` into the open encoder. Binding 0 is `params` as a
    /// uniform (skipped when empty); bindings 1.. are `storage`. The kernel is compiled for
    /// the precision of the tensors bound (one for all, else an error; the context's when
    /// none is a tensor).
    pub fn dispatch(
        &self,
        kernel: &Kernel,
        constants: &[(&'static str, f64)],
        params: &[u8],
        storage: &[Binding<'_>],
        workgroups: [u32; 3],
    ) -> Result<()> {
        let precision = binding_precision(kernel, storage)?.unwrap_or(self.precision);
        let max_binding = self.max_binding_size();
        for &Binding { bytes, .. } in storage {
            if bytes > max_binding {
                return Err(Error::Limit {
                    kind: crate::error::LimitKind::StorageBinding,
                    op: kernel.name,
                    what: "a storage binding",
                    needed: bytes,
                    limit: max_binding,
                });
            }
        }
        let max_groups = self.limits.max_compute_workgroups_per_dimension;
        if let Some(&g) = workgroups.iter().find(|&&g| g > max_groups) {
            return Err(Error::Limit {
                kind: crate::error::LimitKind::Workgroup,
                op: kernel.name,
                what: "workgroups along one dimension",
                needed: g as u64,
                limit: max_groups as u64,
            });
        }
        if workgroups.contains(&0) {
            return Ok(());
        }
        let pipeline = self
            .pipelines
            .get(&self.device, kernel, precision, constants)?;
        let uniform = if params.is_empty() {
            None
        } else {
            let buf = self.pool.acquire(
                params.len() as u64,
                wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                Reuse::ByQueue,
                "params",
            )?;
            self.queue.write_buffer(buf.buffer(), 0, params);
            Some(buf)
        };
        let mut entries = Vec::with_capacity(storage.len() + 1);
        if let Some(u) = &uniform {
            entries.push(wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: u.buffer(),
                    offset: 0,
                    size: NonZeroU64::new(params.len() as u64),
                }),
            });
        }
        for (
            i,
            &Binding {
                buffer,
                offset,
                bytes,
                ..
            },
        ) in storage.iter().enumerate()
        {
            entries.push(wgpu::BindGroupEntry {
                binding: i as u32 + 1,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer,
                    offset,
                    size: NonZeroU64::new(bytes.max(4)),
                }),
            });
        }
        let bind_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(kernel.name),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        });
        let mut rec = self.recorder.lock().unwrap_or_else(|e| e.into_inner());
        let encoder = self.open_encoder(&mut rec);
        {
            // One pass per dispatch: wgpu then orders every dispatch after the writes it reads.
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(kernel.name),
                timestamp_writes: None,
            });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind_group, &[]);
            pass.dispatch_workgroups(workgroups[0], workgroups[1], workgroups[2]);
        }
        rec.keep_alive.extend(uniform);
        self.pool.mark_recorded();
        self.counters.lock().unwrap_or_else(|e| e.into_inner()).0 += 1;
        self.bytes_bound.fetch_add(
            storage.iter().map(|b| b.bytes).sum(),
            std::sync::atomic::Ordering::Relaxed,
        );
        drop(rec);
        self.profile_step(kernel.name)
    }

    /// Profiling: every dispatch (and copy) is submitted and waited for on its own, and its
    /// wall time added to its kernel's total. This serialises the device, so the figures are
    /// each kernel's cost in isolation (plus one submit's overhead, which is what a CPU
    /// adapter pays anyway); turning it on resets the totals.
    pub fn set_profiling(&self, on: bool) -> Result<()> {
        self.wait()?;
        *self.profile.lock().unwrap_or_else(|e| e.into_inner()) = on.then(BTreeMap::new);
        Ok(())
    }

    /// Per-kernel totals since profiling was turned on, slowest first.
    pub fn profile(&self) -> Vec<(&'static str, KernelTime)> {
        let guard = self.profile.lock().unwrap_or_else(|e| e.into_inner());
        let mut v: Vec<_> = guard.iter().flatten().map(|(k, t)| (*k, *t)).collect();
        v.sort_by(|a, b| b.1.seconds.total_cmp(&a.1.seconds));
        v
    }

    fn profile_step(&self, name: &'static str) -> Result<()> {
        if self
            .profile
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .is_none()
        {
            return Ok(());
        }
        let t0 = std::time::Instant::now();
        self.wait()?;
        let seconds = t0.elapsed().as_secs_f64();
        let mut guard = self.profile.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(entry) = guard.as_mut().map(|m| m.entry(name).or_default()) {
            entry.dispatches += 1;
            entry.seconds += seconds;
        }
        Ok(())
    }

    /// The open encoder, created at the first command after a submit.
    fn open_encoder<'a>(&self, rec: &'a mut Recorder) -> &'a mut wgpu::CommandEncoder {
        rec.encoder.get_or_insert_with(|| {
            self.device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("forward"),
                })
        })
    }

    /// Records a buffer-to-buffer copy into the open encoder.
    pub fn copy(
        &self,
        src: &wgpu::Buffer,
        src_offset: u64,
        dst: &wgpu::Buffer,
        dst_offset: u64,
        bytes: u64,
    ) {
        let mut rec = self.recorder.lock().unwrap_or_else(|e| e.into_inner());
        let encoder = self.open_encoder(&mut rec);
        encoder.copy_buffer_to_buffer(src, src_offset, dst, dst_offset, bytes);
        self.pool.mark_recorded();
    }

    /// Submits the open encoder, if anything was recorded.
    pub fn submit(&self) -> Result<()> {
        let mut rec = self.recorder.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(encoder) = rec.encoder.take() {
            self.queue.submit([encoder.finish()]);
            // Released before the epoch moves on: their last use is in this submit.
            rec.keep_alive.clear();
            self.pool.mark_submitted();
            self.counters.lock().unwrap_or_else(|e| e.into_inner()).1 += 1;
        }
        drop(rec);
        self.take_errors()
    }

    /// Submits what is recorded, then copies the first `bytes` of `buffer` back to the host.
    pub fn read(&self, buffer: &wgpu::Buffer, bytes: u64) -> Result<Vec<u8>> {
        self.read_at(buffer, 0, bytes)
    }

    /// [`Self::read`] of the `bytes` from `offset` (both multiples of 4).
    pub fn read_at(&self, buffer: &wgpu::Buffer, offset: u64, bytes: u64) -> Result<Vec<u8>> {
        let staging = self.pool.acquire(
            bytes,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            Reuse::InEncoder,
            "readback",
        )?;
        self.copy(buffer, offset, staging.buffer(), 0, bytes);
        self.submit()?;
        let slice = staging.buffer().slice(..bytes);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::gpu("waiting for the GPU", e))?;
        rx.recv()
            .map_err(|e| Error::gpu("reading back a buffer", e))?
            .map_err(|e| Error::gpu("mapping a readback buffer", e))?;
        let data = slice
            .get_mapped_range()
            .map_err(|e| Error::gpu("mapping a readback buffer", e))?
            .to_vec();
        staging.buffer().unmap();
        self.take_errors()?;
        Ok(data)
    }

    /// Waits until the device has finished all submitted work.
    pub fn wait(&self) -> Result<()> {
        self.submit()?;
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::gpu("waiting for the GPU", e))?;
        self.take_errors()
    }

    fn take_errors(&self) -> Result<()> {
        self.check_lost()?;
        let mut errs = self.errors.lock().unwrap_or_else(|e| e.into_inner());
        if errs.is_empty() {
            return Ok(());
        }
        let message = errs.drain(..).collect::<Vec<_>>().join("; ");
        Err(Error::gpu("device", message))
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
