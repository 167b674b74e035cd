//! The volume ops of the image encoder: conv3d and 3D max pooling. 3D convs run
//! as the AVX-512 direct convolution (`direct3d`) where the CPU has it, else as GEMMs over
//! im2col columns built one block of output positions at a time (the whole matrix of the
//! image encoder's conv3 would be 0.4 GB). Pooling is a direct loop, parallel
//! over (sample, channel) planes.

use rayon::prelude::*;

use super::conv::{prefill, relu};
use super::direct3d;
use super::matmul::{View, matmul};
use super::{AlignedVec, Cpu, CpuTensor, Isa, PackedOnly, for_parts};
use crate::backend::Window3d;
use crate::error::Result;
use crate::ops::volume::Conv3d;
use mmgcn_reference::HostTensor;

/// im2col columns of conv3d are built for blocks of output positions of about this many
/// elements (32 MiB): wide enough that each thread's share of a block keeps the GEMM's packed
/// panels busy, small enough for the last-level cache.
pub(super) const CONV3D_COLUMN_BLOCK: usize = 1 << 23;

/// x: (N, Cin, D, H, W); w: (Cout, Cin, KD, KH, KW) -> (N, Cout, OD, OH, OW).
pub(super) fn conv3d(
    cpu: &Cpu,
    x: &CpuTensor,
    w: &CpuTensor,
    bias: Option<&CpuTensor>,
    p: Conv3d,
    out: [usize; 5],
) -> CpuTensor {
    let s = x.shape();
    let (n, cin, d, h, wd) = (s[0], s[1], s[2], s[3], s[4]);
    let [cout, _, kd, kh, kw] = [0, 1, 2, 3, 4].map(|i| w.shape()[i]);
    let [_, _, od, oh, ow] = out;
    let cols = od * oh * ow;
    let rows = cin * kd * kh * kw;
    let mut y = cpu.buffer(n * cout * cols);
    if let Some(isa) = cpu.isa() {
        conv3d_direct(isa, cpu, &mut y, x, w, bias, p, out);
        return cpu.tensor(&out, y);
    }
    let acc = prefill(&mut y, cols, cout, bias, None);
    let block = (CONV3D_COLUMN_BLOCK / rows).clamp(64.min(cols), cols);
    let mut col = cpu.scratch(rows * block);
    let lhs = View::row_major(w.data(), 0, rows);
    let (sw, phase_len) = (p.stride[2], wd.div_ceil(p.stride[2]));
    let geometry = Im2col3d {
        input: [d, h, wd],
        kernel: [kd, kh, kw],
        out: [od, oh, ow],
        p,
        phase_len,
    };
    // Strided along W, each input row is split into its stride phases first, so every run
    // of im2col columns is a contiguous copy, not a strided gather.
    let mut phased = cpu.scratch(if sw > 1 {
        cin * d * h * sw * phase_len
    } else {
        0
    });
    for b in 0..n {
        let xb = &x.data()[b * cin * d * h * wd..][..cin * d * h * wd];
        let rows_of_x: &[f32] = if sw > 1 {
            split_row_phases(&mut phased.data, xb, wd, sw);
            &phased.data
        } else {
            xb
        };
        for c0 in (0..cols).step_by(block) {
            let len = block.min(cols - c0);
            col.data[..rows * len]
                .par_chunks_mut(len)
                .enumerate()
                .for_each(|(r, row)| geometry.fill_row(row, r, c0, rows_of_x));
            let rhs = View::row_major(&col.data, 0, len);
            matmul(
                (cout, len, rows),
                &mut y,
                b * cout * cols + c0,
                cols,
                lhs,
                rhs,
                acc,
                true,
            );
        }
    }
    relu(&mut y, p.act);
    cpu.tensor(&out, y)
}

/// One conv3d's im2col geometry, over input rows already split into their W-stride phases
/// (`phase_len` each; one phase when the W stride is 1).
struct Im2col3d {
    input: [usize; 3],
    kernel: [usize; 3],
    out: [usize; 3],
    p: Conv3d,
    phase_len: usize,
}

impl Im2col3d {
    /// The input position along axis `a` read by output `o` at kernel tap `j`, if inside.
    fn source(&self, o: usize, j: usize, a: usize) -> Option<usize> {
        (o * self.p.stride[a] + j)
            .checked_sub(self.p.padding[a])
            .filter(|&s| s < self.input[a])
    }

