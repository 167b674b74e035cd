//! The per-channel (or per-node) affine that folded BatchNorms and data_bn become.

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
