//! C (M x N) := epilogue(A (M x K) · B (K x N)) on AVX-512 or AVX2 + FMA ([`Isa`]), for the
//! 1x1 and K x 1 convs: A is
//! a conv's weights (output channels x input channels and taps), B the input's rows (each
//! row a run of positions, read where it lies: a 1x1 conv's channel rows, a K x 1 conv's
//! frames shifted by a tap), C the output (N contiguous).
//!
//! Laid out the way BLIS lays out its Skylake-X SGEMM, transposed to our row-major C: a
//! register tile is 8 output rows (broadcasts of A) x 48 columns (three vectors of B), 24
//! accumulators. (BLIS's own shape, 12 x 32, loads 14 values a step for its 24 FMAs where
//! 8 x 48 loads 11, and it wastes an eighth of the tiles on the models' 64-channel convs.)
//! A is packed once per weight tensor as (ceil(M / 8), K, 8); B is packed per call, a block
//! of KC rows x NC columns at a time, into 48-column panels (zero past N), so the tile's
//! loop reads both operands contiguously. The A micro-panel (KC x 8, 8 KiB) stays in L1
//! while the tile walks the B block (KC x NC, 384 KiB, in L2). The epilogue is
//! fused: the first block of K stores `bias + residual + sums`, later ones add, the last
//! applies the ReLU, so C needs no fill before and no pass after.
//!
//! The threads split N (in whole panels), or M (in whole row tiles) where that shares the
//! work more evenly, when one product runs on several of them; each packs its own B blocks
//! into its part of the scratch.
//!
//! AVX2 has 16 vector registers of 8 lanes, too few for an 8 x 48 tile's 48 accumulators: its
//! kernel walks a part's rows (same packing, same split) in 6 x 16 tiles, 12 accumulators, 2
//! loads of B and 6 broadcasts of A a step, its rows crossing the packed 8-row tiles. Every
//! element is summed in the same order over K by both kernels, so they agree to the bit.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

use std::ops::Range;

use rayon::prelude::*;

use super::SendPtr;

pub(super) use super::Isa;

/// Rows of C per tile: 8 broadcasts of A.
const MR: usize = 8;
/// 16-lane vectors of B per tile row (the loads in `tile_kernel` are written out for 3).
const NV: usize = 3;
/// Columns of C per tile.
const NR: usize = 16 * NV;
/// Rows of B (depth) per packed block.
const KC: usize = 256;
/// Columns of B per packed block: KC x NC floats = 384 KiB, a fifth of a 2 MiB L2.
const NC: usize = 384;

/// Floats of `pack_lhs`' output for `groups` matrices of (m x k).
pub(super) fn packed_len(groups: usize, m: usize, k: usize) -> usize {
    groups * m.div_ceil(MR) * MR * k
}

/// `packed` (groups, ceil(m / 8), k, 8) := a (groups * m, k) row-major, zero past row m of
/// each group.
pub(super) fn pack_lhs(packed: &mut [f32], a: &[f32], (groups, m, k): (usize, usize, usize)) {
    let tiles = m.div_ceil(MR);
    packed[..packed_len(groups, m, k)]
        .par_chunks_mut(k * MR)
        .enumerate()
        .for_each(|(t, dst)| {
            let (g, tile) = (t / tiles, t % tiles);
            for (p, lanes) in dst.chunks_mut(MR).enumerate() {
                for (i, out) in lanes.iter_mut().enumerate() {
                    let row = tile * MR + i;
                    *out = if row < m {
                        a[(g * m + row) * k + p]
                    } else {
                        0.0
                    };
                }
            }
        });
}

/// a (m, k) row-major rebuilt from `pack_lhs`' packing of one group (exactly: a permutation).
pub(super) fn unpack_lhs(packed: &[f32], (m, k): (usize, usize)) -> Vec<f32> {
    let mut a = vec![0.0; m * k];
    for (i, ai) in a.iter_mut().enumerate() {
        let (row, p) = (i / k, i % k);
        *ai = packed[((row / MR) * k + p) * MR + row % MR];
    }
    a
}

