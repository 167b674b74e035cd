//! The ops, one file per family. Each file holds the op's parameters, its shape rules (shared
//! by both executors, so both refuse the same inputs with the same message) and the thin
//! wrapper that records its kernel on a [`Context`].

pub mod conv;
pub mod convert;
pub mod elementwise;
pub mod encoding;
pub mod graph_conv;
pub mod layout;
pub mod normalization;
pub mod pool;
pub mod resize;
pub mod volume;

use crate::device::{Binding, Context, Kernel};
use crate::error::{Error, Result};
use crate::tensor::GpuTensor;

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
/// A weight or bias as the kernels bind it, `array<Weight>`: f32 in every context (rounding
/// BN-folded weights to f16 costs more than every stored activation together). The models
/// upload their weights in f32; one given in f16 is widened here.
pub(crate) fn weight_f32(ctx: &Context, w: &GpuTensor) -> Result<GpuTensor> {
    convert::to_f32(ctx, w)
}

/// [`weight_f32`] of an optional bias.
pub(crate) fn bias_f32(ctx: &Context, b: Option<&GpuTensor>) -> Result<Option<GpuTensor>> {
    b.map(|b| weight_f32(ctx, b)).transpose()
}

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
/// Loop iterations one invocation runs through nested loops of `counts` iterations each
/// (outermost first), as llvmpipe's loop counter sees them: every loop also pays one trip for
/// the test that ends it, so a loop of n iterations costs n + 1 each time it is entered.
pub(crate) fn nested_loop_trips(counts: &[u64]) -> u64 {
    let mut entered = 1u64;
    let mut trips = 0u64;
    for &n in counts {
        trips = trips.saturating_add(entered.saturating_mul(n + 1));
        entered = entered.saturating_mul(n);
    }
    trips
}

/// Splits a reduction of `len` terms into the fewest equal ranges whose kernel invocations
/// stay within the adapter's loop budget, `trips(range length)` being an invocation's loop
/// iterations; one range where there is no budget; an error when one term is beyond it.
pub(crate) fn split_reduction(
    ctx: &Context,
    op: &'static str,
    len: usize,
    trips: impl Fn(usize) -> u64,
) -> Result<Vec<(usize, usize)>> {
    let Some(budget) = ctx.loop_budget() else {
        return Ok(vec![(0, len)]);
    };
    let per = if trips(len) <= budget {
        len
    } else {
        // The count grows with the range: bisect for the longest that fits.
        let (mut lo, mut hi) = (1usize, len);
        while lo < hi {
            let mid = lo + (hi - lo).div_ceil(2);
            if trips(mid) <= budget {
                lo = mid
            } else {
                hi = mid - 1
            }
        }
        lo
    };
    ctx.check_loop_trips(op, trips(per))?;
    let count = len.div_ceil(per);
    let size = len.div_ceil(count);
    Ok((0..count)
        .map(|i| (i * size, ((i + 1) * size).min(len)))
        .filter(|(lo, hi)| lo < hi)
        .collect())
}

pub(crate) fn u32_of(op: &'static str, what: &'static str, v: usize) -> Result<u32> {
    u32::try_from(v).map_err(|_| Error::Limit {
        kind: crate::error::LimitKind::U32,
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
    bindings: &[Binding<'_>],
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
