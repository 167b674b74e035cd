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
    let params = (centre.data(), scale.data(), shift.data());
    let fma = super::avx2_detected();
    y.par_chunks_mut(t * v)
        .zip(x.data().par_chunks(t * v))
        .enumerate()
        .for_each(|(row, (out, src))| {
            let at = if per_node {
                (row % c) * v..(row % c + 1) * v
            } else {
                row % c..row % c + 1
            };
            let p = (&params.0[at.clone()], &params.1[at.clone()], &params.2[at]);
            #[cfg(target_arch = "x86_64")]
            if fma {
                // SAFETY: the CPU has AVX2 and FMA (checked above).
                return unsafe { affine_rows_fma(out, src, p, v) };
            }
            let _ = fma;
            affine_rows(out, src, p, v);
        });
    relu(&mut y, act);
    cpu.tensor(s, y)
}

/// `out := (src - centre) * scale + shift` (one rounding, as `mul_add`) over rows of v
/// nodes, the parameters one per node (v of each) or one for the channel.
#[inline(always)]
fn affine_rows(
    out: &mut [f32],
    src: &[f32],
    (centre, scale, shift): (&[f32], &[f32], &[f32]),
    v: usize,
) {
    if centre.len() == 1 {
        let (c, a, b) = (centre[0], scale[0], shift[0]);
        for (o, &e) in out.iter_mut().zip(src) {
            *o = (e - c).mul_add(a, b);
        }
        return;
    }
    for (o, i) in out.chunks_mut(v).zip(src.chunks(v)) {
        for ((((o, &e), &c), &a), &b) in o.iter_mut().zip(i).zip(centre).zip(scale).zip(shift) {
            *o = (e - c).mul_add(a, b);
        }
    }
}

/// [`affine_rows`] compiled with FMA, so `mul_add` is one instruction in vector loops instead
/// of a call to libm's `fmaf` per element (MMGCN's two affines at 480x640, N = 1: 19.2 ms a
/// forward through `fmaf`, 2.2 ms inline). The same fused rounding either way.
///
/// # Safety
/// The CPU has AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn affine_rows_fma(out: &mut [f32], src: &[f32], p: (&[f32], &[f32], &[f32]), v: usize) {
    affine_rows(out, src, p, v)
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The FMA build of the affine rounds as `mul_add` does, to the bit, per channel and per
    /// node, over rows that end inside a vector.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_fma_affine_is_mul_add_to_the_bit() {
        if !super::super::avx2_detected() {
            return;
        }
        let v = 7;
        let src: Vec<f32> = (0..5 * v)
            .map(|i| ((i * 37) % 23) as f32 / 3.0 - 4.1)
            .collect();
        let p: Vec<f32> = (0..3 * v)
            .map(|i| ((i * 53) % 29) as f32 / 7.0 - 2.3)
            .collect();
        for per in [1, v] {
            let params = (&p[..per], &p[v..v + per], &p[2 * v..2 * v + per]);
            let (mut plain, mut fused) = (vec![0f32; src.len()], vec![0f32; src.len()]);
            affine_rows(&mut plain, &src, params, v);
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            unsafe { affine_rows_fma(&mut fused, &src, params, v) };
            let want: Vec<f32> = src
                .iter()
                .enumerate()
                .map(|(i, &e)| {
                    let j = if per == 1 { 0 } else { i % v };
                    (e - params.0[j]).mul_add(params.1[j], params.2[j])
                })
                .collect();
            assert_eq!(plain, want, "{per} parameters");
            assert_eq!(fused, want, "{per} parameters, FMA build");
        }
    }
}
