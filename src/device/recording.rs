//! Recording work into a context's one open encoder, submitting it and reading back: the
//! part of a [`Context`](super::Context) that owns the device, the queue, the buffer pool,
//! the pipelines and the counters.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use super::binding::Binding;
use super::counters::{Counters, DeviceStats, KernelTime};
use super::params::Overrides;
use super::pipeline::{Kernel, PipelineCache};
use super::pool::{BufferPool, PooledBuffer, Reuse};
use super::precision::Precision;
use super::timestamps::{TimestampLog, dispatch_seconds};
use crate::error::{Error, Result};
use std::num::NonZeroU64;

/// Usage of every tensor buffer: bound as storage, filled by the queue or by copies, read back.
pub(crate) const STORAGE_USAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    .union(wgpu::BufferUsages::COPY_DST)
    .union(wgpu::BufferUsages::COPY_SRC);

#[derive(Default)]
struct OpenEncoder {
    encoder: Option<wgpu::CommandEncoder>,
    /// Uniform buffers written by the queue for dispatches in the open encoder: they must not
    /// be rewritten before that encoder is submitted.
    keep_alive: Vec<PooledBuffer>,
}

/// The device and queue, what is recorded and not yet submitted, and what that costs.
pub(super) struct Recording {
    pub(super) device: wgpu::Device,
    pub(super) queue: wgpu::Queue,
    pub(super) pipelines: PipelineCache,
    pub(super) pool: Arc<BufferPool>,
    open: Mutex<OpenEncoder>,
    counters: Counters,
    errors: Arc<Mutex<Vec<String>>>,
    /// Why the device was lost, once it is.
    lost: Arc<Mutex<Option<String>>>,
    dummy: PooledBuffer,
    poison: AtomicBool,
    /// Open while a measurement logs each dispatch's GPU timestamps.
    timestamps: Mutex<Option<TimestampLog>>,
}

impl Recording {
    /// Takes `device` and `queue` over: their errors become results (wgpu's default
    /// handler panics), a lost device a lasting error.
    pub(super) fn new(device: wgpu::Device, queue: wgpu::Queue, max_buffer: u64) -> Result<Self> {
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
        let pool = BufferPool::new(device.clone(), max_buffer);
        let dummy = pool.acquire(16, STORAGE_USAGE, Reuse::ByQueue, "unused binding")?;
        Ok(Self {
            device,
            queue,
            pipelines: PipelineCache::default(),
            pool,
            open: Mutex::new(OpenEncoder::default()),
            counters: Counters::default(),
            errors,
            lost,
            dummy,
            poison: AtomicBool::new(false),
            timestamps: Mutex::new(None),
        })
    }

    pub(super) fn set_poison(&self, on: bool) {
        self.poison.store(on, Ordering::Relaxed);
    }

    pub(super) fn poisons(&self) -> bool {
        self.poison.load(Ordering::Relaxed)
    }

    pub(super) fn storage_buffer(&self, bytes: u64, reuse: Reuse) -> Result<PooledBuffer> {
        self.check_lost()?;
        self.pool.acquire(bytes, STORAGE_USAGE, reuse, "tensor")
    }

    pub(super) fn check_lost(&self) -> Result<()> {
        match &*self.lost.lock().unwrap_or_else(|e| e.into_inner()) {
            Some(reason) => Err(Error::gpu(
                "device lost (make a new Context to go on)",
                reason,
            )),
            None => Ok(()),
        }
    }

    pub(super) fn stats(&self) -> DeviceStats {
        self.counters
            .snapshot(self.pool.stats(), self.pipelines.len())
    }

    pub(super) fn add_flops(&self, flops: u64) {
        self.counters.add_flops(flops);
    }

    pub(super) fn set_profiling(&self, on: bool) -> Result<()> {
        self.wait()?;
        self.counters.set_profiling(on);
        Ok(())
    }

    pub(super) fn profile(&self) -> Vec<(&'static str, KernelTime)> {
        self.counters.profile()
    }

    /// When profiling, waits for `name`'s dispatch and adds its wall time.
    fn profile_step(&self, name: &'static str) -> Result<()> {
        if !self.counters.profiling() {
            return Ok(());
        }
        let t0 = std::time::Instant::now();
        self.wait()?;
        self.counters.add_time(name, t0.elapsed().as_secs_f64());
        Ok(())
    }

    /// Writes `data` at the start of `buffer` through the queue. The buffer must have been
    /// acquired with [`Reuse::ByQueue`].
    pub(super) fn write(&self, buffer: &PooledBuffer, data: &[u8]) {
        self.queue.write_buffer(buffer.buffer(), 0, data);
    }

