//! Convolutions as GEMMs. Where the CPU has AVX-512 or AVX2 + FMA (`Cpu::isa`), 1x1
//! and K x 1 convs run on the executor's own GEMM (`packed_gemm`) with bias, residual and ReLU
//! fused into its write-back: a 1x1 conv's rows are the input's channel rows, a K x 1 conv's
//! rows (c, j) are tap j of channel c read in place from the zero-padded frames split into
//! stride phases (no im2col). Elsewhere the same products go through the `gemm` crate (one
//! GEMM per tap, bias and residual written first, the ReLU a last pass). Node-collapsing convs
//! run as one GEMM for every window over the input rows gathered per output frame (3D convs
//! are in `volume`). Depthwise and grouped node convs, whose GEMMs would be a row each, are
//! direct loops.

use std::sync::Arc;

use mmgcn_reference::HostTensor;

use rayon::prelude::*;

use super::Isa;
use super::arena::{AlignedVec, PackedOnly};
use super::matmul::{View, matmul, matmul_sum};
use super::packed_gemm;
use super::temporal_shape::{TemporalShape, fused_epilogue};
use super::winograd;
use super::{Cpu, CpuTensor, for_parts};
use crate::error::Result;
use crate::ops::Activation;
use crate::ops::conv::{NodeConv, Pointwise, Temporal};

/// y (N, Cout, cols) := bias[o] + residual, in parallel over rows. False when there is
/// neither (the product then overwrites y).
pub(super) fn prefill(
    y: &mut [f32],
    cols: usize,
    cout: usize,
    bias: Option<&CpuTensor>,
    residual: Option<&CpuTensor>,
) -> bool {
    if bias.is_none() && residual.is_none() {
        return false;
    }
    y.par_chunks_mut(cols).enumerate().for_each(|(row, out)| {
        let b = bias.map_or(0.0, |b| b.data()[row % cout]);
        match residual {
            Some(r) => {
                let src = &r.data()[row * cols..][..cols];
                out.iter_mut().zip(src).for_each(|(o, &s)| *o = s + b);
            }
            None => out.fill(b),
        }
    });
    true
}

pub(super) fn relu(y: &mut [f32], act: Activation) {
    if act.is_relu() {
        y.par_chunks_mut(1 << 14)
            .for_each(|c| c.iter_mut().for_each(|v| *v = v.max(0.0)));
    }
}