/// The packed A of one group: (ceil(m / 8), k, 8).
pub(super) fn group_of(packed: &[f32], g: usize, (m, k): (usize, usize)) -> &[f32] {
    let len = packed_len(1, m, k);
    &packed[g * len..][..len]
}

/// B (k x n): row r is `data[row(r) .. row(r) + n]`.
pub(super) struct Rhs<'a, F: Fn(usize) -> usize> {
    pub data: &'a [f32],
    pub row: F,
    /// Read the rows where they lie instead of packing them: for rows that overlap (a K x 1
    /// conv's taps are one frame row shifted by V per tap, so packing would copy each input
    /// element K times while the unpacked rows of a block fit in L1).
    pub in_place: bool,
}

/// What the product's write-back adds: `bias[i]` to row i, the element of `residual` (laid out
/// like C), then the ReLU.
#[derive(Clone, Copy)]
pub(super) struct Epilogue<'a> {
    pub bias: Option<&'a [f32]>,
    pub residual: Option<&'a [f32]>,
    pub relu: bool,
}

/// Floats per cache line: packed panels start on one, so no vector load splits two lines.
const LINE: usize = 16;

/// Scratch floats `gemm` needs for n columns, depth k, on `threads` threads.
pub(super) fn scratch_len(n: usize, k: usize, threads: usize) -> usize {
    threads.max(1) * part_len(n, k) + LINE
}

/// Floats of one thread's packed B block, a whole number of cache lines.
fn part_len(n: usize, k: usize) -> usize {
    KC.min(k) * NC.min(n.div_ceil(NR) * NR)
}

/// c (m x n, row stride n) := epilogue(a · b), a packed by `pack_lhs` (one group), on
/// `threads` threads (the current rayon pool's) when there are enough columns, with `isa`'s
/// micro-kernel. The caller checks that the CPU has it (`Cpu::isa`).
#[allow(clippy::too_many_arguments)]
pub(super) fn gemm<F: Fn(usize) -> usize + Sync>(
    isa: Isa,
    c: &mut [f32],
    a: &[f32],
    (m, n, k): (usize, usize, usize),
    b: &Rhs<'_, F>,
    epilogue: Epilogue<'_>,
    scratch: &mut [f32],
    threads: usize,
) {
    assert_eq!(c.len(), m * n, "gemm: output");
    assert!(a.len() >= packed_len(1, m, k), "gemm: packed lhs");
    if let Some(bias) = epilogue.bias {
        assert!(bias.len() >= m, "gemm: bias");
    }
    if let Some(r) = epilogue.residual {
        assert_eq!(r.len(), m * n, "gemm: residual");
    }
    // Every row of B, checked once: packing reads them unchecked.
    for r in 0..k {
        assert!((b.row)(r) + n <= b.data.len(), "gemm: rhs row {r}");
    }
    let split = Split::new(m, n, threads, !b.in_place);
    let parts = split.parts();
    let per_scratch = part_len(n, k);
    // Skip to the first cache line boundary (part_len is a multiple of 48 floats, 3 lines).
    let skew = scratch.as_ptr().align_offset(LINE * 4).min(LINE);
    let scratch = &mut scratch[skew..];
    assert!(scratch.len() >= parts * per_scratch, "gemm: scratch");
    let c_ptr = SendPtr(c.as_mut_ptr());
    let run = |(part, buf): (usize, &mut [f32])| {
        let (row_tiles, cols) = split.part(part);
        // SAFETY: each part writes only its own tiles of c; every read is inside the slices
        // checked above.
        unsafe {
            gemm_block(
                isa,
                c_ptr,
                a,
                (m, n, k),
                b,
                epilogue,
                buf,
                (row_tiles, cols),
            )
        };
    };
    let bufs = scratch[..parts * per_scratch]
        .chunks_mut(per_scratch)
        .enumerate();
    if parts == 1 {
        bufs.for_each(run);
    } else {
        bufs.collect::<Vec<_>>().into_par_iter().for_each(run);
    }
}

/// How the threads share C: whole 48-column panels each, or, where that leaves one thread
/// with a larger share, whole 8-row tiles each (every part then packs all of B for itself).
/// At N = 1 MMGCN's 1x1 convs have 780 columns, 17 panels (the last of 12 columns): 9 and 8
/// of them per thread, where 128 row tiles split evenly.
#[derive(Clone, Copy)]
struct Split {
    m: usize,
    n: usize,
    parts: usize,
    by_rows: bool,
}

