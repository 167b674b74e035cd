//! Convolutions as GEMMs: 1x1 directly on the input (or on its strided rows), K x 1 and
//! node-collapsing convs over im2col columns, 3D convs over im2col columns built one block
//! of output positions at a time (the whole matrix of the image encoder's conv3 would be
//! 0.4 GB). Bias and residual are written into the output first and the product added to
//! them; the ReLU is a last pass. Depthwise and grouped node convs, whose GEMMs would be a
//! row each, are direct loops.

use rayon::prelude::*;

use super::matmul::{View, matmul};
use super::{Cpu, CpuTensor};
use crate::ops::Activation;
use crate::ops::conv::{NodeConv, Pointwise, Temporal};
use crate::ops::volume::Conv3d;

/// y (N, Cout, cols) := bias[o] + residual, in parallel over rows. False when there is
/// neither (the product then overwrites y).
fn prefill(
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
    let acc = prefill(&mut y, cols, cout, bias, residual);
    let lhs = View::row_major(w.data(), 0, cin);
    let mut rows = (p.t_stride > 1).then(|| cpu.scratch(cin * cols));
    for b in 0..n {
        let rhs = match rows.as_mut() {
            None => View::row_major(x.data(), b * cin * t * v, t * v),
            Some(s) => {
                // Frames 0, stride, 2 * stride, ... of every channel, side by side.
                let src = &x.data()[b * cin * t * v..][..cin * t * v];
                s.data
                    .par_chunks_mut(cols)
                    .enumerate()
                    .for_each(|(c, row)| {
                        for (i, out) in row.chunks_mut(v).enumerate() {
                            let at = (c * t + i * p.t_stride) * v;
                            out.copy_from_slice(&src[at..at + v]);
                        }
                    });
                View::row_major(&s.data, 0, cols)
            }
        };
        matmul(
            (cout, cols, cin),
            &mut y,
            b * cout * cols,
            cols,
            lhs,
            rhs,
            acc,
        );
    }
    relu(&mut y, p.act);
    cpu.tensor(&[n, cout, to, v], y)
}

/// x: (N, Cin, T, V); w: (Cout, Cin/groups, K) -> (N, Cout, Tout, V).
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
    let cols = to * v;
    let mut y = cpu.buffer(n * cout * cols);
    let acc = prefill(&mut y, cols, cout, bias, residual);
    // Source frame of output frame `o` and tap `j`, if inside the input.
    let src = |o: usize, j: usize| {
        (o * p.stride + j * p.dilation)
            .checked_sub(p.padding)
            .filter(|&s| s < t)
    };
    if cin_g == 1 {
        depthwise(
            &mut y,
            x,
            w,
            (n, cin, t, v),
            (cout, k, to),
            &src,
            acc,
            p.groups,
        );
        relu(&mut y, p.act);
        return cpu.tensor(&[n, cout, to, v], y);
    }
    let cout_g = cout / p.groups;
    let direct = k == 1 && p.stride == 1 && p.padding == 0;
    let mut col = (!direct).then(|| cpu.scratch(cin_g * k * cols));
    for b in 0..n {
        for g in 0..p.groups {
            let x0 = (b * cin + g * cin_g) * t * v;
            let rhs = match col.as_mut() {
                None => View::row_major(x.data(), x0, t * v),
                Some(s) => {
                    s.data
                        .par_chunks_mut(cols)
                        .enumerate()
                        .for_each(|(r, row)| {
                            let (c, j) = (r / k, r % k);
                            for (o, out) in row.chunks_mut(v).enumerate() {
                                match src(o, j) {
                                    Some(f) => {
                                        let at = x0 + (c * t + f) * v;
                                        out.copy_from_slice(&x.data()[at..at + v]);
                                    }
                                    None => out.fill(0.0),
                                }
                            }
                        });
                    View::row_major(&s.data, 0, cols)
                }
            };
            let lhs = View::row_major(w.data(), g * cout_g * cin_g * k, cin_g * k);
            let dst = (b * cout + g * cout_g) * cols;
            matmul((cout_g, cols, cin_g * k), &mut y, dst, cols, lhs, rhs, acc);
        }
    }
    relu(&mut y, p.act);
    cpu.tensor(&[n, cout, to, v], y)
}