/// x: (N, Cin, T, V); w: (Cout, Cin) -> (N, Cout, ceil(T / stride), V).
pub(super) fn pointwise(
    cpu: &Cpu,
    x: &CpuTensor,
    w: &CpuTensor,
    bias: Option<&CpuTensor>,
    residual: Option<&CpuTensor>,
    p: Pointwise,
) -> CpuTensor {
    let [n, cin, t, v] = dims4(x);
    let cout = w.shape()[0];
    let to = t.div_ceil(p.t_stride);
    let cols = to * v;
    let mut y = cpu.buffer(n * cout * cols);
    let strided = p.t_stride > 1;
    let gathered = if strided { cin * cols } else { 0 };
    // The product's rows: every channel's frames 0, stride, 2 * stride, ... side by side
    // (gathered into `s`), or the window's channel rows in place; (data, row length).
    let rows = |b: usize, s: &'_ mut [f32]| -> (bool, usize) {
        let xb = &x.data()[b * cin * t * v..][..cin * t * v];
        if !strided {
            return (false, t * v);
        }
        for (c, row) in s[..gathered].chunks_mut(cols).enumerate() {
            for (i, out) in row.chunks_mut(v).enumerate() {
                let at = (c * t + i * p.t_stride) * v;
                out.copy_from_slice(&xb[at..at + v]);
            }
        }
        (true, cols)
    };
    let window = |b: usize| &x.data()[b * cin * t * v..][..cin * t * v];
    // At the AVX2 level the `gemm` crate's AVX2 GEMM ran the models' large 1x1 convs in
    // 0.78-0.85x the packed GEMM's time (docs/performance.md), so they take it there.
    if let Some(isa) = cpu.isa().filter(|&i| i == Isa::Avx512) {
        let packed = packed_lhs(cpu, w, (1, cout, cin));
        let pack = packed_gemm::scratch_len(cols, cin, cpu.threads());
        for_parts(cpu, &mut y, n, gathered + pack, |b, yb, s, threaded| {
            let (s, pack) = s.split_at_mut(gathered);
            let (was_gathered, ld) = rows(b, s);
            let rhs = packed_gemm::Rhs {
                data: if was_gathered { s } else { window(b) },
                row: |r| r * ld,
                in_place: false,
            };
            let epilogue = fused_epilogue(bias, residual, p.act, b, cout * cols);
            let threads = if threaded { cpu.threads() } else { 1 };
            packed_gemm::gemm(
                isa,
                yb,
                &packed,
                (cout, cols, cin),
                &rhs,
                epilogue,
                pack,
                threads,
            );
        });
        return cpu.tensor(&[n, cout, to, v], y);
    }
    let acc = prefill(&mut y, cols, cout, bias, residual);
    let lhs = View::row_major(w.data(), 0, cin);
    for_parts(cpu, &mut y, n, gathered, |b, yb, s, threaded| {
        let (was_gathered, ld) = rows(b, s);
        let data = if was_gathered { &*s } else { window(b) };
        let rhs = View::row_major(data, 0, ld);
        matmul((cout, cols, cin), yb, 0, cols, lhs, rhs, acc, threaded);
    });
    relu(&mut y, p.act);
    cpu.tensor(&[n, cout, to, v], y)
}

/// A 1x1 conv's weights (Cout, Cin) held in the AVX-512 GEMM's packed layout alone (what
/// [`pointwise`] reads at that level; the row-major data is rebuilt if anything else reads it).
pub(super) fn packed_pointwise_weights(cpu: &Cpu, host: &HostTensor) -> Result<CpuTensor> {
    let (cout, cin) = (host.shape()[0], host.shape()[1]);
    let len = packed_gemm::packed_len(1, cout, cin);
    cpu.reserve("upload", len)?;
    let mut packed = AlignedVec::zeroed(len);
    packed_gemm::pack_lhs(&mut packed, host.data(), (1, cout, cin));
    let unpack = move |p: &[f32]| packed_gemm::unpack_lhs(p, (cout, cin));
    Ok(cpu.packed_tensor(host.shape(), PackedOnly::new(PACKED_GEMM, packed, unpack)))
}

/// The name of the packed GEMM's weight layout (`Cpu::packed_weights`): the 1x1 convs' and the
/// grouped K x 1 convs' weights.
const PACKED_GEMM: &str = "packed_gemm";

/// w (groups * m, k) packed for the AVX-512 GEMM, once per weight tensor.
fn packed_lhs(cpu: &Cpu, w: &CpuTensor, dims: (usize, usize, usize)) -> Arc<AlignedVec> {
    let len = packed_gemm::packed_len(dims.0, dims.1, dims.2);
    cpu.packed_weights(w, PACKED_GEMM, len, |dst| {
        packed_gemm::pack_lhs(dst, w.data(), dims)
    })
}