    /// A buffer bound where a kernel declares a binding that this dispatch does not use
    /// (an absent bias, say).
    pub(super) fn unused_binding(&self) -> Binding<'_> {
        Binding::raw(self.dummy.buffer(), 16)
    }
    /// Records one dispatch of `kernel`, compiled for `precision`, into the open encoder
    /// (the context has checked it against the adapter's limits). Binding 0 is `params` as a
    /// uniform (skipped when empty); bindings 1.. are `storage`.
    pub(super) fn dispatch(
        &self,
        kernel: &Kernel,
        precision: Precision,
        constants: &Overrides,
        params: &[u8],
        storage: &[Binding<'_>],
        workgroups: [u32; 3],
    ) -> Result<()> {
        if workgroups.contains(&0) {
            return Ok(());
        }
        let pipeline = self
            .pipelines
            .get(&self.device, kernel, precision, constants.as_slice())?;
        let uniform = self.uniform(params)?;
        let bind_group = self.bind_group(kernel, &pipeline, uniform.as_ref(), params, storage);
        let mut rec = self.open.lock().unwrap_or_else(|e| e.into_inner());
        let encoder = self.open_encoder(&mut rec);
        {
            let mut log = self.timestamps.lock().unwrap_or_else(|e| e.into_inner());
            // One pass per dispatch: wgpu then orders every dispatch after the writes it reads.
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(kernel.name),
                timestamp_writes: log.as_mut().and_then(TimestampLog::next_writes),
            });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind_group, &[]);
            pass.dispatch_workgroups(workgroups[0], workgroups[1], workgroups[2]);
        }
        rec.keep_alive.extend(uniform);
        self.pool.mark_recorded();
        drop(rec);
        self.counters.count_dispatch(storage);
        self.profile_step(kernel.name)
    }

    /// `params` in a uniform buffer the queue fills (`None` when empty).
    fn uniform(&self, params: &[u8]) -> Result<Option<PooledBuffer>> {
        if params.is_empty() {
            return Ok(None);
        }
        let buf = self.pool.acquire(
            params.len() as u64,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            Reuse::ByQueue,
            "params",
        )?;
        self.queue.write_buffer(buf.buffer(), 0, params);
        Ok(Some(buf))
    }

    /// The bind group of one dispatch: the uniform at binding 0, `storage` from 1 on.
    fn bind_group(
        &self,
        kernel: &Kernel,
        pipeline: &wgpu::ComputePipeline,
        uniform: Option<&PooledBuffer>,
        params: &[u8],
        storage: &[Binding<'_>],
    ) -> wgpu::BindGroup {
        let mut entries = Vec::with_capacity(storage.len() + 1);
        if let Some(u) = uniform {
            entries.push(wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: u.buffer(),
                    offset: 0,
                    size: NonZeroU64::new(params.len() as u64),
                }),
            });
        }
        for (i, b) in storage.iter().enumerate() {
            entries.push(wgpu::BindGroupEntry {
                binding: i as u32 + 1,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: b.buffer,
                    offset: b.offset,
                    size: NonZeroU64::new(b.bytes.max(4)),
                }),
            });
        }
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(kernel.name),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        })
    }

    /// The open encoder, created at the first command after a submit.
    fn open_encoder<'a>(&self, rec: &'a mut OpenEncoder) -> &'a mut wgpu::CommandEncoder {
        rec.encoder.get_or_insert_with(|| {
            self.device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("forward"),
                })
        })
    }

    /// Records a buffer-to-buffer copy into the open encoder.
    pub(super) fn copy(
        &self,
        src: &wgpu::Buffer,
        src_offset: u64,
        dst: &wgpu::Buffer,
        dst_offset: u64,
        bytes: u64,
    ) {
        let mut rec = self.open.lock().unwrap_or_else(|e| e.into_inner());
        let encoder = self.open_encoder(&mut rec);
        encoder.copy_buffer_to_buffer(src, src_offset, dst, dst_offset, bytes);
        self.pool.mark_recorded();
    }

    /// Submits the open encoder, if anything was recorded.
    pub(super) fn submit(&self) -> Result<()> {
        let mut rec = self.open.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(encoder) = rec.encoder.take() {
            self.queue.submit([encoder.finish()]);
            // Released before the epoch moves on: their last use is in this submit.
            rec.keep_alive.clear();
            self.pool.mark_submitted();
            self.counters.count_submit();
        }
        drop(rec);
        self.take_errors()
    }

    /// Submits what is recorded, then copies the `bytes` of `buffer` from `offset` (both
    /// multiples of 4) back to the host.
    pub(super) fn read_at(
        &self,
        buffer: &wgpu::Buffer,
        offset: u64,
        bytes: u64,
    ) -> Result<Vec<u8>> {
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

    /// Starts logging the GPU timestamps of the next `dispatches` dispatches (the caller has
    /// checked the device has `TIMESTAMP_QUERY`); what was recorded before is submitted first.
    pub(super) fn start_timestamps(&self, dispatches: u32) -> Result<()> {
        self.wait()?;
        let log = TimestampLog::new(&self.device, dispatches);
        *self.timestamps.lock().unwrap_or_else(|e| e.into_inner()) = Some(log);
        Ok(())
    }

    /// Stops the log and reads it back: seconds on the GPU of each dispatch logged, in order
    /// (empty when no log was open).
    pub(super) fn finish_timestamps(&self) -> Result<Vec<f64>> {
        let Some(log) = self
            .timestamps
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take()
        else {
            return Ok(Vec::new());
        };
        let (set, written) = log.written();
        if written == 0 {
            return Ok(Vec::new());
        }
        let bytes = written as u64 * 8;
        let resolved = self.pool.acquire(
            bytes,
            wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
            Reuse::InEncoder,
            "timestamps",
        )?;
        {
            let mut rec = self.open.lock().unwrap_or_else(|e| e.into_inner());
            let encoder = self.open_encoder(&mut rec);
            encoder.resolve_query_set(set, 0..written, resolved.buffer(), 0);
            self.pool.mark_recorded();
        }
        let raw = self.read_at(resolved.buffer(), 0, bytes)?;
        let ticks: Vec<u64> = bytemuck::pod_collect_to_vec(&raw);
        Ok(dispatch_seconds(&ticks, self.queue.get_timestamp_period()))
    }

    /// Waits until the device has finished all submitted work.
    pub(super) fn wait(&self) -> Result<()> {
        self.submit()?;
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::gpu("waiting for the GPU", e))?;
        self.take_errors()
    }

    pub(super) fn take_errors(&self) -> Result<()> {
        self.check_lost()?;
        let mut errs = self.errors.lock().unwrap_or_else(|e| e.into_inner());
        if errs.is_empty() {
            return Ok(());
        }
        let message = errs.drain(..).collect::<Vec<_>>().join("; ");
        Err(Error::gpu("device", message))
    }
}
