//! Device tensors: a pooled storage buffer and a shape (row-major), stored in the context's
//! precision (f32, or f16 where the context was opened so).

use std::sync::Arc;

use mmgcn_reference::HostTensor;

use crate::device::kernel;
use crate::device::{Binding, Context, Kernel, PooledBuffer, Precision, Reuse};
use crate::error::{Error, Result};

crate::device::params::kernel_params! {
    /// `kernels/shared/fill.wgsl`: `len` words of `value_bits`.
    FillParams ["shared/fill"] {
        len: u32, value_bits: u32, _pad0: u32, _pad1: u32,
    }
}

const FILL: Kernel = kernel!(fill);

/// A tensor in device memory, its elements in its context's [`Precision`] (kernels read and
/// write f32 values either way). Cloning shares the buffer; ops never write their inputs.
#[derive(Clone)]
pub struct GpuTensor {
    buffer: Arc<PooledBuffer>,
    /// Where the tensor starts in the buffer: 0, or a channel window's byte offset (a view
    /// made by [`GpuTensor::channel_window`]).
    offset: u64,
    shape: Vec<usize>,
    precision: Precision,
}

/// Every tensor is bound whole as a storage buffer: refuse one the adapter cannot bind.
fn check_binding_as(
    ctx: &Context,
    op: &'static str,
    numel: usize,
    precision: Precision,
) -> Result<u64> {
    let bytes = precision.tensor_bytes(numel);
    let limit = ctx.max_binding_size();
    if bytes > limit {
        return Err(Error::Limit {
            kind: crate::error::LimitKind::StorageBinding,
            op,
            what: "a storage binding (one tensor)",
            needed: bytes,
            limit,
        });
    }
    Ok(bytes)
}

impl GpuTensor {
    /// Copies a host tensor to the device (rounded to f16 in an f16 context).
    pub fn upload(ctx: &Context, host: &HostTensor) -> Result<Self> {
        Self::upload_as(ctx, host, ctx.precision())
    }

    /// Copies a host tensor to the device, stored in `precision` whatever the context's
    /// (f32 for the few inputs whose precision matters in an f16 context).
    pub fn upload_as(ctx: &Context, host: &HostTensor, precision: Precision) -> Result<Self> {
        crate::ops::tensor_shape("upload", host.shape())?;
        let bytes = check_binding_as(ctx, "upload", host.numel(), precision)?;
        let buffer = ctx.storage_buffer(bytes, Reuse::ByQueue)?;
        match precision {
            Precision::F32 => ctx.write(&buffer, bytemuck::cast_slice(host.data())),
            Precision::F16 => ctx.write(&buffer, &precision.encode(host.data())),
        }
        Ok(Self {
            buffer: Arc::new(buffer),
            offset: 0,
            shape: host.shape().to_vec(),
            precision,
        })
    }

    /// An uninitialised tensor for a kernel to write. When the context poisons outputs (tests
    /// do), it is first filled with NaN so that an element the kernel skips shows up.
    pub fn uninit(ctx: &Context, op: &'static str, shape: &[usize]) -> Result<Self> {
        Self::uninit_as(ctx, op, shape, ctx.precision())
    }

    /// [`GpuTensor::uninit`] stored in `precision` (an op on f32 tensors in an f16 context
    /// writes f32).
    pub fn uninit_as(
        ctx: &Context,
        op: &'static str,
        shape: &[usize],
        precision: Precision,
    ) -> Result<Self> {
        let numel = crate::ops::tensor_shape(op, shape)?;
        let bytes = check_binding_as(ctx, op, numel, precision)?;
        let buffer = ctx.storage_buffer(bytes, Reuse::InEncoder)?;
        let t = Self {
            buffer: Arc::new(buffer),
            offset: 0,
            shape: shape.to_vec(),
            precision,
        };
        if ctx.poisons_outputs() {
            let words = bytes / 4;
            let groups = ctx.grid_1d(op, words.div_ceil(256))?;
            let params = FillParams {
                len: words as u32,
                value_bits: t.precision.nan_word(),
                ..Default::default()
            };
            ctx.dispatch(
                &FILL,
                &crate::device::Overrides::new(),
                bytemuck::bytes_of(&params),
                &[t.raw_binding()],
                groups,
            )?;
        }
        Ok(t)
    }

    /// Copies the tensor back to the host (submitting whatever is recorded first).
    pub fn download(&self, ctx: &Context) -> Result<HostTensor> {
        let bytes = ctx.read_at(self.buffer.buffer(), self.offset, self.bytes())?;
        let data = self.precision.decode(&bytes, self.numel());
        HostTensor::try_new(self.shape.clone(), data).map_err(|m| Error::gpu("download", m))
    }

    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    /// How the elements are stored.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Bytes of data, in whole 4-byte words (the buffer may be larger).
    pub fn bytes(&self) -> u64 {
        self.precision.tensor_bytes(self.numel())
    }

    /// The tensor as [`Context::dispatch`] binds it.
    pub fn binding(&self) -> Binding<'_> {
        Binding {
            buffer: self.buffer.buffer(),
            offset: self.offset,
            bytes: self.bytes(),
            precision: Some(self.precision),
        }
    }

    /// The tensor's words, bound whatever precision the kernel is compiled for.
    pub fn raw_binding(&self) -> Binding<'_> {
        Binding {
            precision: None,
            ..self.binding()
        }
    }

    /// Channels `start .. start + len` of a one-sample tensor (1, C, ...rest) as a view of the
    /// same buffer, no copy: `None` where that range does not start at an offset the adapter
    /// can bind (`alignment` bytes), or the tensor holds more than one sample (its window
    /// is then not contiguous).
    pub fn channel_window(&self, start: usize, len: usize, alignment: u64) -> Option<Self> {
        let rest: usize = self.shape.get(2..)?.iter().product();
        let offset = self.offset + self.precision.element_bytes() * (start * rest) as u64;
        if self.shape[0] != 1 || start + len > self.shape[1] || !offset.is_multiple_of(alignment) {
            return None;
        }
        let mut shape = self.shape.clone();
        shape[1] = len;
        Some(Self {
            buffer: Arc::clone(&self.buffer),
            offset,
            shape,
            precision: self.precision,
        })
    }

    /// The same data under another shape with the same element count.
    pub fn reshape(&self, shape: &[usize]) -> Result<Self> {
        let numel = crate::ops::tensor_shape("reshape", shape)?;
        if numel != self.numel() {
            return Err(Error::shape(
                "reshape",
                format!("a shape of {} elements", self.numel()),
                format!("{shape:?}"),
            ));
        }
        Ok(Self {
            buffer: Arc::clone(&self.buffer),
            offset: self.offset,
            shape: shape.to_vec(),
            precision: self.precision,
        })
    }
}

impl std::fmt::Debug for GpuTensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "GpuTensor{:?}", self.shape)
    }
}