impl Split {
    /// The split whose largest part has the least work: its tiles, plus one per panel it packs.
    /// (A panel is kc x 48 loads and stores against a tile's kc x 24 FMAs, but counted at a
    /// quarter tile the rows took PGCN's 60- and 120-frame 1x1 convs, with no gain measured
    /// there; where columns split unevenly, as at 30 frames, rows measured 0.93-0.96x.)
    fn new(m: usize, n: usize, threads: usize, packs: bool) -> Self {
        let (panels, row_tiles) = (n.div_ceil(NR).max(1), m.div_ceil(MR).max(1));
        let by_cols = threads.clamp(1, panels);
        let by_rows = threads.clamp(1, row_tiles);
        let pack = usize::from(packs);
        let cols_work = panels.div_ceil(by_cols) * (row_tiles + pack);
        let rows_work = (row_tiles.div_ceil(by_rows) + pack) * panels;
        let split_rows = rows_work < cols_work;
        Self {
            m,
            n,
            parts: if split_rows { by_rows } else { by_cols },
            by_rows: split_rows,
        }
    }

    fn parts(&self) -> usize {
        self.parts
    }

    /// Part `i`'s row tiles and columns.
    fn part(&self, i: usize) -> (Range<usize>, Range<usize>) {
        let (panels, row_tiles) = (self.n.div_ceil(NR), self.m.div_ceil(MR));
        if self.by_rows {
            let per = row_tiles.div_ceil(self.parts);
            (
                (i * per).min(row_tiles)..((i + 1) * per).min(row_tiles),
                0..self.n,
            )
        } else {
            let per = panels.div_ceil(self.parts) * NR;
            (
                0..row_tiles,
                (i * per).min(self.n)..((i + 1) * per).min(self.n),
            )
        }
    }
}

/// Row tiles `row_tiles` (of 8 rows) and columns `cols` of c: blocks of NC columns, each
/// packed KC rows at a time and swept by each of the row tiles.
///
/// # Safety
/// c holds m x n floats, no other thread writes these tiles, and `a`, `b`, the epilogue's
/// slices hold what `gemm` asserts.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_block<F: Fn(usize) -> usize>(
    isa: Isa,
    c: SendPtr,
    a: &[f32],
    (m, n, k): (usize, usize, usize),
    b: &Rhs<'_, F>,
    epilogue: Epilogue<'_>,
    buf: &mut [f32],
    (row_tiles, cols): (Range<usize>, Range<usize>),
) {
    let mut rows = [0usize; KC];
    for j0 in cols.clone().step_by(NC) {
        let nc = NC.min(cols.end - j0);
        for k0 in (0..k).step_by(KC) {
            let kc = KC.min(k - k0);
            if b.in_place {
                rows.iter_mut()
                    .zip(k0..k0 + kc)
                    .for_each(|(o, r)| *o = (b.row)(r));
            } else {
                pack_rhs(isa, buf, b, (k0, kc), (j0, nc));
            }
            let pass = Pass {
                first: k0 == 0,
                last: k0 + kc == k,
                epilogue,
            };
            match isa {
                Isa::Avx512 => {
                    for t in row_tiles.clone() {
                        let at = a[(t * k + k0) * MR..].as_ptr();
                        for q in 0..nc.div_ceil(NR) {
                            let j = j0 + q * NR;
                            let tile = TileAt {
                                offset: t * MR * n + j,
                                ld: n,
                                rows: MR.min(m - t * MR),
                                cols: NR.min(cols.end - j),
                                bias: t * MR,
                            };
                            let src = if b.in_place {
                                BSource::Rows(b.data[j..].as_ptr(), rows.as_ptr())
                            } else {
                                BSource::Panel(buf[q * kc * NR..].as_ptr())
                            };
                            // SAFETY: the tile's rows and columns lie inside c (and the
                            // residual, laid out like it); A's micro-panel holds kc x 8 from
                            // `at`; B's rows hold the tile's columns (checked in `gemm`), its
                            // panel kc x 48.
                            unsafe { tile_kernel(kc, at, src, c, &tile, &pass) };
                        }
                    }
                }
                Isa::Avx2 => {
                    let part_rows = row_tiles.start * MR..(row_tiles.end * MR).min(m);
                    // Each 16-column strip of B (kc x 16, in L1) swept by every 6-row tile of
                    // the part; A's packed rows stream from L2 in order, which the prefetcher
                    // follows (B's rows, read in place, lie far apart: the other order left
                    // each step waiting on them).
                    for j in (j0..j0 + nc).step_by(8 * NV2) {
                        let strip = j - j0;
                        let src = if b.in_place {
                            BSource::Rows(b.data[j..].as_ptr(), rows.as_ptr())
                        } else {
                            let (q, within) = (strip / NR, strip % NR);
                            BSource::Panel(buf[q * kc * NR + within..].as_ptr())
                        };
                        for r0 in part_rows.clone().step_by(MR2) {
                            let nrows = MR2.min(part_rows.end - r0);
                            // Row r0 + i's values of step p at `a_rows[i] + 8 p`; rows past
                            // the part read its last row again (their sums are not written).
                            let a_rows: [*const f32; MR2] = std::array::from_fn(|i| {
                                let r = r0 + i.min(nrows - 1);
                                a[((r / MR) * k + k0) * MR + r % MR..].as_ptr()
                            });
                            let tile = TileAt {
                                offset: r0 * n + j,
                                ld: n,
                                rows: nrows,
                                cols: (8 * NV2).min(cols.end - j),
                                bias: r0,
                            };
                            // SAFETY: as for the AVX-512 tile: the tile's rows and columns
                            // lie inside c, each `a_rows` pointer holds kc steps of 8, B's
                            // rows (or panel, stride 48) the tile's columns.
                            unsafe { tile_kernel_avx2(kc, &a_rows, src, c, &tile, &pass) };
                        }
                    }
                }
            }
        }
    }
}

