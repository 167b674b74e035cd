//! Resizes over (T, V): bilinear with align_corners=True (TFGCN, MMGCN) and nearest (PGCN).

use super::nctv;
use crate::error::{Error, Result};

/// How [`Backend::resize`](crate::backend::Backend::resize) samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Resize {
    /// `F.interpolate(mode='nearest')`: source [`nearest_source`].
    Nearest,
    /// `F.interpolate(mode='bilinear', align_corners=True)`: source `dst * (in-1) / (out-1)`.
    BilinearAlignCorners,
}

/// The source index of output `dst` in PyTorch's nearest mode (its `nearest_idx`, the same in
/// its float32 CPU and CUDA kernels): `dst` when the sizes are equal, `dst / 2` when the output
/// is twice the input, else `floor(dst * scale)` with the f32 [`nearest_scale`] and the product
/// in f32, at most `in - 1`. On some sizes that is not `floor(dst * in / out)`: 2 -> 82 takes
/// source 0 for output 41, 6 -> 74 source 2 for output 37.
pub fn nearest_source(dst: usize, input: usize, output: usize) -> usize {
    if output == input {
        dst
    } else if output == 2 * input {
        dst / 2
    } else {
        ((dst as f32 * nearest_scale(input, output)).floor() as usize).min(input - 1)
    }
}

/// `in / out` in f32, the scale of PyTorch's nearest mode.
pub fn nearest_scale(input: usize, output: usize) -> f32 {
    input as f32 / output as f32
}

/// Shape rule of [`Backend::resize`](crate::backend::Backend::resize): x (N, C, T, V) -> (N, C, To, Vo), To, Vo >= 1.
pub fn resize_shape(x: &[usize], out_t: usize, out_v: usize) -> Result<[usize; 4]> {
    let [n, c, _, _] = nctv("resize", "x", x)?;
    if out_t == 0 || out_v == 0 {
        return Err(Error::param(
            "resize",
            format!("output size ({out_t}, {out_v}) has a zero"),
        ));
    }
    Ok([n, c, out_t, out_v])
}
