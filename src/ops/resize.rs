//! Resizes over (T, V): bilinear with align_corners=True (TFGCN, MMGCN) and nearest (PGCN).

use super::nctv;
use crate::error::{Error, Result};

/// How [`Backend::resize`](crate::backend::Backend::resize) samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Resize {
    /// `F.interpolate(mode='nearest')`: source `floor(dst * in / out)`.
    Nearest,
    /// `F.interpolate(mode='bilinear', align_corners=True)`: source `dst * (in-1) / (out-1)`.
    BilinearAlignCorners,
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