/// Where a tile reads B's kc rows of 48 columns: a packed panel (row p at p * 48), or rows in
/// place (row p at `base + rows[p]`, only the tile's columns read).
#[derive(Clone, Copy)]
enum BSource {
    Panel(*const f32),
    Rows(*const f32, *const usize),
}

/// `buf` (ceil(nc / 48), kc, 48) := rows k0 .. k0 + kc, columns j0 .. j0 + nc of B, zero past
/// the last column: vector loads and stores per row and panel (a `copy_from_slice` of a
/// panel's row is a libc call each, 5% of a forward).
fn pack_rhs<F: Fn(usize) -> usize>(
    isa: Isa,
    buf: &mut [f32],
    b: &Rhs<'_, F>,
    (k0, kc): (usize, usize),
    (j0, nc): (usize, usize),
) {
    let panels = nc.div_ceil(NR);
    assert!(buf.len() >= panels * kc * NR, "gemm: pack buffer");
    for r in 0..kc {
        let src = &b.data[(b.row)(k0 + r) + j0..][..nc];
        for q in 0..panels {
            let len = NR.min(nc - q * NR);
            let (from, to) = (
                src[q * NR..].as_ptr(),
                buf[(q * kc + r) * NR..].as_mut_ptr(),
            );
            // SAFETY: src holds `len` floats from q * 48, buf 48 from (q * kc + r) * 48
            // (asserted above); the caller checked the CPU has `isa`.
            unsafe {
                match isa {
                    Isa::Avx512 => copy_panel_row(from, len, to),
                    Isa::Avx2 => copy_panel_row_avx2(from, len, to),
                }
            };
        }
    }
}

/// `dst[..NR]` := `src[..len]`, zeros after.
///
/// # Safety
/// `src` holds `len` floats, `dst` NR; the CPU has AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn copy_panel_row(src: *const f32, len: usize, dst: *mut f32) {
    for v in 0..NV {
        let mask = lane_mask(len.saturating_sub(16 * v));
        // SAFETY: the caller's; masked-off lanes are not read.
        unsafe {
            _mm512_storeu_ps(
                dst.add(16 * v),
                _mm512_maskz_loadu_ps(mask, src.add(16 * v)),
            )
        };
    }
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn copy_panel_row(_: *const f32, _: usize, _: *mut f32) {
    unreachable!("the AVX-512 GEMM runs only where the CPU has AVX-512F")
}

