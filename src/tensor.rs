//! Device tensors: a pooled storage buffer and a shape (f32, row-major).

use std::sync::Arc;

use mmgcn_reference::HostTensor;

use crate::device::{Context, Kernel, PooledBuffer, Reuse};
use crate::error::{Error, Result};

const FILL: Kernel = Kernel {
    name: "fill",
    source: include_str!("../kernels/fill.wgsl"),
    entry: "main",
};

/// An f32 tensor in device memory. Cloning shares the buffer; ops never write their inputs.
#[derive(Clone)]
pub struct GpuTensor {
    buffer: Arc<PooledBuffer>,
    shape: Vec<usize>,
}

fn check_shape(op: &'static str, shape: &[usize]) -> Result<usize> {
    if shape.is_empty() || shape.contains(&0) {
        return Err(Error::shape(
            op,
            "a shape with no zero-sized dimension",
            format!("{shape:?}"),
        ));
    }
    Ok(shape.iter().product())
}

/// Every tensor is bound whole as a storage buffer: refuse one the adapter cannot bind.
fn check_binding(ctx: &Context, op: &'static str, numel: usize) -> Result<()> {
    let bytes = numel as u64 * 4;
    let limit = ctx.max_binding_size();
    if bytes > limit {
        return Err(Error::Limit {
            op,
            what: "a storage binding (one tensor)",
            needed: bytes,
            limit,
        });
    }
    Ok(())
}

impl GpuTensor {
    /// Copies a host tensor to the device.
    pub fn upload(ctx: &Context, host: &HostTensor) -> Result<Self> {
        check_shape("upload", host.shape())?;
        check_binding(ctx, "upload", host.numel())?;
        let buffer = ctx.storage_buffer(host.numel() as u64 * 4, Reuse::ByQueue)?;
        ctx.write(&buffer, bytemuck::cast_slice(host.data()));
        Ok(Self {
            buffer: Arc::new(buffer),
            shape: host.shape().to_vec(),
        })
    }

    /// An uninitialised tensor for a kernel to write. When the context poisons outputs (tests
    /// do), it is first filled with NaN so that an element the kernel skips shows up.
    pub fn uninit(ctx: &Context, op: &'static str, shape: &[usize]) -> Result<Self> {
        let numel = check_shape(op, shape)?;
        check_binding(ctx, op, numel)?;
        let buffer = ctx.storage_buffer(numel as u64 * 4, Reuse::InEncoder)?;
        let t = Self {
            buffer: Arc::new(buffer),
            shape: shape.to_vec(),
        };
        if ctx.poisons_outputs() {
            let groups = ctx.grid_1d(op, (numel as u64).div_ceil(256))?;
            let params = [numel as u32, f32::NAN.to_bits(), 0, 0];
            ctx.dispatch(
                &FILL,
                &[],
                bytemuck::cast_slice(&params),
                &[t.binding()],
                groups,
            )?;
        }
        Ok(t)
    }

    /// Copies the tensor back to the host (submitting whatever is recorded first).
    pub fn download(&self, ctx: &Context) -> Result<HostTensor> {
        let bytes = ctx.read(self.buffer.buffer(), self.bytes())?;
        let data: Vec<f32> = bytemuck::pod_collect_to_vec(&bytes);
        HostTensor::try_new(self.shape.clone(), data).map_err(|m| Error::gpu("download", m))
    }

    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    /// Bytes of data (the buffer may be larger).
    pub fn bytes(&self) -> u64 {
        self.numel() as u64 * 4
    }

    pub fn buffer(&self) -> &wgpu::Buffer {
        self.buffer.buffer()
    }

    /// (buffer, bytes) as [`Context::dispatch`] binds it.
    pub fn binding(&self) -> (&wgpu::Buffer, u64) {
        (self.buffer.buffer(), self.bytes())
    }

    /// The same data under another shape with the same element count.
    pub fn reshape(&self, shape: &[usize]) -> Result<Self> {
        let numel = check_shape("reshape", shape)?;
        if numel != self.numel() {
            return Err(Error::shape(
                "reshape",
                format!("a shape of {} elements", self.numel()),
                format!("{shape:?}"),
            ));
        }
        Ok(Self {
            buffer: Arc::clone(&self.buffer),
            shape: shape.to_vec(),
        })
    }
}

impl std::fmt::Debug for GpuTensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "GpuTensor{:?}", self.shape)
    }
}