    /// Row `r` (one (c, kd, kh, kw) tap) of the im2col matrix, columns `c0..c0 + row.len()`.
    fn fill_row(&self, row: &mut [f32], r: usize, c0: usize, rows_of_x: &[f32]) {
        let [kd, kh, kw] = self.kernel;
        let [d, h, wd] = self.input;
        let [_, oh, ow] = self.out;
        let (sw, pw, phase_len) = (self.p.stride[2], self.p.padding[2], self.phase_len);
        let (q, pp, a, c) = (
            r % kw,
            (r / kw) % kh,
            (r / (kw * kh)) % kd,
            r / (kw * kh * kd),
        );
        let len = row.len();
        // Runs of positions along one output row (z, y): one bounds check of z and y per run.
        let (mut pos, mut i) = (c0, 0);
        while i < len {
            let (z, yy, x0) = (pos / (oh * ow), (pos / ow) % oh, pos % ow);
            let run = (ow - x0).min(len - i);
            let seg = &mut row[i..i + run];
            match (self.source(z, a, 0), self.source(yy, pp, 1)) {
                (Some(zs), Some(ys)) => {
                    // Phases of input row (c, zs, ys), `phase_len` each.
                    let src = &rows_of_x[((c * d + zs) * h + ys) * sw * phase_len..];
                    // Output columns whose source x = col*sw + q - pw is inside: zeros
                    // before and after, a copy from one phase between.
                    let inside = |col: usize| col.clamp(x0, x0 + run) - x0;
                    let hi = inside((wd + pw).saturating_sub(q).div_ceil(sw));
                    let lo = inside(pw.saturating_sub(q).div_ceil(sw)).min(hi);
                    seg[..lo].fill(0.0);
                    seg[hi..].fill(0.0);
                    if lo < hi {
                        let first = (x0 + lo) * sw + q - pw;
                        let at = (first % sw) * phase_len + first / sw;
                        seg[lo..hi].copy_from_slice(&src[at..at + hi - lo]);
                    }
                }
                _ => seg.fill(0.0),
            }
            pos += run;
            i += run;
        }
    }
}

/// y (N, Cout, OD, OH, OW) := act(bias + conv3d(x, w)) by the AVX-512 direct kernel, window
/// by window, each window's rows padded in W first (when padded), the weights packed on the
/// first call for them (`Cpu::packed_weights`).
/// The kernel writes every element with bias and ReLU applied: no fill before, no pass after.
#[allow(clippy::too_many_arguments)]
fn conv3d_direct(
    isa: Isa,
    cpu: &Cpu,
    y: &mut [f32],
    x: &CpuTensor,
    w: &CpuTensor,
    bias: Option<&CpuTensor>,
    p: Conv3d,
    out: [usize; 5],
) {
    let s = x.shape();
    let shape = direct3d::Shape {
        x: [s[1], s[2], s[3], s[4]],
        w: [0, 1, 2, 3, 4].map(|i| w.shape()[i]),
        out: [out[2], out[3], out[4]],
        p,
    };
    let dims = shape.weights();
    let packed = cpu.packed_weights(w, DIRECT3D, direct3d::packed_len(dims), |dst| {
        direct3d::pack_weights(dst, w.data(), dims)
    });
    let mut padded = cpu.scratch(shape.padded_len());
    let per_window = shape.x.iter().product::<usize>();
    let out_window = out[1..].iter().product::<usize>();
    let bias = bias.map(|b| b.data());
    for (b, yb) in y.chunks_mut(out_window).enumerate() {
        let xb = &x.data()[b * per_window..][..per_window];
        let rows: &[f32] = if shape.padded_len() > 0 {
            direct3d::pad_rows(&mut padded.data, xb, &shape);
            &padded.data
        } else {
            xb
        };
        let threads = cpu.threads();
        direct3d::conv3d_window(yb, rows, &packed, &shape, bias, (isa, threads));
    }
}

/// Conv3d weights (Cout, Cin, KD, KH, KW) held in the direct kernel's packed layout alone
/// (MMGCN's image encoder: 66 MiB that would otherwise sit beside their packed copy); the
/// row-major data is rebuilt from it, exactly, only if something else reads it.
pub(super) fn packed_weights_tensor(cpu: &Cpu, host: &HostTensor) -> Result<CpuTensor> {
    let s = host.shape();
    let dims = (s[0], s[1], s[2] * s[3] * s[4]);
    let len = direct3d::packed_len(dims);
    cpu.reserve("upload", len)?;
    let mut packed = AlignedVec::zeroed(len);
    direct3d::pack_weights(&mut packed, host.data(), dims);
    let unpack = move |p: &[f32]| direct3d::unpack_weights(p, dims);
    Ok(cpu.packed_tensor(s, PackedOnly::new(DIRECT3D, packed, unpack)))
}

/// The name of the direct kernel's packed weights (`Cpu::packed_weights`).
const DIRECT3D: &str = "direct3d";

/// `out` (rows, sw, ceil(W / sw)) := each row of x (rows, W) split into its `sw` phases: phase
/// q holds elements q, q + sw, ... (zero-filled to the phase length).
fn split_row_phases(out: &mut [f32], x: &[f32], wd: usize, sw: usize) {
    let phase_len = wd.div_ceil(sw);
    out[..x.len() / wd * sw * phase_len]
        .par_chunks_mut(sw * phase_len)
        .zip(x.par_chunks(wd))
        .for_each(|(phases, row)| {
            for (q, phase) in phases.chunks_mut(phase_len).enumerate() {
                let src = row[q.min(wd)..].iter().step_by(sw);
                let filled = src.len();
                phase.iter_mut().zip(src).for_each(|(o, &e)| *o = e);
                phase[filled..].fill(0.0);
            }
        });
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