/// Where one tile writes: c's element (i, j) at `offset + i * ld + j` for i < rows, j < cols;
/// its rows are bias rows `bias ..`.
struct TileAt {
    offset: usize,
    ld: usize,
    rows: usize,
    cols: usize,
    bias: usize,
}

/// Which block of K a tile's sums come from (see [`Epilogue`]).
struct Pass<'a> {
    first: bool,
    last: bool,
    epilogue: Epilogue<'a>,
}

/// The tile's 24 accumulators (8 rows x 3 vectors) over kc steps of one packed A
/// micro-panel (kc x 8) and B's kc x 48, then its write-back.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn tile_kernel(
    kc: usize,
    a: *const f32,
    b: BSource,
    c: SendPtr,
    at: &TileAt,
    pass: &Pass<'_>,
) {
    // Three arrays of rows, not one of [row][vector]: LLVM keeps these in registers.
    let mut acc0 = [_mm512_setzero_ps(); MR];
    let mut acc1 = [_mm512_setzero_ps(); MR];
    let mut acc2 = [_mm512_setzero_ps(); MR];
    let mut masks = [0u16; NV];
    for (v, m) in masks.iter_mut().enumerate() {
        *m = lane_mask(at.cols.saturating_sub(16 * v));
    }
    // SAFETY: the caller's: a holds kc x 8 floats, b kc rows of the tile's columns (a
    // panel: 48, zero-padded); the tile lies inside c.
    unsafe {
        // One step of depth: B's row p (NV vectors) times A's 8 values of that step.
        macro_rules! step {
            ($p:expr, $row:expr) => {
                let row: [__m512; NV] = $row;
                for i in 0..MR {
                    let a_i = _mm512_set1_ps(*a.add($p * MR + i));
                    acc0[i] = _mm512_fmadd_ps(a_i, row[0], acc0[i]);
                    acc1[i] = _mm512_fmadd_ps(a_i, row[1], acc1[i]);
                    acc2[i] = _mm512_fmadd_ps(a_i, row[2], acc2[i]);
                }
            };
        }
        match b {
            BSource::Panel(panel) => {
                for p in 0..kc {
                    let r = panel.add(p * NR);
                    step!(
                        p,
                        [
                            _mm512_loadu_ps(r),
                            _mm512_loadu_ps(r.add(16)),
                            _mm512_loadu_ps(r.add(32)),
                        ]
                    );
                }
            }
            BSource::Rows(base, rows) => {
                // Masked: a row's last tile may end inside the row's last vector.
                for p in 0..kc {
                    let r = base.add(*rows.add(p));
                    step!(
                        p,
                        [
                            _mm512_maskz_loadu_ps(masks[0], r),
                            _mm512_maskz_loadu_ps(masks[1], r.add(16)),
                            _mm512_maskz_loadu_ps(masks[2], r.add(32)),
                        ]
                    );
                }
            }
        }
        // The write-back indexes rows by a bound known only at run time: it reads a copy,
        // so the accumulators above stay in registers (indexing them would keep them in
        // memory, a store of each after every FMA).
        let mut sums = [[_mm512_setzero_ps(); NV]; MR];
        for i in 0..MR {
            sums[i] = [acc0[i], acc1[i], acc2[i]];
        }
        write_tile(&sums, &masks, c, at, pass);
    }
}

