//! The K x 1 convs of stride 1 and K a multiple of 3 (PGCN's and MMGCN's 9 x 1 temporal
//! convs, their 3 x 1 decoder convs) in a nested Winograd form, F(3, 3): 5 multiplies for
//! every 3 outputs of each 3-tap slice of the kernel instead of 9, so 5/9 of the direct
//! form's FLOPs in the GEMMs.
//!
//! Taps `3s .. 3s + 3` of the kernel are a 3-tap correlation over the input shifted by `3s`
//! frames. Output tiles are 3 frames and input tiles 5 frames starting every 3, so the
//! shifted input of slice s at output tile τ is input tile τ + s: one input transform serves
//! every slice. Per window:
//!
//! 1. `X[c][k][u V + v] = Σ_j BT[k][j] x_pad[c][3u + j][v]` for the input tiles u (k < 5);
//! 2. five GEMMs `U[k] = W[k] · X[k]`, where `W[k][o][c q + s] = Σ_j G[k][j] w[o][c][3s + j]`
//!    (transformed once per weight tensor, in f64) and rhs row `c q + s` is `X[c][k]`
//!    read from tile s on (the rows overlap, as a direct K x 1 conv's taps do);
//! 3. `y[o][3τ + i][v] = Σ_k AT[i][k] U[k][o][τ V + v]`, with bias, residual and ReLU.
//!
//! The points are 0, 1, -1, 2 and infinity (the matrices below; `tests` derives them): the
//! transforms' entries stay small (at most 3 in B^T, 4 in A^T), where F(2, 9) or F(4, 9) on
//! 10 or 11 points would take powers up to 3^9. The form is exact in exact arithmetic and
//! differs from the direct form by f32 rounding only: at most 4.4e-7 of the output's scale
//! against the f64 reference, the direct form 2.8e-7 (`tests/winograd.rs`).

use rayon::prelude::*;

use super::packed_gemm::{self, Isa};
use super::temporal_shape::{TemporalShape, fused_epilogue};
use super::{Cpu, CpuTensor, for_parts};

/// Frames per output tile (m) and per input tile (m + 3 - 1).
const M: usize = 3;
const ALPHA: usize = 5;

/// B^T of F(3, 3) on {0, 1, -1, 2, ∞}, rows scaled to integers (the scale moved into G).
/// The transforms write it (and A^T) out term by term; the tests hold them to these.
#[cfg(test)]
const BT: [[f32; ALPHA]; ALPHA] = [
    [2.0, -1.0, -2.0, 1.0, 0.0],
    [0.0, 2.0, 1.0, -1.0, 0.0],
    [0.0, -2.0, 3.0, -1.0, 0.0],
    [0.0, -1.0, 0.0, 1.0, 0.0],
    [0.0, 2.0, -1.0, -2.0, 1.0],
];

/// G of F(3, 3), each row divided by the scale its B^T row took.
const G: [[f64; 3]; ALPHA] = [
    [1.0 / 2.0, 0.0, 0.0],
    [1.0 / 2.0, 1.0 / 2.0, 1.0 / 2.0],
    [1.0 / 6.0, -1.0 / 6.0, 1.0 / 6.0],
    [1.0 / 6.0, 1.0 / 3.0, 2.0 / 3.0],
    [0.0, 0.0, 1.0],
];

/// A^T of F(3, 3).
#[cfg(test)]
const AT: [[f32; ALPHA]; M] = [
    [1.0, 1.0, 1.0, 1.0, 0.0],
    [0.0, 1.0, -1.0, 2.0, 0.0],
    [0.0, 1.0, 1.0, 4.0, 1.0],
];

/// Fewest input and output channels for the form: its transforms pass over 5/3 of the input
/// and of the output, which the GEMMs' savings pay for only from here (`benches/cpu_kernels.rs
/// --only _9x1_ --levels native,native:direct` with the bound lowered, 9 x 1 at T 120, 1 and 2
/// threads: 16 channels 1.10-1.15x the direct form's time, 32 channels 0.95-0.97x, 64
/// channels 0.84-0.95x).
const MIN_CHANNELS: usize = 32;

/// Whether a conv of these sizes takes the Winograd form.
pub(super) fn applies(s: &TemporalShape) -> bool {
    let ((cin, ..), (cout, cin_g, k), p) = (s.x, s.w, s.p);
    p.stride == 1
        && p.dilation == 1
        && p.groups == 1
        && cin_g == cin
        && k % M == 0
        && cin.min(cout) >= MIN_CHANNELS
        && s.to >= 2 * M
}

/// The sizes of the form for one window.
struct Tiles {
    /// Output tiles (the last may run past Tout) and input tiles (`out + q - 1`).
    out: usize,
    input: usize,
    /// 3-tap slices of the kernel.
    q: usize,
    v: usize,
}

