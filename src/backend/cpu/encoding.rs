//! The sinusoidal encoding of coordinates, parallel over contiguous rows.

use rayon::prelude::*;

use super::{Cpu, CpuTensor};
use crate::ops::encoding::Sinusoidal;

/// x (N, C, T, V) -> (N, out_dim, T, V): channel `c*2F + 2k` is `sin(beta x_c / d_k)` and the
/// next its cosine, `d_k` the authors' f32 divisor ([`Sinusoidal::divisor`]). The argument and
/// both functions are taken in f64, as the reference does: the arguments reach hundreds of
/// radians, where an f32 argument alone would be off by 1e-5.
pub(super) fn sinusoidal(cpu: &Cpu, x: &CpuTensor, p: Sinusoidal) -> CpuTensor {
    let s = x.shape();
    let (n, c, t, v) = (s[0], s[1], s[2], s[3]);
    let f = p.frequencies(c);
    let plane = t * v;
    let mut y = cpu.buffer(n * p.out_dim * plane);
    y.par_chunks_mut(2 * plane)
        .enumerate()
        .for_each(|(pair, out)| {
            let (b, within) = (pair / (c * f), pair % (c * f));
            let (ci, k) = (within / f, within % f);
            let scale = p.beta / p.divisor(k, f);
            let src = &x.data()[(b * c + ci) * plane..][..plane];
            let (sin, cos) = out.split_at_mut(plane);
            for ((s, co), &e) in sin.iter_mut().zip(cos.iter_mut()).zip(src) {
                let (a, b) = (scale * e as f64).sin_cos();
                *s = a as f32;
                *co = b as f32;
            }
        });
    cpu.tensor(&[n, p.out_dim, t, v], y)
}