/// x: (N, Cin, T, V); w: (Cout, Cin/groups, K) -> (N, Cout, Tout, V).
///
/// One GEMM per tap, `y += W[:, :, k] · x shifted by k*dilation frames`, over a copy of the
/// input padded with zero frames and split into stride phases (none when the stride is 1 and
/// there is no padding), so no im2col matrix K times the input is built.
pub(super) fn temporal(
    cpu: &Cpu,
    x: &CpuTensor,
    w: &CpuTensor,
    bias: Option<&CpuTensor>,
    residual: Option<&CpuTensor>,
    p: Temporal,
    to: usize,
) -> CpuTensor {
    let [n, cin, t, v] = dims4(x);
    let (cout, cin_g, k) = (w.shape()[0], w.shape()[1], w.shape()[2]);
    let mut y = cpu.buffer(n * cout * to * v);
    let shape = TemporalShape {
        x: (cin, t, v),
        w: (cout, cin_g, k),
        to,
        p,
    };
    if let Some(isa) = cpu
        .isa()
        .filter(|_| cpu.winograd() && winograd::applies(&shape))
    {
        winograd::temporal(isa, cpu, &mut y, x, w, (bias, residual), &shape);
        return cpu.tensor(&[n, cout, to, v], y);
    }
    if let Some(isa) = cpu.isa().filter(|_| cin_g > 1) {
        temporal_fused(isa, cpu, &mut y, x, w, (bias, residual), &shape);
        return cpu.tensor(&[n, cout, to, v], y);
    }
    let acc = prefill(&mut y, to * v, cout, bias, residual);
    if cin_g == 1 {
        depthwise(&mut y, x, w, &shape, acc);
    } else {
        temporal_taps(cpu, &mut y, x, w, &shape, acc);
        relu(&mut y, p.act);
    }
    cpu.tensor(&[n, cout, to, v], y)
}

/// Elements of scratch the Winograd form takes for this conv on `cpu`'s threads (its
/// transformed input and GEMM outputs per thread, and its transformed weights); 0 where the
/// direct form runs.
pub(super) fn winograd_scratch(
    cpu: &Cpu,
    x: &CpuTensor,
    w: &CpuTensor,
    p: Temporal,
    to: usize,
) -> usize {
    let [_, cin, t, v] = dims4(x);
    let shape = TemporalShape {
        x: (cin, t, v),
        w: (w.shape()[0], w.shape()[1], w.shape()[2]),
        to,
        p,
    };
    // `cpu_kernels_level`, not `isa`: asking does not count as choosing an AVX-512 kernel.
    if !cpu.winograd()
        || cpu.cpu_kernels_level() == super::CpuKernels::Portable
        || !winograd::applies(&shape)
    {
        return 0;
    }
    let weights = 5 * w.numel() / 3;
    cpu.threads() * winograd::scratch_len(&shape, cpu.threads()) + weights
}

/// y := act(bias + residual + conv) on the packed GEMM (`isa`'s kernel): per window and group, one product
/// of the group's weights (Cout/groups x Cin/groups * K, row-major as stored) with the rows
/// (c, j) of the phased window, tap j of channel c each (no im2col: the packing reads them).
fn temporal_fused(
    isa: Isa,
    cpu: &Cpu,
    y: &mut [f32],
    x: &CpuTensor,
    w: &CpuTensor,
    (bias, residual): (Option<&CpuTensor>, Option<&CpuTensor>),
    s: &TemporalShape,
) {
    let ((cin, t, v), (cout, cin_g, k), p) = (s.x, s.w, s.p);
    let (cols, cout_g, depth) = (s.to * v, cout / p.groups, cin_g * k);
    let packed = packed_lhs(cpu, w, (p.groups, cout_g, depth));
    let phased_len = s.phased_len();
    let pack = packed_gemm::scratch_len(cols, depth, cpu.threads());
    let n = y.len() / (cout * cols);
    for_parts(cpu, y, n, phased_len + pack, |b, yb, scratch, threaded| {
        let (phased, pack) = scratch.split_at_mut(phased_len);
        let xb = &x.data()[b * cin * t * v..][..cin * t * v];
        let data = s.phased(phased, xb);
        let threads = if threaded { cpu.threads() } else { 1 };
        let whole = fused_epilogue(bias, residual, p.act, b, cout * cols);
        for (g, yg) in yb.chunks_mut(cout_g * cols).enumerate() {
            let rhs = packed_gemm::Rhs {
                data,
                row: |r: usize| s.tap_row(g * cin_g + r / k, r % k),
                in_place: k > 1,
            };
            let epilogue = packed_gemm::Epilogue {
                bias: whole.bias.map(|b| &b[g * cout_g..][..cout_g]),
                residual: whole
                    .residual
                    .map(|r| &r[g * cout_g * cols..][..cout_g * cols]),
                relu: whole.relu,
            };
            let a = packed_gemm::group_of(&packed, g, (cout_g, depth));
            packed_gemm::gemm(
                isa,
                yg,
                a,
                (cout_g, cols, depth),
                &rhs,
                epilogue,
                pack,
                threads,
            );
        }
    });
}