impl Tiles {
    fn of(s: &TemporalShape) -> Self {
        let (q, out) = (s.w.2 / M, s.to.div_ceil(M));
        Self {
            out,
            input: out + q - 1,
            q,
            v: s.x.2,
        }
    }

    /// Floats of the transformed input (5 x Cin x input tiles x V) and of the GEMMs'
    /// outputs (5 x Cout x output tiles x V).
    fn lens(&self, cin: usize, cout: usize) -> (usize, usize) {
        (
            ALPHA * cin * self.input * self.v,
            ALPHA * cout * self.out * self.v,
        )
    }
}

/// Scratch floats per window part: both transformed tensors and the GEMM's packing.
pub(super) fn scratch_len(s: &TemporalShape, threads: usize) -> usize {
    let tiles = Tiles::of(s);
    let (xt, u) = tiles.lens(s.x.0, s.w.0);
    xt + u + packed_gemm::scratch_len(tiles.out * tiles.v, s.w.1 * tiles.q, threads)
}

/// y := act(bias + residual + conv) in the Winograd form (`applies` holds).
pub(super) fn temporal(
    isa: Isa,
    cpu: &Cpu,
    y: &mut [f32],
    x: &CpuTensor,
    w: &CpuTensor,
    (bias, residual): (Option<&CpuTensor>, Option<&CpuTensor>),
    s: &TemporalShape,
) {
    let ((cin, t, v), (cout, _, _), p) = (s.x, s.w, s.p);
    super::WINOGRAD_CONVS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tiles = Tiles::of(s);
    let (depth, cols) = (cin * tiles.q, tiles.out * v);
    let packed = cpu.packed_weights(
        w,
        "winograd_f3",
        packed_gemm::packed_len(ALPHA, cout, depth),
        |dst| {
            let wt = transform_weights(w.data(), (cout, cin, tiles.q));
            packed_gemm::pack_lhs(dst, &wt, (ALPHA, cout, depth));
        },
    );
    let (xt_len, u_len) = tiles.lens(cin, cout);
    let n = y.len() / (cout * s.to * v);
    for_parts(
        cpu,
        y,
        n,
        scratch_len(s, cpu.threads()),
        |b, yb, scratch, threaded| {
            let (xt, rest) = scratch.split_at_mut(xt_len);
            let (u, pack) = rest.split_at_mut(u_len);
            let xb = &x.data()[b * cin * t * v..][..cin * t * v];
            transform_input(xt, xb, (t, v), p.padding, &tiles, threaded);
            let row_len = tiles.input * v;
            for (k, uk) in u.chunks_mut(cout * cols).enumerate() {
                let rhs = packed_gemm::Rhs {
                    data: &*xt,
                    row: |r: usize| ((r / tiles.q) * ALPHA + k) * row_len + (r % tiles.q) * v,
                    in_place: tiles.q > 1,
                };
                packed_gemm::gemm(
                    isa,
                    uk,
                    packed_gemm::group_of(&packed, k, (cout, depth)),
                    (cout, cols, depth),
                    &rhs,
                    packed_gemm::Epilogue {
                        bias: None,
                        residual: None,
                        relu: false,
                    },
                    pack,
                    if threaded { cpu.threads() } else { 1 },
                );
            }
            let epilogue = fused_epilogue(bias, residual, p.act, b, cout * s.to * v);
            transform_output(yb, u, (cout, s.to), &tiles, epilogue, threaded);
        },
    );
}

/// `W[k][o][c q + s] = Σ_j G[k][j] w[o][c][3 s + j]`, (5, Cout, Cin q), in f64.
fn transform_weights(w: &[f32], (cout, cin, q): (usize, usize, usize)) -> Vec<f32> {
    let k = M * q;
    let mut out = vec![0f32; ALPHA * cout * cin * q];
    for (kk, wk) in out.chunks_mut(cout * cin * q).enumerate() {
        for (i, dst) in wk.iter_mut().enumerate() {
            let (o, c, s) = (i / (cin * q), i / q % cin, i % q);
            let taps = &w[(o * cin + c) * k + M * s..][..M];
            *dst = (0..M).map(|j| G[kk][j] * taps[j] as f64).sum::<f64>() as f32;
        }
    }
    out
}

/// `xt[c][k][u V + v]`: the input tiles of window `xb` (Cin, T, V), zero-padded by
/// `p.padding` frames, through B^T; a channel's five rows side by side.
fn transform_input(
    xt: &mut [f32],
    xb: &[f32],
    (t, v): (usize, usize),
    padding: usize,
    tiles: &Tiles,
    threaded: bool,
) {
    let row_len = tiles.input * v;
    let channel = |(c, rows): (usize, &mut [f32])| {
        let frame = |f: usize| -> Option<&[f32]> {
            let f = f.checked_sub(padding).filter(|&f| f < t)?;
            Some(&xb[(c * t + f) * v..][..v])
        };
        // SAFETY: the form runs only where `Cpu::isa` found AVX2 and FMA.
        unsafe { input_tiles_avx2(rows, row_len, tiles, frame) }
    };
    if threaded {
        xt.par_chunks_mut(ALPHA * row_len)
            .enumerate()
            .for_each(channel);
    } else {
        xt.chunks_mut(ALPHA * row_len).enumerate().for_each(channel);
    }
}

