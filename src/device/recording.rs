//! Recording work into the context's one open encoder, submitting it and reading back.

use super::adapter::AdapterSummary;
use super::context::{Context, Recorder};
use super::family::KernelFamily;
use super::params::Overrides;
use super::pipeline::Kernel;
use super::pool::{PooledBuffer, Reuse};
use super::precision::Precision;
use crate::error::{Error, Result};
use std::num::NonZeroU64;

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

/// The one precision of the tensors among `storage`, `None` when none is a tensor; an error
/// naming the kernel when they differ (an op must not read an f32 tensor as f16).
pub(super) fn binding_precision(
    kernel: &Kernel,
    storage: &[Binding<'_>],
) -> Result<Option<Precision>> {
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
pub(super) fn check_precision(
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

/// The coop families stage their operands in f16 workgroup memory: an adapter without
/// `SHADER_F16` is an error naming it.
pub(super) fn check_coop_f16(
    family: KernelFamily,
    features: wgpu::Features,
    adapter: &AdapterSummary,
) -> Result<()> {
    let coop = matches!(family, KernelFamily::Coop | KernelFamily::CoopEmulated);
    if coop && !features.contains(wgpu::Features::SHADER_F16) {
        return Err(Error::Invalid {
            what: format!("kernel family {family}"),
            message: format!(
                "expected an adapter with the SHADER_F16 feature (the family stages its \
                 operands in f16); {} ({:?}) lacks it",
                adapter.name, adapter.backend
            ),
        });
    }
    Ok(())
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

impl Context {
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
    /// Records one dispatch of `kernel` into the open encoder. Binding 0 is `params` as a
    /// uniform (skipped when empty); bindings 1.. are `storage`. The kernel is compiled for
    /// the precision of the tensors bound (one for all, else an error; the context's when
    /// none is a tensor).
    pub fn dispatch(
        &self,
        kernel: &Kernel,
        constants: &Overrides,
        params: &[u8],
        storage: &[Binding<'_>],
        workgroups: [u32; 3],
    ) -> Result<()> {
        let precision = binding_precision(kernel, storage)?.unwrap_or(self.precision);
        self.check_dispatch(kernel, storage, workgroups)?;
        if workgroups.contains(&0) {
            return Ok(());
        }
        let pipeline = self
            .pipelines
            .get(&self.device, kernel, precision, constants.as_slice())?;
        let uniform = self.uniform(params)?;
        let bind_group = self.bind_group(kernel, &pipeline, uniform.as_ref(), params, storage);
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
        drop(rec);
        self.count_dispatch(storage);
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
    pub(super) fn open_encoder<'a>(&self, rec: &'a mut Recorder) -> &'a mut wgpu::CommandEncoder {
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