/// `y += sum_j W[:, :, j] · x[frames o * stride + j * dilation - padding]`: one threaded sum of
/// K GEMMs per group, with no im2col matrix K times the input. The zero-padded window is split
/// by frame into `stride` phases (phase q holds padded frames q, q + stride, ...), so tap j
/// reads phase `(j * dilation) % stride` from frame `(j * dilation) / stride` on, a plain
/// strided view. Stride 1 is one phase: the padded window itself (the input, when unpadded).
fn temporal_taps(
    cpu: &Cpu,
    y: &mut [f32],
    x: &CpuTensor,
    w: &CpuTensor,
    s: &TemporalShape,
    acc: bool,
) {
    let ((cin, t, v), (cout, cin_g, k), p) = (s.x, s.w, s.p);
    let (cols, cout_g) = (s.to * v, cout / p.groups);
    let per_phase = s.per_phase();
    let n = y.len() / (cout * cols);
    for_parts(cpu, y, n, s.phased_len(), |b, yb, phased, threaded| {
        let xb = &x.data()[b * cin * t * v..][..cin * t * v];
        let phased = s.phased(phased, xb);
        for g in 0..p.groups {
            let terms: Vec<_> = (0..k)
                .map(|j| {
                    // W[o, c, j] of the group's rows, read in place: stride K between channels.
                    let lhs = View {
                        data: w.data(),
                        offset: g * cout_g * cin_g * k + j,
                        rows: cin_g * k,
                        cols: k,
                    };
                    let rhs = View::row_major(phased, s.tap_row(g * cin_g, j), per_phase * v);
                    (lhs, rhs)
                })
                .collect();
            let dst = g * cout_g * cols;
            matmul_sum((cout_g, cols, cin_g), yb, dst, cols, &terms, acc, threaded);
        }
    });
}

/// One input channel per group: y[b, o, t, :] += sum_j w[o, j] x[b, o / (Cout/groups), src(t, j), :],
/// then the activation. A tap's output frames that read inside x are one run, so at stride 1
/// it is one long multiply-add of rows (frames of V floats one after another).
fn depthwise(y: &mut [f32], x: &CpuTensor, w: &CpuTensor, s: &TemporalShape, acc: bool) {
    let ((cin, t, v), (cout, _, k), p) = (s.x, s.w, s.p);
    let per_group = cout / p.groups;
    y.par_chunks_mut(s.to * v)
        .enumerate()
        .for_each(|(row, out)| {
            let (b, o) = (row / cout, row % cout);
            let xc = &x.data()[(b * cin + o / per_group) * t * v..][..t * v];
            if !acc {
                out.fill(0.0);
            }
            for j in 0..k {
                let wj = w.data()[o * k + j];
                let (lo, hi) = s.valid_frames(j);
                if lo >= hi {
                    continue;
                }
                let first = lo * p.stride + j * p.dilation - p.padding;
                let dst = &mut out[lo * v..hi * v];
                if p.stride == 1 {
                    let src = &xc[first * v..][..dst.len()];
                    dst.iter_mut().zip(src).for_each(|(d, &e)| *d += wj * e);
                } else {
                    for (i, frame) in dst.chunks_mut(v).enumerate() {
                        let src = &xc[(first + i * p.stride) * v..][..v];
                        frame.iter_mut().zip(src).for_each(|(d, &e)| *d += wj * e);
                    }
                }
            }
            if p.act.is_relu() {
                out.iter_mut().for_each(|e| *e = e.max(0.0));
            }
        });
}