/// One input channel per group: y[b, o, t, :] += sum_j w[o, j] x[b, o / (Cout/groups), src(t, j), :].
#[allow(clippy::too_many_arguments)]
fn depthwise(
    y: &mut [f32],
    x: &CpuTensor,
    w: &CpuTensor,
    (_, cin, t, v): (usize, usize, usize, usize),
    (cout, k, to): (usize, usize, usize),
    src: &(dyn Fn(usize, usize) -> Option<usize> + Sync),
    acc: bool,
    groups: usize,
) {
    let per_group = cout / groups;
    y.par_chunks_mut(to * v).enumerate().for_each(|(row, out)| {
        let (b, o) = (row / cout, row % cout);
        let xc = (b * cin + o / per_group) * t * v;
        if !acc {
            out.fill(0.0);
        }
        for j in 0..k {
            let wj = w.data()[o * k + j];
            for (f, dst) in out.chunks_mut(v).enumerate() {
                if let Some(s) = src(f, j) {
                    let xs = &x.data()[xc + s * v..][..v];
                    dst.iter_mut().zip(xs).for_each(|(d, &e)| *d += wj * e);
                }
            }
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
    let [n, cin, t, v] = dims4(x);
    let (cout, cin_g, k) = (w.shape()[0], w.shape()[1], w.shape()[2]);
    let src = |o: usize, j: usize| (o * p.stride + j).checked_sub(p.padding).filter(|&s| s < t);
    let mut y = cpu.buffer(n * cout * to);
    let acc = prefill(&mut y, to, cout, bias, None);
    if p.groups > 1 {
        let per_group = cout / p.groups;
        y.par_chunks_mut(to).enumerate().for_each(|(row, out)| {
            let (b, o) = (row / cout, row % cout);
            let c0 = (o / per_group) * cin_g;
            for (f, dst) in out.iter_mut().enumerate() {
                let mut s = if acc { *dst } else { 0.0 };
                for c in 0..cin_g {
                    for j in 0..k {
                        let Some(sf) = src(f, j) else { continue };
                        let xs = &x.data()[((b * cin + c0 + c) * t + sf) * v..][..v];
                        let ws = &w.data()[((o * cin_g + c) * k + j) * v..][..v];
                        s += xs.iter().zip(ws).map(|(a, b)| a * b).sum::<f32>();
                    }
                }
                *dst = s;
            }
        });
    } else {
        // Columns are output frames; rows are (c, j, node).
        let rows = cin * k * v;
        let mut col = cpu.scratch(rows * to);
        for b in 0..n {
            col.data
                .par_chunks_mut(to)
                .enumerate()
                .for_each(|(r, row)| {
                    let (c, j, node) = (r / (k * v), (r / v) % k, r % v);
                    for (f, out) in row.iter_mut().enumerate() {
                        *out =
                            src(f, j).map_or(0.0, |s| x.data()[((b * cin + c) * t + s) * v + node]);
                    }
                });
            let lhs = View::row_major(w.data(), 0, rows);
            let rhs = View::row_major(&col.data, 0, to);
            matmul((cout, to, rows), &mut y, b * cout * to, to, lhs, rhs, acc);
        }
    }
    relu(&mut y, p.act);
    cpu.tensor(&[n, cout, to, 1], y)
}

/// im2col columns of conv3d are built for blocks of output positions of about this many
/// elements (16 MiB), so the matrix stays in the last-level cache.
const CONV3D_COLUMN_BLOCK: usize = 1 << 22;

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
    let acc = prefill(&mut y, cols, cout, bias, None);
    let block = (CONV3D_COLUMN_BLOCK / rows).clamp(64.min(cols), cols);
    let mut col = cpu.scratch(rows * block);
    let lhs = View::row_major(w.data(), 0, rows);
    let axis = |o: usize, j: usize, a: usize, len: usize| {
        (o * p.stride[a] + j)
            .checked_sub(p.padding[a])
            .filter(|&s| s < len)
    };
    for b in 0..n {
        let xb = &x.data()[b * cin * d * h * wd..][..cin * d * h * wd];
        for c0 in (0..cols).step_by(block) {
            let len = block.min(cols - c0);
            col.data[..rows * len]
                .par_chunks_mut(len)
                .enumerate()
                .for_each(|(r, row)| {
                    let q = r % kw;
                    let pp = (r / kw) % kh;
                    let a = (r / (kw * kh)) % kd;
                    let c = r / (kw * kh * kd);
                    // Runs of positions along one output row (z, y): one bounds check of z
                    // and y per run.
                    let (mut pos, mut i) = (c0, 0);
                    while i < len {
                        let (z, yy, x0) = (pos / (oh * ow), (pos / ow) % oh, pos % ow);
                        let run = (ow - x0).min(len - i);
                        let seg = &mut row[i..i + run];
                        match (axis(z, a, 0, d), axis(yy, pp, 1, h)) {
                            (Some(zs), Some(ys)) => {
                                let base = ((c * d + zs) * h + ys) * wd;
                                for (k, out) in seg.iter_mut().enumerate() {
                                    *out = axis(x0 + k, q, 2, wd).map_or(0.0, |xs| xb[base + xs]);
                                }
                            }
                            _ => seg.fill(0.0),
                        }
                        pos += run;
                        i += run;
                    }
                });
            let rhs = View::row_major(&col.data, 0, len);
            matmul(
                (cout, len, rows),
                &mut y,
                b * cout * cols + c0,
                cols,
                lhs,
                rhs,
                acc,
            );
        }
    }
    relu(&mut y, p.act);
    cpu.tensor(&out, y)
}

pub(super) fn dims4(x: &CpuTensor) -> [usize; 4] {
    let s = x.shape();
    [s[0], s[1], s[2], s[3]]
}
