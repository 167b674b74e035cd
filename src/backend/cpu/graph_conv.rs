//! The graph ops: PGCN's attention adjacency (a^T b per subset over Ce*T: rank-1 updates in
//! AVX-512 registers, or a GEMM) and its node aggregation (x (C*T x V) times each subset's
//! V x V adjacency, a GEMM), CTR-GC's relations (tanh of pairwise differences) and its
//! per-channel aggregation (small V x V products, written as loops over contiguous node rows
//! so they vectorise, or with AVX-512 registers holding four frames' nodes where the CPU has
//! it; PGCN's aggregation too).

use rayon::prelude::*;

use super::matmul::{View, matmul};
use super::packed_gemm::lane_mask;
#[cfg(target_arch = "x86_64")]
use super::packed_gemm::lane_mask8;
use super::{Cpu, CpuTensor, Isa, for_parts};
use crate::ops::Activation;

/// proj (N, 2*S*Ce, T, V), coef (S), adj (S, V, V) -> (N, S, V, V):
/// `sigmoid(coef[i] * a_i^T b_i / (Ce*T)) + adj[i]`. At the AVX-512 and AVX2 levels, for
/// 13 <= V <= 32, each (window, subset) is one task summing Ce*T rank-1 updates of its V x V
/// in registers (a GEMM call per 26 x 26 product spent more on packing and threads than on
/// its 2.6 MFLOP); else one GEMM per product.
pub(super) fn pgcn_attention(
    cpu: &Cpu,
    proj: &CpuTensor,
    coef: &CpuTensor,
    adj: &CpuTensor,
) -> CpuTensor {
    let s = proj.shape();
    let (n, c2, t, v) = (s[0], s[1], s[2], s[3]);
    let subsets = coef.numel();
    let ce = c2 / (2 * subsets);
    let len = ce * t;
    let mut y = cpu.buffer(n * subsets * v * v);
    let finish = |out: &mut [f32], i: usize| {
        let scale = coef.data()[i] / len as f32;
        let fixed = &adj.data()[i * v * v..][..v * v];
        for (e, &a) in out.iter_mut().zip(fixed) {
            *e = sigmoid(scale * *e) + a;
        }
    };
    if let Some(isa) = cpu.isa().filter(|_| (ATTENTION_ROWS..=LANES).contains(&v)) {
        y.par_chunks_mut(v * v).enumerate().for_each(|(task, out)| {
            let (b, i) = (task / subsets, task % subsets);
            let rows = |c0: usize| &proj.data()[(b * c2 + c0) * t * v..][..len * v];
            let (a, bt) = (rows(i * ce), rows((subsets + i) * ce));
            // SAFETY: a and bt hold len rows of V <= 32 floats, out V x V; `isa` checked.
            unsafe {
                match isa {
                    Isa::Avx512 => outer_product_sums(out, a, bt, v),
                    Isa::Avx2 => outer_product_sums_avx2(out, a, bt, v),
                }
            };
            finish(out, i);
        });
        return cpu.tensor(&[n, subsets, v, v], y);
    }
    for b in 0..n {
        for i in 0..subsets {
            let a0 = (b * c2 + i * ce) * t * v;
            let b0 = (b * c2 + (subsets + i) * ce) * t * v;
            // a_i^T: element (v, k) at a0 + k * V + v.
            let lhs = View {
                data: proj.data(),
                offset: a0,
                rows: 1,
                cols: v,
            };
            let rhs = View::row_major(proj.data(), b0, v);
            let out = (b * subsets + i) * v * v;
            matmul((v, v, len), &mut y, out, v, lhs, rhs, false, true);
            finish(&mut y[out..out + v * v], i);
        }
    }
    cpu.tensor(&[n, subsets, v, v], y)
}

/// Rows of a product summed apart before joining the total, so the rounding of a long sum
/// grows with its number of blocks rather than its length.
const SUM_BLOCK: usize = 128;
/// Output rows per register pass of `outer_product_sums`: 13 x 2 accumulators, two vectors
/// of b and a broadcast fill 29 of the 32 registers.
const ATTENTION_ROWS: usize = 13;

