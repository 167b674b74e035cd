//! Pooling, resizes and LayerNorm: direct loops, parallel over (sample, channel) planes.

use rayon::prelude::*;

use super::{Cpu, CpuTensor, for_parts};
use crate::backend::Window3d;
use crate::ops::pool::MaxPool;
use crate::ops::resize::Resize;

/// PyTorch's adaptive bin i of o over n inputs: `[floor(i*n/o), ceil((i+1)*n/o))`. (Written
/// here rather than taken from the reference, which shares no code with the executors.)
fn adaptive_bin(i: usize, o: usize, n: usize) -> (usize, usize) {
    (i * n / o, ((i + 1) * n).div_ceil(o))
}

/// align_corners source coordinate: `dst * (in-1) / (out-1)`, 0 for an output of one.
fn align_corners_source(dst: usize, input: usize, output: usize) -> f64 {
    if output <= 1 {
        0.0
    } else {
        dst as f64 * (input - 1) as f64 / (output - 1) as f64
    }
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

/// Resize of x (N, C, T, V) to (N, C, To, Vo): nearest (floor) or bilinear with align_corners.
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
            Resize::Nearest => ((dst * input / output).min(input - 1), 0, 0.0),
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

/// 3D max pooling of x (N, C, D, H, W); padded cells never win. Separable (each window holds
/// an input cell along every axis, as padding is at most half the kernel): per output row the
/// max over the window's H rows, then along W, then along D, so a 3x3x3 window costs about 9
/// comparisons per output rather than 27, and every pass but the W gather is vectorized over
/// a contiguous row.
pub(super) fn max_pool3d(cpu: &Cpu, x: &CpuTensor, win: Window3d, out: [usize; 5]) -> CpuTensor {
    let s = x.shape();
    let (d, h, w) = (s[2], s[3], s[4]);
    let [n, c, od, oh, ow] = out;
    // D needs its own pass unless its window is one frame, frame for frame.
    let along_d = win.kernel[0] != 1 || win.stride[0] != 1 || win.padding[0] != 0;
    let hw = if along_d { d * oh * ow } else { 0 };
    let mut y = cpu.buffer(out.iter().product());
    for_parts(cpu, &mut y, n * c, 2 * w + hw, |plane, dst, scratch, _| {
        let xs = &x.data()[plane * d * h * w..][..d * h * w];
        let (rows, rest) = scratch.split_at_mut(2 * w);
        let (row, runs) = rows.split_at_mut(w);
        let planes_hw = if along_d { &mut rest[..hw] } else { &mut *dst };
        for z in 0..d {
            let frame = &xs[z * h * w..][..h * w];
            for (i, out_row) in planes_hw[z * oh * ow..][..oh * ow]
                .chunks_mut(ow)
                .enumerate()
            {
                let (lo, hi) = window(i, h, (win.kernel[1], win.stride[1], win.padding[1]));
                row.copy_from_slice(&frame[lo * w..][..w]);
                for r in lo + 1..hi {
                    max_into(row, &frame[r * w..][..w]);
                }
                max_row(
                    row,
                    runs,
                    out_row,
                    (win.kernel[2], win.stride[2], win.padding[2]),
                );
            }
        }
        if along_d {
            max_along(
                &rest[..hw],
                dst,
                (1, d, oh * ow),
                (od, win.kernel[0], win.stride[0], win.padding[0]),
            );
        }
    });
    cpu.tensor(&out, y)
}

/// The input cells `lo .. hi` of output i's window along an axis of `len` cells (kernel,
/// stride, zero padding), padding left out.
fn window(
    i: usize,
    len: usize,
    (kernel, stride, padding): (usize, usize, usize),
) -> (usize, usize) {
    let lo = (i * stride).saturating_sub(padding);
    let hi = (i * stride + kernel).saturating_sub(padding).min(len);
    (lo, hi)
}

/// `m[j] = max(m[j], e[j])`.
fn max_into(m: &mut [f32], e: &[f32]) {
    m.iter_mut().zip(e).for_each(|(m, &e)| *m = m.max(e));
}

/// Max pooling of one row along its length into `dst`: the max of every run of `kernel`
/// cells first (`runs`, vectorized), then one pick per output; windows cut by the padding
/// are taken directly.
fn max_row(
    src: &[f32],
    runs: &mut [f32],
    dst: &mut [f32],
    (kernel, stride, padding): (usize, usize, usize),
) {
    let len = src.len();
    let whole = (len + 1).saturating_sub(kernel);
    let runs = &mut runs[..whole];
    runs.copy_from_slice(&src[..whole]);
    if whole > 0 {
        for k in 1..kernel {
            max_into(runs, &src[k..][..whole]);
        }
    }
    for (i, m) in dst.iter_mut().enumerate() {
        let start = (i * stride).checked_sub(padding);
        *m = match start {
            Some(j) if j < whole => runs[j],
            _ => {
                let (lo, hi) = window(i, len, (kernel, stride, padding));
                src[lo..hi].iter().fold(f32::NEG_INFINITY, |a, &e| a.max(e))
            }
        };
    }
}

/// Max pooling along the middle axis of `src` viewed as (outer, len, inner) into `dst`
/// (outer, out_len, inner), windows of `kernel` with `stride` and zero `padding` (padded
/// cells skipped).
fn max_along(
    src: &[f32],
    dst: &mut [f32],
    (outer, len, inner): (usize, usize, usize),
    (out_len, kernel, stride, padding): (usize, usize, usize, usize),
) {
    for o in 0..outer {
        let s = &src[o * len * inner..][..len * inner];
        let d = &mut dst[o * out_len * inner..][..out_len * inner];
        for (i, row) in d.chunks_mut(inner).enumerate() {
            let (lo, hi) = window(i, len, (kernel, stride, padding));
            row.copy_from_slice(&s[lo * inner..][..inner]);
            for k in lo + 1..hi {
                max_into(row, &s[k * inner..][..inner]);
            }
        }
    }
}

/// LayerNorm of each sample of x (N, ...), weight 1, bias 0; the mean and then the variance
/// about it summed in f64 (a large mean would cancel a one-pass f32 variance).
pub(super) fn layer_norm(cpu: &Cpu, x: &CpuTensor, eps: f64) -> CpuTensor {
    let n = x.shape()[0];
    let per = x.numel() / n;
    let mut y = cpu.buffer(x.numel());
    y.par_chunks_mut(per)
        .zip(x.data().par_chunks(per))
        .for_each(|(out, src)| {
            let mean = src.iter().map(|&e| e as f64).sum::<f64>() / per as f64;
            let var = src.iter().map(|&e| (e as f64 - mean).powi(2)).sum::<f64>() / per as f64;
            let inv = 1.0 / (var + eps).sqrt();
            out.iter_mut()
                .zip(src)
                .for_each(|(o, &e)| *o = ((e as f64 - mean) * inv) as f32);
        });
    cpu.tensor(x.shape(), y)
}