/// x: (N, Cin, T, V); w: (Cout, Cin/groups, K, V) -> (N, Cout, Tout, 1).
pub(super) fn node_conv(
    cpu: &Cpu,
    x: &CpuTensor,
    w: &CpuTensor,
    bias: Option<&CpuTensor>,
    p: NodeConv,
    to: usize,
) -> CpuTensor {
    let [n, _, _, _] = dims4(x);
    let cout = w.shape()[0];
    let mut y = cpu.buffer(n * cout * to);
    let acc = prefill(&mut y, to, cout, bias, None);
    if p.groups > 1 {
        node_conv_grouped(&mut y, x, w, p, (to, acc));
    } else {
        node_conv_dense(cpu, &mut y, x, w, p, (to, acc));
    }
    relu(&mut y, p.act);
    cpu.tensor(&[n, cout, to, 1], y)
}

/// Lanes of the grouped node conv's sums over nodes: one AVX2 vector, two SSE ones.
const NODE_LANES: usize = 8;

/// The grouped (TFGCN's depthwise) node conv: y (N, Cout, Tout) (+)= each output frame's
/// taps, summed over the nodes NODE_LANES at a time in lanes the compiler keeps in vector
/// registers, one horizontal sum an output (a scalar sum of V products per tap took 1.5-1.8x
/// this time at TFGCN's shapes).
fn node_conv_grouped(
    y: &mut [f32],
    x: &CpuTensor,
    w: &CpuTensor,
    p: NodeConv,
    (to, acc): (usize, bool),
) {
    let [_, cin, t, v] = dims4(x);
    let (cout, cin_g, k) = (w.shape()[0], w.shape()[1], w.shape()[2]);
    let per_group = cout / p.groups;
    let avx2 = super::avx2_detected();
    y.par_chunks_mut(to).enumerate().for_each(|(row, out)| {
        let (b, o) = (row / cout, row % cout);
        let c0 = (o / per_group) * cin_g;
        let xs = &x.data()[(b * cin + c0) * t * v..][..cin_g * t * v];
        let ws = &w.data()[o * cin_g * k * v..][..cin_g * k * v];
        let frames = (t, v, k, p);
        #[cfg(target_arch = "x86_64")]
        if avx2 {
            // SAFETY: the CPU has AVX2 (checked above).
            return unsafe { grouped_row_avx2(out, xs, ws, frames, acc) };
        }
        let _ = avx2;
        grouped_row(out, xs, ws, frames, acc);
    });
}

/// [`grouped_row`] compiled for AVX2: the same multiplies and adds in the same order (no FMA),
/// so every level gets the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn grouped_row_avx2(
    out: &mut [f32],
    xs: &[f32],
    ws: &[f32],
    frames: (usize, usize, usize, NodeConv),
    acc: bool,
) {
    grouped_row(out, xs, ws, frames, acc)
}

/// One output row of the grouped node conv: out[f] (+)= sum over the group's channels c and
/// taps j of x[c, f * stride + j - padding, :] · w[c, j, :] (xs: (Cin/groups, T, V), ws:
/// (Cin/groups, K, V)).
#[inline(always)]
fn grouped_row(
    out: &mut [f32],
    xs: &[f32],
    ws: &[f32],
    (t, v, k, p): (usize, usize, usize, NodeConv),
    acc: bool,
) {
    let cin_g = ws.len() / (k * v);
    for (f, dst) in out.iter_mut().enumerate() {
        let mut lanes = [0f32; NODE_LANES];
        let mut rest = 0f32;
        for c in 0..cin_g {
            for j in 0..k {
                let Some(s) = (f * p.stride + j).checked_sub(p.padding).filter(|&s| s < t) else {
                    continue;
                };
                let xr = &xs[(c * t + s) * v..][..v];
                let wr = &ws[(c * k + j) * v..][..v];
                rest += lane_products(&mut lanes, xr, wr);
            }
        }
        let sum = lanes.iter().sum::<f32>() + rest;
        *dst = if acc { *dst + sum } else { sum };
    }
}

