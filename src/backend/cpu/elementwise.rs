//! Activations and addition, parallel over contiguous rows.

use rayon::prelude::*;

use super::graph_conv::sigmoid;
use super::{Cpu, CpuTensor};
use crate::ops::Activation;
use crate::ops::elementwise::Unary;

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
