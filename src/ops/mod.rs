//! The ops, one file per family. Each file holds the op's parameters, its shape rules (shared
//! by both executors, so both refuse the same inputs with the same message) and the thin
//! wrapper that records its kernel on a [`Context`](crate::device::Context).

pub mod conv;
pub mod elementwise;
pub mod encoding;
pub mod graph_conv;
pub mod layout;
pub mod normalization;
pub mod pool;
pub mod resize;
pub mod volume;

use crate::device::{Context, Kernel};
use crate::error::{Error, Result};

/// What follows an op's sum, fused into its kernel.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Activation {
    #[default]
    None,
    Relu,
}

impl Activation {
    pub(crate) fn is_relu(self) -> bool {
        self == Self::Relu
    }
}

/// `shape` as `(N, C, T, V)`, or an error naming the op and the argument.
pub(crate) fn nctv(op: &'static str, what: &str, shape: &[usize]) -> Result<[usize; 4]> {
    match *shape {
        [n, c, t, v] if n * c * t * v > 0 => Ok([n, c, t, v]),
        _ => Err(Error::shape(
            op,
            format!("{what} of shape (N, C, T, V) with no zero dimension"),
            format!("{shape:?}"),
        )),
    }
}

/// Checks that an optional tensor has exactly `want`.
pub(crate) fn expect_shape(
    op: &'static str,
    what: &str,
    found: Option<&[usize]>,
    want: &[usize],
) -> Result<()> {
    match found {
        Some(s) if s != want => Err(Error::shape(
            op,
            format!("{what} of shape {want:?}"),
            format!("{s:?}"),
        )),
        _ => Ok(()),
    }
}

/// `v` as a u32 kernel parameter, or a limit error naming it.
pub(crate) fn u32_of(op: &'static str, what: &'static str, v: usize) -> Result<u32> {
    u32::try_from(v).map_err(|_| Error::Limit {
        op,
        what,
        needed: v as u64,
        limit: u32::MAX as u64,
    })
}

/// Records a kernel that runs one invocation per element of a `len`-element index space, 256
/// per workgroup, the index split over x and y (`id = gid.x + gid.y * num_workgroups.x * 256`).
/// `params` are the uniform's u32 fields after `len` (padded to 16 bytes here); `bindings`
/// are the storage buffers from binding 1 on, the output last.
pub(crate) fn dispatch_elements(
    ctx: &Context,
    kernel: &Kernel,
    constants: &[(&'static str, f64)],
    len: usize,
    params: &[usize],
    bindings: &[(&wgpu::Buffer, u64)],
) -> Result<()> {
    let mut all = vec![u32_of(kernel.name, "elements", len)?];
    for &p in params {
        all.push(u32_of(kernel.name, "a size parameter", p)?);
    }
    all.resize(all.len().div_ceil(4) * 4, 0);
    ctx.dispatch(
        kernel,
        constants,
        bytemuck::cast_slice(&all),
        bindings,
        ctx.grid_1d(kernel.name, (len as u64).div_ceil(256))?,
    )
}