/// Writes a tile's sums into c: plus c's old values after the first pass over depth, else
/// plus bias and residual; ReLU on the last pass when the epilogue asks for it.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn write_tile(
    sums: &[[__m512; NV]; MR],
    masks: &[u16; NV],
    c: SendPtr,
    at: &TileAt,
    pass: &Pass<'_>,
) {
    let e = pass.epilogue;
    // SAFETY: the caller's: the tile (at.rows x at.cols at at.offset, stride at.ld) lies
    // inside c and, when given, the residual.
    unsafe {
        for (i, sums) in sums.iter().enumerate().take(at.rows) {
            let row = at.offset + i * at.ld;
            let out = c.0.add(row);
            let bias = _mm512_set1_ps(e.bias.map_or(0.0, |b| b[at.bias + i]));
            for v in 0..NV {
                let base = if !pass.first {
                    _mm512_maskz_loadu_ps(masks[v], out.add(16 * v))
                } else if let Some(r) = e.residual {
                    let r = _mm512_maskz_loadu_ps(masks[v], r.as_ptr().add(row + 16 * v));
                    _mm512_add_ps(bias, r)
                } else {
                    bias
                };
                let mut y = _mm512_add_ps(sums[v], base);
                if pass.last && e.relu {
                    y = _mm512_max_ps(y, _mm512_setzero_ps());
                }
                _mm512_mask_storeu_ps(out.add(16 * v), masks[v], y);
            }
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn tile_kernel(_: usize, _: *const f32, _: BSource, _: SendPtr, _: &TileAt, _: &Pass<'_>) {
    unreachable!("the AVX-512 GEMM runs only where the CPU has AVX-512F")
}

/// `dst[..NR]` := `src[..len]`, zeros after, in 8-lane vectors.
///
/// # Safety
/// `src` holds `len` floats, `dst` NR; the CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn copy_panel_row_avx2(src: *const f32, len: usize, dst: *mut f32) {
    for v in 0..NR / 8 {
        let mask = lane_mask8(len.saturating_sub(8 * v));
        // SAFETY: the caller's; masked-off lanes are not read.
        unsafe { _mm256_storeu_ps(dst.add(8 * v), _mm256_maskload_ps(src.add(8 * v), mask)) };
    }
}

/// The first `n` of 8 lanes as an AVX2 load / store mask (all of them for n >= 8).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) fn lane_mask8(n: usize) -> __m256i {
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    _mm256_cmpgt_epi32(_mm256_set1_epi32(n.min(8) as i32), lanes)
}

/// Rows of A per AVX2 tile, and 8-lane vectors of B per tile row: BLIS's Haswell shape, 12
/// accumulators, 2 loads of B and 6 broadcasts of A for 12 FMAs a step, 15 of the 16
/// registers. (Sub-tiles of the 8 x 48 tile, 4 x 16, kept 8 accumulators: 6 loads for 8 FMAs
/// and no slack over the FMA latency, 60-66% of the FMA peak on Zen 3; 4 x 24, 12
/// accumulators and 3 vectors of B, spilled.) Its rows cross the packed 8-row tiles.
const MR2: usize = 6;
const NV2: usize = 2;
/// Steps ahead that the AVX2 kernel prefetches B's rows read in place.
const PREFETCH: usize = 16;

/// [`tile_kernel`] on AVX2 + FMA for one 6 x 16 tile: row i's A values of step p at
/// `a_rows[i] + 8 p`, summed over all kc steps in registers, then written back.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn tile_kernel_avx2(
    kc: usize,
    a_rows: &[*const f32; MR2],
    b: BSource,
    c: SendPtr,
    at: &TileAt,
    pass: &Pass<'_>,
) {
    let mut masks = [_mm256_setzero_si256(); NV2];
    for (v, m) in masks.iter_mut().enumerate() {
        *m = lane_mask8(at.cols.saturating_sub(8 * v));
    }
    // Six arrays of vectors, one per row, so that LLVM keeps them in registers.
    let mut acc0 = [_mm256_setzero_ps(); NV2];
    let mut acc1 = [_mm256_setzero_ps(); NV2];
    let mut acc2 = [_mm256_setzero_ps(); NV2];
    let mut acc3 = [_mm256_setzero_ps(); NV2];
    let mut acc4 = [_mm256_setzero_ps(); NV2];
    let mut acc5 = [_mm256_setzero_ps(); NV2];
    let [a0, a1, a2, a3, a4, a5] = *a_rows;
    // SAFETY: the caller's: each row pointer holds kc x 8 floats, b kc rows of the tile's
    // columns (a panel: 48 a row, zero-padded; rows: masked to the tile's columns where it
    // ends).
    unsafe {
        // One step of depth: B's row (2 vectors) times the 6 rows' values of that step.
        macro_rules! step {
            ($p:expr, $row:expr) => {
                let row: [__m256; NV2] = $row;
                let p = $p * MR;
                macro_rules! fma_row {
                    ($acc:ident, $a:ident) => {
                        let x = _mm256_set1_ps(*$a.add(p));
                        $acc[0] = _mm256_fmadd_ps(x, row[0], $acc[0]);
                        $acc[1] = _mm256_fmadd_ps(x, row[1], $acc[1]);
                    };
                }
                fma_row!(acc0, a0);
                fma_row!(acc1, a1);
                fma_row!(acc2, a2);
                fma_row!(acc3, a3);
                fma_row!(acc4, a4);
                fma_row!(acc5, a5);
            };
        }
        // A loop per source, so each keeps its loads plain: masked loads (and the masks'
        // registers) only where the tile ends inside these 16 columns.
        match b {
            BSource::Panel(panel) => {
                for p in 0..kc {
                    let r = panel.add(p * NR);
                    step!(p, [_mm256_loadu_ps(r), _mm256_loadu_ps(r.add(8))]);
                }
            }
            BSource::Rows(base, rows) if 8 * NV2 <= at.cols => {
                for p in 0..kc {
                    let r = base.add(*rows.add(p));
                    if p + PREFETCH < kc {
                        let ahead = base.add(*rows.add(p + PREFETCH)) as *const i8;
                        _mm_prefetch::<_MM_HINT_T0>(ahead);
                        _mm_prefetch::<_MM_HINT_T0>(ahead.add(60));
                    }
                    step!(p, [_mm256_loadu_ps(r), _mm256_loadu_ps(r.add(8))]);
                }
            }
            BSource::Rows(base, rows) => {
                for p in 0..kc {
                    let r = base.add(*rows.add(p));
                    step!(
                        p,
                        [
                            _mm256_maskload_ps(r, masks[0]),
                            _mm256_maskload_ps(r.add(8), masks[1]),
                        ]
                    );
                }
            }
        }
        let sums = [acc0, acc1, acc2, acc3, acc4, acc5];
        write_subtile_avx2(&sums[..at.rows], &masks, c, at, pass);
    }
}

