//! The shapes and the write-back the K x 1 conv's two forms share: the direct GEMM per tap
//! (`conv.rs`) and Winograd F(2, 3) (`winograd.rs`).

use super::CpuTensor;
use super::packed_gemm;
use crate::ops::Activation;
use crate::ops::conv::Temporal;

/// The sizes of one K x 1 conv: x (Cin, T, V) per window, w (Cout, Cin/groups, K), Tout.
pub(super) struct TemporalShape {
    pub x: (usize, usize, usize),
    pub w: (usize, usize, usize),
    pub to: usize,
    pub p: Temporal,
}

impl TemporalShape {
    /// Output frames `lo .. hi` whose tap j reads inside the input.
    pub(super) fn valid_frames(&self, j: usize) -> (usize, usize) {
        self.inside(j * self.p.dilation, self.to)
    }

    /// Frames `lo .. hi` of `0..limit` whose padded frame `i * stride + shift` lies in the
    /// input: `padding <= i * stride + shift < padding + T`.
    pub(super) fn inside(&self, shift: usize, limit: usize) -> (usize, usize) {
        let p = self.p;
        let lo = p
            .padding
            .saturating_sub(shift)
            .div_ceil(p.stride)
            .min(limit);
        let hi = (p.padding + self.x.1)
            .saturating_sub(shift)
            .div_ceil(p.stride);
        (lo, hi.clamp(lo, limit))
    }

    /// Whether the taps read the input in place (stride 1, no padding: one phase, the window).
    pub(super) fn in_place(&self) -> bool {
        self.p.stride == 1 && self.p.padding == 0
    }

    /// Frames per stride phase: every output frame plus the reach of the last tap.
    pub(super) fn per_phase(&self) -> usize {
        if self.in_place() {
            self.x.1
        } else {
            self.to + (self.w.2 - 1) * self.p.dilation / self.p.stride
        }
    }

    /// Floats of one window split into phases (0 when read in place).
    pub(super) fn phased_len(&self) -> usize {
        if self.in_place() {
            0
        } else {
            self.p.stride * self.x.0 * self.per_phase() * self.x.2
        }
    }

    /// The window's frames in phases (see `split_phases`), or the window itself in place.
    pub(super) fn phased<'a>(&self, phased: &'a mut [f32], xb: &'a [f32]) -> &'a [f32] {
        if self.in_place() {
            xb
        } else {
            split_phases(phased, xb, self, self.per_phase());
            phased
        }
    }

    /// Where tap j of input channel c starts in the phased window: phase `(j * dilation) %
    /// stride`, frame `(j * dilation) / stride`; its `Tout * V` floats from there are the tap's
    /// input at every output position.
    pub(super) fn tap_row(&self, c: usize, j: usize) -> usize {
        let (d, st) = (self.p.dilation, self.p.stride);
        let (phase, first) = ((j * d) % st, j * d / st);
        ((phase * self.x.0 + c) * self.per_phase() + first) * self.x.2
    }
}

/// `out` (stride, C, per_phase, V) := phase q, frame i of the window x (C, T, V) padded with
/// `padding` zero frames: x's frame `i * stride + q - padding`, or zeros outside it. A row's
/// frames inside x are one run (one copy at stride 1), the padding two fills.
fn split_phases(out: &mut [f32], x: &[f32], s: &TemporalShape, per_phase: usize) {
    let ((c, t, v), p) = (s.x, s.p);
    for (r, rows) in out[..p.stride * c * per_phase * v]
        .chunks_mut(per_phase * v)
        .enumerate()
    {
        let (phase, ch) = (r / c, r % c);
        let (lo, hi) = s.inside(phase, per_phase);
        let (head, rest) = rows.split_at_mut(lo * v);
        let (body, tail) = rest.split_at_mut((hi - lo) * v);
        head.fill(0.0);
        tail.fill(0.0);
        if body.is_empty() {
            continue;
        }
        let first = lo * p.stride + phase - p.padding;
        let src = &x[ch * t * v..][..t * v];
        if p.stride == 1 {
            body.copy_from_slice(&src[first * v..][..body.len()]);
        } else {
            for (i, frame) in body.chunks_mut(v).enumerate() {
                frame.copy_from_slice(&src[(first + i * p.stride) * v..][..v]);
            }
        }
    }
}

/// The fused write-back of window `b` (its output `len` floats): bias, residual, ReLU.
pub(super) fn fused_epilogue<'a>(
    bias: Option<&'a CpuTensor>,
    residual: Option<&'a CpuTensor>,
    act: Activation,
    b: usize,
    len: usize,
) -> packed_gemm::Epilogue<'a> {
    packed_gemm::Epilogue {
        bias: bias.map(|t| t.data()),
        residual: residual.map(|r| &r.data()[b * len..][..len]),
        relu: act.is_relu(),
    }
}