/// `out[p][q] := sum_k a[k][p] b[k][q]` for a, b (K, V) row-major, 13 <= V <= 32: per pass
/// 13 rows of out in registers (two vectors each; the last pass ends at row V, its rows
/// that the pass before summed not stored), one rank-1 update per k, blocks of 128 k summed
/// apart and added to out.
///
/// # Safety
/// a and b hold the same whole number of rows of V floats, out V x V; the CPU has AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn outer_product_sums(out: &mut [f32], a: &[f32], b: &[f32], v: usize) {
    use std::arch::x86_64::*;
    const R: usize = ATTENTION_ROWS;
    assert!((R..=LANES).contains(&v) && a.len() == b.len() && a.len().is_multiple_of(v));
    assert_eq!(out.len(), v * v);
    let (m0, m1) = (lane_mask(v), lane_mask(v.saturating_sub(16)));
    out.fill(0.0);
    let k_len = a.len() / v;
    for done in (0..v).step_by(R) {
        let p0 = done.min(v - R);
        for k0 in (0..k_len).step_by(SUM_BLOCK) {
            let mut lo = [_mm512_setzero_ps(); R];
            let mut hi = [_mm512_setzero_ps(); R];
            for k in k0..(k0 + SUM_BLOCK).min(k_len) {
                // SAFETY: row k of a and b lies inside them (k < K), lanes past V masked.
                unsafe {
                    let (ra, rb) = (a.as_ptr().add(k * v), b.as_ptr().add(k * v));
                    let (b0, b1) = (
                        _mm512_maskz_loadu_ps(m0, rb),
                        _mm512_maskz_loadu_ps(m1, rb.add(16)),
                    );
                    for i in 0..R {
                        let x = _mm512_set1_ps(*ra.add(p0 + i));
                        lo[i] = _mm512_fmadd_ps(x, b0, lo[i]);
                        hi[i] = _mm512_fmadd_ps(x, b1, hi[i]);
                    }
                }
            }
            // A copy for the run-time bound below, so the sums above stay in registers.
            let mut sums = [[_mm512_setzero_ps(); 2]; R];
            for i in 0..R {
                sums[i] = [lo[i], hi[i]];
            }
            for (i, [s0, s1]) in sums.iter().enumerate().skip(done - p0) {
                // SAFETY: row p0 + i < V of out, lanes past V masked.
                unsafe {
                    let o = out.as_mut_ptr().add((p0 + i) * v);
                    let t0 = _mm512_add_ps(_mm512_maskz_loadu_ps(m0, o), *s0);
                    let t1 = _mm512_add_ps(_mm512_maskz_loadu_ps(m1, o.add(16)), *s1);
                    _mm512_mask_storeu_ps(o, m0, t0);
                    _mm512_mask_storeu_ps(o.add(16), m1, t1);
                }
            }
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn outer_product_sums(_: &mut [f32], _: &[f32], _: &[f32], _: usize) {
    unreachable!("the AVX-512 attention runs only where the CPU has AVX-512F")
}

/// Output rows per register pass of `outer_product_sums_avx2`, over 16 columns: 6 x 2
/// accumulators, two vectors of b and a broadcast fill 15 of the 16 registers.
const ATTENTION_ROWS_AVX2: usize = 6;

/// [`outer_product_sums`] on AVX2 + FMA: per pass 6 rows x 16 columns of out in registers,
/// columns 0..16 then 16..V. Each element sums the same FMAs in the same order (k within a
/// block of 128 from zero, then the blocks added to out in turn), so the two agree to the bit.
///
/// # Safety
/// As [`outer_product_sums`], with AVX2 and FMA for AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn outer_product_sums_avx2(out: &mut [f32], a: &[f32], b: &[f32], v: usize) {
    use std::arch::x86_64::*;
    const R: usize = ATTENTION_ROWS_AVX2;
    assert!((ATTENTION_ROWS..=LANES).contains(&v) && a.len() == b.len());
    assert!(a.len().is_multiple_of(v) && out.len() == v * v);
    out.fill(0.0);
    let k_len = a.len() / v;
    for q0 in [0, 16].into_iter().filter(|&q0| q0 < v) {
        let (m0, m1) = (lane_mask8(v - q0), lane_mask8(v.saturating_sub(q0 + 8)));
        for done in (0..v).step_by(R) {
            let p0 = done.min(v - R);
            for k0 in (0..k_len).step_by(SUM_BLOCK) {
                let mut lo = [_mm256_setzero_ps(); R];
                let mut hi = [_mm256_setzero_ps(); R];
                for k in k0..(k0 + SUM_BLOCK).min(k_len) {
                    // SAFETY: row k of a and b lies inside them (k < K), lanes past V masked.
                    unsafe {
                        let (ra, rb) = (a.as_ptr().add(k * v), b.as_ptr().add(k * v + q0));
                        let (b0, b1) = (
                            _mm256_maskload_ps(rb, m0),
                            _mm256_maskload_ps(rb.add(8), m1),
                        );
                        for i in 0..R {
                            let x = _mm256_set1_ps(*ra.add(p0 + i));
                            lo[i] = _mm256_fmadd_ps(x, b0, lo[i]);
                            hi[i] = _mm256_fmadd_ps(x, b1, hi[i]);
                        }
                    }
                }
                // A copy for the run-time bound below, so the sums above stay in registers.
                let mut sums = [[_mm256_setzero_ps(); 2]; R];
                for i in 0..R {
                    sums[i] = [lo[i], hi[i]];
                }
                for (i, [s0, s1]) in sums.iter().enumerate().skip(done - p0) {
                    // SAFETY: row p0 + i < V of out, lanes past V masked.
                    unsafe {
                        let o = out.as_mut_ptr().add((p0 + i) * v + q0);
                        let t0 = _mm256_add_ps(_mm256_maskload_ps(o, m0), *s0);
                        let t1 = _mm256_add_ps(_mm256_maskload_ps(o.add(8), m1), *s1);
                        _mm256_maskstore_ps(o, m0, t0);
                        _mm256_maskstore_ps(o.add(8), m1, t1);
                    }
                }
            }
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn outer_product_sums_avx2(_: &mut [f32], _: &[f32], _: &[f32], _: usize) {
    unreachable!("the AVX2 attention runs only where the CPU has AVX2 and FMA")
}

/// The logistic function in a form that cannot overflow.
pub(super) fn sigmoid(z: f32) -> f32 {
    let e = (-z.abs()).exp();
    if z >= 0.0 {
        1.0 / (1.0 + e)
    } else {
        e / (1.0 + e)
    }
}

/// x (N, C, T, V), adj (N, S, V, V) -> (N, S*C, T, V): `y[n, i*C + c, t, w] = sum_v x[n, c, t, v] adj[n, i, v, w]`.
pub(super) fn graph_aggregate(cpu: &Cpu, x: &CpuTensor, adj: &CpuTensor) -> CpuTensor {
    let s = x.shape();
    let (n, c, t, v) = (s[0], s[1], s[2], s[3]);
    let subsets = adj.shape()[1];
    let rows = c * t;
    let mut y = cpu.buffer(n * subsets * rows * v);
    if let Some(isa) = cpu.isa().filter(|_| v <= LANES) {
        graph_aggregate_simd(isa, &mut y, x.data(), adj.data(), (rows, v, subsets));
        return cpu.tensor(&[n, subsets * c, t, v], y);
    }
    for b in 0..n {
        for i in 0..subsets {
            let lhs = View::row_major(x.data(), b * rows * v, v);
            let rhs = View::row_major(adj.data(), (b * subsets + i) * v * v, v);
            let out = (b * subsets + i) * rows * v;
            matmul((rows, v, v), &mut y, out, v, lhs, rhs, false, true);
        }
    }
    cpu.tensor(&[n, subsets * c, t, v], y)
}

/// `graph_aggregate` with SIMD registers holding a few rows' nodes (V <= 32; [`aggregate`]):
/// each window and subset's adjacency is padded to 32 columns once, then every (channel,
/// frame) row of x times it, rows split over the threads.
fn graph_aggregate_simd(
    isa: Isa,
    y: &mut [f32],
    x: &[f32],
    adj: &[f32],
    (rows, v, subsets): (usize, usize, usize),
) {
    /// Rows per task: enough to amortise the task, few enough to balance.
    const ROWS_PER_TASK: usize = 256;
    let plane = rows * v;
    y.par_chunks_mut(plane).enumerate().for_each(|(bi, out)| {
        let b = bi / subsets;
        let mut at = [0f32; LANES * LANES];
        let a = &adj[bi * v * v..][..v * v];
        for (dst, src) in at.chunks_mut(LANES).zip(a.chunks(v)) {
            dst[..v].copy_from_slice(src);
        }
        let xb = &x[b * plane..][..plane];
        out.par_chunks_mut(ROWS_PER_TASK * v)
            .zip(xb.par_chunks(ROWS_PER_TASK * v))
            .for_each(|(o, xs)| {
                o.fill(0.0);
                let strided = Strided {
                    data: xs,
                    first: 0,
                    subset: 0,
                    subsets: 1,
                };
                // SAFETY: the CPU has `isa` (the caller checked `Cpu::isa`); o and xs hold
                // the same rows of V, and `at` V rows of 32.
                unsafe { aggregate(isa, o, &strided, &at, v) };
            });
    });
}

/// proj (N, 2*S*R, 1, V) -> (N, S*R, 1, V*V): `tanh(x1[ch, u] - x2[ch, v])`.
pub(super) fn ctr_relation(cpu: &Cpu, proj: &CpuTensor) -> CpuTensor {
    let s = proj.shape();
    let (n, c2, v) = (s[0], s[1], s[3]);
    let half = c2 / 2;
    let mut y = cpu.buffer(n * half * v * v);
    let p = proj.data();
    y.par_chunks_mut(v * v).enumerate().for_each(|(row, out)| {
        let (b, ch) = (row / half, row % half);
        let x1 = &p[(b * c2 + ch) * v..][..v];
        let x2 = &p[(b * c2 + half + ch) * v..][..v];
        for (u, dst) in out.chunks_mut(v).enumerate() {
            dst.iter_mut()
                .zip(x2)
                .for_each(|(d, &e)| *d = (x1[u] - e).tanh());
        }
    });
    cpu.tensor(&[n, half, 1, v * v], y)
}

/// x3 (N, S*C, T, V), adj (N, S*C, 1, V*V), pa (S, V, V), shift (C), residual (N, C, T, V)
/// -> (N, C, T, V): `act(shift[c] + residual + sum_k sum_v (adj + pa)[k*C + c][u, v] x3[k*C + c][t, v])`.
pub(super) fn ctr_aggregate(
    cpu: &Cpu,
    x3: &CpuTensor,
    adj: &CpuTensor,
    pa: &CpuTensor,
    shift: &CpuTensor,
    residual: Option<&CpuTensor>,
    act: Activation,
) -> CpuTensor {
    let s = x3.shape();
    let (n, sc, t, v) = (s[0], s[1], s[2], s[3]);
    let subsets = pa.shape()[0];
    let c = sc / subsets;
    let mut y = cpu.buffer(n * c * t * v);
    let wide = cpu.isa().filter(|_| v <= LANES);
    // Scratch: A^T of one channel (every subset when wide, rows padded to 32), reused across
    // the rows a thread takes.
    let scratch = if wide.is_some() {
        subsets * v * LANES
    } else {
        v * v
    };
    for_parts(cpu, &mut y, n * c, scratch, |row, out, at, _| {
        let (b, cc) = (row / c, row % c);
        let base = shift.data()[cc];
        match residual {
            Some(r) => out
                .iter_mut()
                .zip(&r.data()[row * t * v..][..t * v])
                .for_each(|(o, &e)| *o = e + base),
            None => out.fill(base),
        }
        let ch = |k: usize| b * sc + k * c + cc;
        // (adj + pa)^T of subset k into `at` with rows `ld` apart.
        let transpose = |at: &mut [f32], k: usize, ld: usize| {
            let a = &adj.data()[ch(k) * v * v..][..v * v];
            let p = &pa.data()[k * v * v..][..v * v];
            for u in 0..v {
                for w in 0..v {
                    at[w * ld + u] = a[u * v + w] + p[u * v + w];
                }
            }
        };
        if let Some(isa) = wide {
            at.fill(0.0);
            for k in 0..subsets {
                transpose(&mut at[k * v * LANES..], k, LANES);
            }
            let x = Strided {
                data: x3.data(),
                first: ch(0) * t * v,
                subset: c * t * v,
                subsets,
            };
            assert!(x.first + (subsets - 1) * x.subset + t * v <= x.data.len());
            // SAFETY: the CPU has `isa` (`Cpu::isa`); the frames it reads are inside x3
            // (asserted) and `at` holds subsets * V rows of 32.
            unsafe { aggregate(isa, out, &x, at, v) };
        } else {
            // A^T, so the sum over v adds whole rows of output nodes: y[t, :] += x[t, v] * AT[v, :].
            for k in 0..subsets {
                transpose(at, k, v);
                let xs = &x3.data()[ch(k) * t * v..][..t * v];
                for (dst, src) in out.chunks_mut(v).zip(xs.chunks(v)) {
                    for (w, &e) in src.iter().enumerate() {
                        let row = &at[w * v..][..v];
                        dst.iter_mut().zip(row).for_each(|(d, &a)| *d += e * a);
                    }
                }
            }
        }
        if act.is_relu() {
            out.iter_mut().for_each(|o| *o = o.max(0.0));
        }
    });
    cpu.tensor(&[n, c, t, v], y)
}

/// Nodes the AVX-512 aggregation holds in two 16-lane registers per frame.
const LANES: usize = 32;

/// One channel's x3 rows of every subset: subset k's (T, V) plane at `first + k * subset`.
struct Strided<'a> {
    data: &'a [f32],
    first: usize,
    subset: usize,
    subsets: usize,
}

/// out (T, V) += sum_k x_k (T, V) · at[k] (V, 32) for V <= 32, on `isa`'s kernel.
///
/// # Safety
/// The CPU has `isa`; out and each subset's plane of x hold the same frames of V, `at`
/// subsets * V rows of 32, zero past V.
unsafe fn aggregate(isa: Isa, out: &mut [f32], x: &Strided<'_>, at: &[f32], v: usize) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the caller's.
    unsafe {
        match isa {
            Isa::Avx512 => aggregate_avx512(out, x, at, v),
            Isa::Avx2 => aggregate_avx2(out, x, at, v),
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (out, x, at, v);
        unreachable!("no {isa:?} aggregation off x86-64: `Cpu::isa` is None there")
    }
}

/// [`aggregate`] on AVX-512, four frames at a time so each
/// pair of `at` rows loaded serves eight FMAs; `at` rows are zero past V.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn aggregate_avx512(out: &mut [f32], x: &Strided<'_>, at: &[f32], v: usize) {
    let frames = out.len() / v;
    let whole = frames - frames % 4;
    // SAFETY: the caller's; every frame passed is below `frames`.
    unsafe {
        for f0 in (0..whole).step_by(4) {
            aggregate_frames::<4>(out, x, at, v, f0);
        }
        for f0 in whole..frames {
            aggregate_frames::<1>(out, x, at, v, f0);
        }
    }
}

/// Frames f0 .. f0 + R of `aggregate_avx512`, their 2R accumulators in registers.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn aggregate_frames<const R: usize>(
    out: &mut [f32],
    x: &Strided<'_>,
    at: &[f32],
    v: usize,
    f0: usize,
) {
    use std::arch::x86_64::*;
    let lo_mask = ((1u32 << v.min(16)) - 1) as u16;
    let hi_mask = ((1u32 << v.saturating_sub(16)) - 1) as u16;
    // SAFETY: frames f0 .. f0 + R of out and of each subset's plane are inside them (the
    // caller's); masked loads and stores touch only their first V lanes.
    unsafe {
        let mut lo = [_mm512_setzero_ps(); R];
        let mut hi = [_mm512_setzero_ps(); R];
        for r in 0..R {
            let o = out.as_ptr().add((f0 + r) * v);
            lo[r] = _mm512_maskz_loadu_ps(lo_mask, o);
            hi[r] = _mm512_maskz_loadu_ps(hi_mask, o.add(16));
        }
        for k in 0..x.subsets {
            let xk = x.data.as_ptr().add(x.first + k * x.subset + f0 * v);
            for w in 0..v {
                let row = at.as_ptr().add((k * v + w) * LANES);
                let (a_lo, a_hi) = (_mm512_loadu_ps(row), _mm512_loadu_ps(row.add(16)));
                for r in 0..R {
                    let e = _mm512_set1_ps(*xk.add(r * v + w));
                    lo[r] = _mm512_fmadd_ps(e, a_lo, lo[r]);
                    hi[r] = _mm512_fmadd_ps(e, a_hi, hi[r]);
                }
            }
        }
        for r in 0..R {
            let o = out.as_mut_ptr().add((f0 + r) * v);
            _mm512_mask_storeu_ps(o, lo_mask, lo[r]);
            _mm512_mask_storeu_ps(o.add(16), hi_mask, hi[r]);
        }
    }
}

/// [`aggregate_avx512`] on AVX2 + FMA: a frame's 32 nodes in four 8-lane registers, two
/// frames at a time (8 accumulators, 4 loads of `at`, a broadcast). Every element is summed
/// in the AVX-512 kernel's order (subset, then node), so the two agree to the bit.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn aggregate_avx2(out: &mut [f32], x: &Strided<'_>, at: &[f32], v: usize) {
    let frames = out.len() / v;
    let whole = frames - frames % 2;
    // SAFETY: the caller's; every frame passed is below `frames`.
    unsafe {
        for f0 in (0..whole).step_by(2) {
            aggregate_frames_avx2::<2>(out, x, at, v, f0);
        }
        for f0 in whole..frames {
            aggregate_frames_avx2::<1>(out, x, at, v, f0);
        }
    }
}

/// Frames f0 .. f0 + R of `aggregate_avx2`, their 4R accumulators in registers.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn aggregate_frames_avx2<const R: usize>(
    out: &mut [f32],
    x: &Strided<'_>,
    at: &[f32],
    v: usize,
    f0: usize,
) {
    use std::arch::x86_64::*;
    const Q: usize = LANES / 8;
    let mut masks = [_mm256_setzero_si256(); Q];
    for (q, m) in masks.iter_mut().enumerate() {
        *m = lane_mask8(v.saturating_sub(8 * q));
    }
    // SAFETY: frames f0 .. f0 + R of out and of each subset's plane are inside them (the
    // caller's); masked loads and stores touch only their first V lanes.
    unsafe {
        let mut acc = [[_mm256_setzero_ps(); Q]; R];
        for (r, a) in acc.iter_mut().enumerate() {
            let o = out.as_ptr().add((f0 + r) * v);
            for q in 0..Q {
                a[q] = _mm256_maskload_ps(o.add(8 * q), masks[q]);
            }
        }
        for k in 0..x.subsets {
            let xk = x.data.as_ptr().add(x.first + k * x.subset + f0 * v);
            for w in 0..v {
                let row = at.as_ptr().add((k * v + w) * LANES);
                let a_row = [
                    _mm256_loadu_ps(row),
                    _mm256_loadu_ps(row.add(8)),
                    _mm256_loadu_ps(row.add(16)),
                    _mm256_loadu_ps(row.add(24)),
                ];
                for (r, a) in acc.iter_mut().enumerate() {
                    let e = _mm256_set1_ps(*xk.add(r * v + w));
                    for q in 0..Q {
                        a[q] = _mm256_fmadd_ps(e, a_row[q], a[q]);
                    }
                }
            }
        }
        for (r, a) in acc.iter().enumerate() {
            let o = out.as_mut_ptr().add((f0 + r) * v);
            for q in 0..Q {
                _mm256_maskstore_ps(o.add(8 * q), masks[q], a[q]);
            }
        }
    }
}