/// [`write_tile`] for an AVX2 tile.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn write_subtile_avx2(
    sums: &[[__m256; NV2]],
    masks: &[__m256i; NV2],
    c: SendPtr,
    at: &TileAt,
    pass: &Pass<'_>,
) {
    let e = pass.epilogue;
    // SAFETY: the caller's: the tile lies inside c and, when given, the residual.
    unsafe {
        for (i, sums) in sums.iter().enumerate() {
            let row = at.offset + i * at.ld;
            let out = c.0.add(row);
            let bias = _mm256_set1_ps(e.bias.map_or(0.0, |b| b[at.bias + i]));
            for v in 0..NV2 {
                let base = if !pass.first {
                    _mm256_maskload_ps(out.add(8 * v), masks[v])
                } else if let Some(r) = e.residual {
                    let r = _mm256_maskload_ps(r.as_ptr().add(row + 8 * v), masks[v]);
                    _mm256_add_ps(bias, r)
                } else {
                    bias
                };
                let mut y = _mm256_add_ps(sums[v], base);
                if pass.last && e.relu {
                    y = _mm256_max_ps(y, _mm256_setzero_ps());
                }
                _mm256_maskstore_ps(out.add(8 * v), masks[v], y);
            }
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn tile_kernel_avx2(
    _: usize,
    _: &[*const f32; MR2],
    _: BSource,
    _: SendPtr,
    _: &TileAt,
    _: &Pass<'_>,
) {
    unreachable!("the AVX2 GEMM runs only where the CPU has AVX2 and FMA")
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn copy_panel_row_avx2(_: *const f32, _: usize, _: *mut f32) {
    unreachable!("the AVX2 GEMM runs only where the CPU has AVX2 and FMA")
}

/// The first `n` of 16 lanes (all of them for n >= 16).
pub(super) fn lane_mask(n: usize) -> u16 {
    ((1u32 << n.min(16)) - 1) as u16
}
