//! Nearest and bilinear resizes over (T, V): direct loops, parallel over (sample, channel)
//! planes.

use rayon::prelude::*;

use super::{Cpu, CpuTensor};
use crate::ops::resize::{Resize, nearest_source};

/// align_corners source coordinate: `dst * (in-1) / (out-1)`, 0 for an output of one.
fn align_corners_source(dst: usize, input: usize, output: usize) -> f64 {
    if output <= 1 {
        0.0
    } else {
        dst as f64 * (input - 1) as f64 / (output - 1) as f64
    }
}

/// Resize of x (N, C, T, V) to (N, C, To, Vo): nearest (PyTorch's source index) or bilinear
/// with align_corners.
pub(super) fn resize(
    cpu: &Cpu,
    x: &CpuTensor,
    out_t: usize,
    out_v: usize,
    mode: Resize,
) -> CpuTensor {
    let s = x.shape();
    let (n, c, t, v) = (s[0], s[1], s[2], s[3]);
    // Source index and weight of the upper neighbour along one axis.
    let source = |dst: usize, input: usize, output: usize| -> (usize, usize, f32) {
        match mode {
            Resize::Nearest => (nearest_source(dst, input, output), 0, 0.0),
            Resize::BilinearAlignCorners => {
                let src = align_corners_source(dst, input, output);
                let lo = src.floor() as usize;
                (lo, (lo + 1).min(input - 1), (src - lo as f64) as f32)
            }
        }
    };
    let ts: Vec<_> = (0..out_t).map(|i| source(i, t, out_t)).collect();
    let vs: Vec<_> = (0..out_v).map(|j| source(j, v, out_v)).collect();
    let mut y = cpu.buffer(n * c * out_t * out_v);
    y.par_chunks_mut(out_t * out_v)
        .enumerate()
        .for_each(|(plane, out)| {
            let at = |f: usize, node: usize| x.data()[(plane * t + f) * v + node];
            let frame = |f: usize| &x.data()[(plane * t + f) * v..][..v];
            for (row, &(t0, t1, ft)) in out.chunks_mut(out_v).zip(&ts) {
                if out_v == v {
                    // Nodes map to themselves (weight 0 on the next one): whole rows.
                    match mode {
                        Resize::Nearest => row.copy_from_slice(frame(t0)),
                        Resize::BilinearAlignCorners => {
                            let (top, bottom) = (frame(t0), frame(t1));
                            for (o, (&a, &b)) in row.iter_mut().zip(top.iter().zip(bottom)) {
                                *o = a * (1.0 - ft) + b * ft;
                            }
                        }
                    }
                    continue;
                }
                for (o, &(v0, v1, fv)) in row.iter_mut().zip(&vs) {
                    *o = match mode {
                        Resize::Nearest => at(t0, v0),
                        Resize::BilinearAlignCorners => {
                            let top = at(t0, v0) * (1.0 - fv) + at(t0, v1) * fv;
                            let bottom = at(t1, v0) * (1.0 - fv) + at(t1, v1) * fv;
                            top * (1.0 - ft) + bottom * ft
                        }
                    };
                }
            }
        });
    cpu.tensor(&[n, c, out_t, out_v], y)
}
