//! The per-channel (or per-node) affine that folded BatchNorms and data_bn become, and
//! MMGCN's LayerNorm.

use rayon::prelude::*;

use super::conv::relu;
use super::{Cpu, CpuTensor};
use crate::ops::Activation;

/// (x (N, C, T, V) - centre) * scale + shift, centre, scale and shift (C) or (C, V): the centre
/// first, as PyTorch's BatchNorm subtracts the mean (see `kernels/shared/channel_affine.wgsl`).
pub(super) fn channel_affine(
    cpu: &Cpu,
    x: &CpuTensor,
    centre: &CpuTensor,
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
                    *o = (e - centre.data()[p]).mul_add(scale.data()[p], shift.data()[p]);
                }
            }
        });
    relu(&mut y, act);
    cpu.tensor(s, y)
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