/// One channel's five rows (`row_len` floats each) of transformed input tiles; `frame(f)` is
/// padded frame f (None where it is padding). B^T's rows are written out (a product by a
/// zero entry is not free in IEEE arithmetic, so a loop over the matrix would do 25 multiply-
/// adds where these do 12 adds) and compiled for AVX2 so the loops over V run 8 lanes wide;
/// Rust contracts no FMA, so every SIMD level rounds alike.
#[cfg_attr(target_arch = "x86_64", target_feature(enable = "avx2,fma"))]
unsafe fn input_tiles_avx2<'a>(
    rows: &mut [f32],
    row_len: usize,
    tiles: &Tiles,
    frame: impl Fn(usize) -> Option<&'a [f32]>,
) {
    let v = tiles.v;
    let zero = vec![0f32; v];
    let (r0, rest) = rows.split_at_mut(row_len);
    let (r1, rest) = rest.split_at_mut(row_len);
    let (r2, rest) = rest.split_at_mut(row_len);
    let (r3, r4) = rest.split_at_mut(row_len);
    for u in 0..tiles.input {
        let d: [&[f32]; ALPHA] = std::array::from_fn(|j| frame(M * u + j).unwrap_or(&zero));
        let at = u * v..(u + 1) * v;
        let outs = (
            &mut r0[at.clone()],
            &mut r1[at.clone()],
            &mut r2[at.clone()],
        );
        let (o0, o1, o2) = outs;
        let (o3, o4) = (&mut r3[at.clone()], &mut r4[at]);
        for i in 0..v {
            let (d0, d1, d2, d3, d4) = (d[0][i], d[1][i], d[2][i], d[3][i], d[4][i]);
            // The rows of BT, in order.
            o0[i] = (d0 + d0) - d1 - (d2 + d2) + d3;
            o1[i] = (d1 + d1) + d2 - d3;
            o2[i] = 3.0 * d2 - (d1 + d1) - d3;
            o3[i] = d3 - d1;
            o4[i] = (d1 + d1) - d2 - (d3 + d3) + d4;
        }
    }
}

/// `y[o][3τ + i][v] = epilogue(Σ_k AT[i][k] U[k][o][τ V + v])` for the frames below Tout.
fn transform_output(
    y: &mut [f32],
    u: &[f32],
    (cout, to): (usize, usize),
    tiles: &Tiles,
    e: packed_gemm::Epilogue<'_>,
    threaded: bool,
) {
    let (v, cols) = (tiles.v, tiles.out * tiles.v);
    let row = |(o, yo): (usize, &mut [f32])| {
        let uk: [&[f32]; ALPHA] = std::array::from_fn(|k| &u[(k * cout + o) * cols..][..cols]);
        let bias = e.bias.map_or(0.0, |b| b[o]);
        let residual = e.residual.map(|r| &r[o * to * v..][..to * v]);
        // SAFETY: the form runs only where `Cpu::isa` found AVX2 and FMA.
        unsafe { output_tiles_avx2(yo, uk, (to, v), bias, residual, e.relu) }
    };
    if threaded {
        y.par_chunks_mut(to * v).enumerate().for_each(row);
    } else {
        y.chunks_mut(to * v).enumerate().for_each(row);
    }
}