/// lanes[l] += x[i] w[i] for every i = l (mod NODE_LANES) of the whole chunks; returns the
/// sum of the products past them.
#[inline(always)]
fn lane_products(lanes: &mut [f32; NODE_LANES], x: &[f32], w: &[f32]) -> f32 {
    let (xc, wc) = (x.chunks_exact(NODE_LANES), w.chunks_exact(NODE_LANES));
    let rest = xc
        .remainder()
        .iter()
        .zip(wc.remainder())
        .map(|(a, b)| a * b)
        .sum();
    for (a, b) in xc.zip(wc) {
        for l in 0..NODE_LANES {
            lanes[l] += a[l] * b[l];
        }
    }
    rest
}

/// The dense node conv as one GEMM over every window's output frames: y (N, Cout, Tout) (+)=
/// w (Cout, Cin K V) · the columns [`node_rows`] gathers (one per window and output frame),
/// the product then added into y's windows. (A GEMM per window, 1-6 columns each at PGCN's
/// pyramid heads, read the weights once a window and took 1.1-1.7x this time.)
fn node_conv_dense(
    cpu: &Cpu,
    y: &mut [f32],
    x: &CpuTensor,
    w: &CpuTensor,
    p: NodeConv,
    (to, acc): (usize, bool),
) {
    let [n, cin, t, v] = dims4(x);
    let (cout, k) = (w.shape()[0], w.shape()[2]);
    let (rows, cols) = (cin * k * v, n * to);
    let mut scratch = cpu.scratch(rows * cols + cout * cols);
    let (gathered, product) = scratch.data.split_at_mut(rows * cols);
    gathered
        .par_chunks_mut(rows * to)
        .zip(x.data().par_chunks(cin * t * v))
        .for_each(|(g, xb)| node_rows(g, xb, (cin, t, v), (k, to), p));
    // Row (b, f) of the product is window b's frame f, its columns the output channels:
    // gathered (N Tout, Cin K V) · w^T.
    let lhs = View::row_major(gathered, 0, rows);
    let rhs = View {
        data: w.data(),
        offset: 0,
        rows: 1,
        cols: rows,
    };
    matmul((cols, cout, rows), product, 0, cout, lhs, rhs, false, true);
    y.par_chunks_mut(cout * to).enumerate().for_each(|(b, yb)| {
        for (o, out) in yb.chunks_mut(to).enumerate() {
            for (f, d) in out.iter_mut().enumerate() {
                let s = product[(b * to + f) * cout + o];
                *d = if acc { *d + s } else { s };
            }
        }
    });
}

/// `g` (Tout, Cin K V) := the input each output frame's taps read, frame f's (c, j) run of
/// V nodes a frame row of x (zero where the tap reads padding).
fn node_rows(
    g: &mut [f32],
    xb: &[f32],
    (cin, t, v): (usize, usize, usize),
    (k, to): (usize, usize),
    p: NodeConv,
) {
    for (f, frame) in g[..to * cin * k * v].chunks_mut(cin * k * v).enumerate() {
        for (cj, run) in frame.chunks_mut(v).enumerate() {
            let (c, j) = (cj / k, cj % k);
            match (f * p.stride + j).checked_sub(p.padding).filter(|&s| s < t) {
                Some(s) => run.copy_from_slice(&xb[(c * t + s) * v..][..v]),
                None => run.fill(0.0),
            }
        }
    }
}

pub(super) fn dims4(x: &CpuTensor) -> [usize; 4] {
    let s = x.shape();
    [s[0], s[1], s[2], s[3]]
}
