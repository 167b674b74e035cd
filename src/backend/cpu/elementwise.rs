//! Elementwise ops and layout: the per-channel affine, the sinusoidal encoding, activations,
//! addition, concatenation and narrowing along channels. Parallel over contiguous rows.

use rayon::prelude::*;

use super::conv::relu;
use super::graph::sigmoid;
use super::{Cpu, CpuTensor};
use crate::ops::Activation;
use crate::ops::elementwise::Unary;
use crate::ops::encoding::Sinusoidal;

/// x (N, C, T, V) * scale + shift, scale and shift (C) or (C, V).
pub(super) fn channel_affine(
    cpu: &Cpu,
    x: &CpuTensor,
    scale: &CpuTensor,
    shift: &CpuTensor,
    act: Activation,
) -> CpuTensor {
    let s = x.shape();
    let (c, t, v) = (s[1], s[2], s[3]);
    let per_node = scale.shape().len() == 2;
    let mut y = cpu.buffer(x.numel());
    y.par_chunks_mut(t * v)
        .zip(x.data().par_chunks(t * v))
        .enumerate()
        .for_each(|(row, (out, src))| {
            let ch = row % c;
            for (o, i) in out.chunks_mut(v).zip(src.chunks(v)) {
                for (node, (o, &e)) in o.iter_mut().zip(i).enumerate() {
                    let p = if per_node { ch * v + node } else { ch };
                    *o = e * scale.data()[p] + shift.data()[p];
                }
            }
        });
    relu(&mut y, act);
    cpu.tensor(s, y)
}

/// x (N, C, T, V) -> (N, out_dim, T, V): channel `c*2F + 2k` is `sin(beta x_c / alpha^(k/F))`
/// and the next its cosine. The argument and both functions are taken in f64, as the
/// reference does: the arguments reach hundreds of radians, where an f32 argument alone
/// would be off by 1e-5.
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
            let scale = p.beta / p.alpha.powf(k as f64 / f as f64);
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

pub(super) fn unary(cpu: &Cpu, x: &CpuTensor, op: Unary) -> CpuTensor {
    let mut y = cpu.buffer(x.numel());
    let f: fn(f32) -> f32 = match op {
        Unary::Relu => |e| e.max(0.0),
        Unary::Sigmoid => sigmoid,
        Unary::Tanh => f32::tanh,
    };
    y.par_chunks_mut(1 << 14)
        .zip(x.data().par_chunks(1 << 14))
        .for_each(|(o, i)| o.iter_mut().zip(i).for_each(|(o, &e)| *o = f(e)));
    cpu.tensor(x.shape(), y)
}

pub(super) fn add(cpu: &Cpu, a: &CpuTensor, b: &CpuTensor, act: Activation) -> CpuTensor {
    let mut y = cpu.buffer(a.numel());
    let relu = act.is_relu();
    y.par_chunks_mut(1 << 14)
        .zip(
            a.data()
                .par_chunks(1 << 14)
                .zip(b.data().par_chunks(1 << 14)),
        )
        .for_each(|(o, (x, z))| {
            for ((o, &p), &q) in o.iter_mut().zip(x).zip(z) {
                let s = p + q;
                *o = if relu { s.max(0.0) } else { s };
            }
        });
    cpu.tensor(a.shape(), y)
}

/// Concatenation along axis 1 of tensors equal in every other axis.
pub(super) fn concat_channels(cpu: &Cpu, xs: &[&CpuTensor]) -> CpuTensor {
    let first = xs[0].shape();
    let n = first[0];
    let inner: usize = first[2..].iter().product();
    let total: usize = xs.iter().map(|x| x.shape()[1]).sum();
    let mut y = cpu.buffer(n * total * inner);
    y.par_chunks_mut(total * inner)
        .enumerate()
        .for_each(|(b, out)| {
            let mut at = 0;
            for x in xs {
                let len = x.shape()[1] * inner;
                out[at..at + len].copy_from_slice(&x.data()[b * len..][..len]);
                at += len;
            }
        });
    let mut shape = first.to_vec();
    shape[1] = total;
    cpu.tensor(&shape, y)
}

/// Channels `start .. start + len` of x (N, C, ...).
pub(super) fn narrow_channels(cpu: &Cpu, x: &CpuTensor, start: usize, len: usize) -> CpuTensor {
    let s = x.shape();
    let inner: usize = s[2..].iter().product();
    let mut y = cpu.buffer(s[0] * len * inner);
    y.par_chunks_mut(len * inner)
        .enumerate()
        .for_each(|(b, out)| {
            out.copy_from_slice(&x.data()[(b * s[1] + start) * inner..][..len * inner]);
        });
    let mut shape = s.to_vec();
    shape[1] = len;
    cpu.tensor(&shape, y)
}