/// One output channel's frames from its five GEMM rows, A^T written out as B^T is in
/// [`input_tiles_avx2`]: a tile's three frames at once, each of its five rows read once.
#[cfg_attr(target_arch = "x86_64", target_feature(enable = "avx2,fma"))]
unsafe fn output_tiles_avx2(
    yo: &mut [f32],
    uk: [&[f32]; ALPHA],
    (to, v): (usize, usize),
    bias: f32,
    residual: Option<&[f32]>,
    relu: bool,
) {
    let mut sums = vec![0f32; M * v];
    for (tile, out) in yo[..to * v].chunks_mut(M * v).enumerate() {
        let u: [&[f32]; ALPHA] = std::array::from_fn(|k| &uk[k][tile * v..][..v]);
        let (s0, rest) = sums.split_at_mut(v);
        let (s1, s2) = rest.split_at_mut(v);
        for i in 0..v {
            let (u0, u1, u2, u3, u4) = (u[0][i], u[1][i], u[2][i], u[3][i], u[4][i]);
            // The rows of AT, in order.
            s0[i] = bias + (u0 + u1 + u2 + u3);
            s1[i] = bias + (u1 - u2 + (u3 + u3));
            s2[i] = bias + (u1 + u2 + 4.0 * u3 + u4);
        }
        let frames = out.len();
        match residual {
            Some(r) => {
                let r = &r[tile * M * v..][..frames];
                for ((o, &s), &r) in out.iter_mut().zip(&sums[..frames]).zip(r) {
                    *o = if relu { (s + r).max(0.0) } else { s + r };
                }
            }
            None => {
                for (o, &s) in out.iter_mut().zip(&sums[..frames]) {
                    *o = if relu { s.max(0.0) } else { s };
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// F(3, 3) from its points by the Toom-Cook construction (A^T = V_m^T, G = V_r,
    /// B^T = V^-T, V the 5 x 5 Vandermonde of 0, 1, -1, 2 and infinity), scaled as the
    /// constants are: the constants are that algorithm.
    #[test]
    fn matrices_are_f33_on_0_1_minus1_2() {
        let points = [0.0f64, 1.0, -1.0, 2.0];
        let row = |p: Option<f64>, len: usize| -> Vec<f64> {
            (0..len)
                .map(|j| match p {
                    Some(p) => p.powi(j as i32),
                    None => f64::from(j == len - 1),
                })
                .collect()
        };
        let pts: Vec<Option<f64>> = points.iter().map(|&p| Some(p)).chain([None]).collect();
        for (k, &p) in pts.iter().enumerate() {
            // G row k is V_r row k divided by the scale B^T row k took.
            let vr = row(p, 3);
            let scale = [2.0, 2.0, 6.0, 6.0, 1.0][k];
            for j in 0..3 {
                assert!((G[k][j] * scale - vr[j]).abs() < 1e-15, "G[{k}][{j}]");
            }
            let vm = row(p, M);
            for i in 0..M {
                assert_eq!(AT[i][k] as f64, vm[i], "AT[{i}][{k}]");
            }
        }
        // B^T V^T = diag(scale): B^T is V^-T with its rows scaled.
        for k in 0..ALPHA {
            for (l, &p_l) in pts.iter().enumerate() {
                let v_l = row(p_l, ALPHA);
                let dot: f64 = (0..ALPHA).map(|j| BT[k][j] as f64 * v_l[j]).sum();
                let want = if k == l {
                    [2.0, 2.0, 6.0, 6.0, 1.0][k]
                } else {
                    0.0
                };
                assert!((dot - want).abs() < 1e-12, "BT V^T [{k}][{l}] = {dot}");
            }
        }
    }

    /// The written-out transforms are B^T and A^T: applied to unit vectors they give the
    /// matrices' columns.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_transforms_apply_bt_and_at() {
        let tiles = Tiles {
            out: 1,
            input: 1,
            q: 1,
            v: 1,
        };
        if !std::arch::is_x86_feature_detected!("fma") {
            return;
        }
        for j in 0..ALPHA {
            let unit: Vec<[f32; 1]> = (0..ALPHA).map(|i| [f32::from(i == j)]).collect();
            let mut rows = [f32::NAN; ALPHA];
            // SAFETY (both calls): the CPU has AVX2 and FMA, checked above.
            unsafe { input_tiles_avx2(&mut rows, 1, &tiles, |f| Some(&unit[f][..])) };
            for k in 0..ALPHA {
                assert_eq!(rows[k], BT[k][j], "BT[{k}][{j}]");
            }
            let mut y = [f32::NAN; M];
            let uk: [&[f32]; ALPHA] = std::array::from_fn(|k| &unit[k][..]);
            unsafe { output_tiles_avx2(&mut y, uk, (M, 1), 0.0, None, false) };
            for i in 0..M {
                assert_eq!(y[i], AT[i][j], "AT[{i}][{j}]");
            }
        }
    }

    /// The three matrices compute a 3-tap correlation exactly (in f64, on integers).
    #[test]
    fn f33_is_a_correlation() {
        let g = [3.0f64, -7.0, 2.0];
        let d = [5.0f64, -1.0, 4.0, 9.0, -6.0];
        let gg: Vec<f64> = G
            .iter()
            .map(|r| (0..3).map(|j| r[j] * g[j]).sum())
            .collect();
        let bd: Vec<f64> = BT
            .iter()
            .map(|r| (0..ALPHA).map(|j| r[j] as f64 * d[j]).sum())
            .collect();
        for i in 0..M {
            let got: f64 = (0..ALPHA).map(|k| AT[i][k] as f64 * gg[k] * bd[k]).sum();
            let want: f64 = (0..3).map(|j| g[j] * d[i + j]).sum();
            assert!((got - want).abs() < 1e-12, "y[{i}] = {got}, want {want}");
        }
    }
}
