//! Temporal max pooling and adaptive average pooling: direct loops, parallel over (sample, channel) planes.

use rayon::prelude::*;

use super::{Cpu, CpuTensor};
use crate::ops::pool::MaxPool;

/// PyTorch's adaptive bin i of o over n inputs: `[floor(i*n/o), ceil((i+1)*n/o))`. (Written
/// here rather than taken from the reference, which shares no code with the executors.)
fn adaptive_bin(i: usize, o: usize, n: usize) -> (usize, usize) {
    (i * n / o, ((i + 1) * n).div_ceil(o))
}

/// Max pooling along T of x (N, C, T, V), then an optional per-channel (scale, shift), each (C).
pub(super) fn max_pool_temporal(
    cpu: &Cpu,
    x: &CpuTensor,
    affine: Option<(&CpuTensor, &CpuTensor)>,
    p: MaxPool,
    to: usize,
) -> CpuTensor {
    let s = x.shape();
    let (n, c, t, v) = (s[0], s[1], s[2], s[3]);
    let mut y = cpu.buffer(n * c * to * v);
    y.par_chunks_mut(to * v)
        .enumerate()
        .for_each(|(plane, out)| {
            let src = &x.data()[plane * t * v..][..t * v];
            let (scale, shift) = match affine {
                Some((a, b)) => (a.data()[plane % c], b.data()[plane % c]),
                None => (1.0, 0.0),
            };
            for (o, row) in out.chunks_mut(v).enumerate() {
                row.fill(f32::NEG_INFINITY);
                for k in 0..p.kernel {
                    let Some(f) = (o * p.stride + k).checked_sub(p.padding).filter(|&f| f < t)
                    else {
                        continue;
                    };
                    row.iter_mut()
                        .zip(&src[f * v..][..v])
                        .for_each(|(m, &e)| *m = m.max(e));
                }
                if affine.is_some() {
                    row.iter_mut().for_each(|m| *m = *m * scale + shift);
                }
            }
        });
    cpu.tensor(&[n, c, to, v], y)
}

/// Adaptive average pooling of x (N, C, T, V) to (N, C, To, Vo) with PyTorch's bins. Each
/// output row sums the frames of its T bin row by row (contiguous, vectorized when Vo = V,
/// the pyramid heads' case), then divides by the bin's size.
pub(super) fn adaptive_avg_pool(cpu: &Cpu, x: &CpuTensor, out_t: usize, out_v: usize) -> CpuTensor {
    let s = x.shape();
    let (n, c, t, v) = (s[0], s[1], s[2], s[3]);
    let nodes: Vec<_> = (0..out_v).map(|j| adaptive_bin(j, out_v, v)).collect();
    let mut y = cpu.buffer(n * c * out_t * out_v);
    y.par_chunks_mut(out_t * out_v)
        .enumerate()
        .for_each(|(plane, out)| {
            let src = &x.data()[plane * t * v..][..t * v];
            for (i, row) in out.chunks_mut(out_v).enumerate() {
                let (t0, t1) = adaptive_bin(i, out_t, t);
                row.fill(0.0);
                for frame in src[t0 * v..t1 * v].chunks(v) {
                    if out_v == v {
                        row.iter_mut().zip(frame).for_each(|(o, &e)| *o += e);
                    } else {
                        for (o, &(v0, v1)) in row.iter_mut().zip(&nodes) {
                            *o += frame[v0..v1].iter().sum::<f32>();
                        }
                    }
                }
                for (o, &(v0, v1)) in row.iter_mut().zip(&nodes) {
                    *o /= ((t1 - t0) * (v1 - v0)) as f32;
                }
            }
        });
    cpu.tensor(&[n, c, out_t, out_v], y)
}
