//! Concatenation and narrowing along channels: row copies.

use rayon::prelude::*;

use super::{Cpu, CpuTensor};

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
