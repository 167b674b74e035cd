//! conv3d as a direct convolution on AVX-512 (or AVX2 + FMA, its tile split in four sub-tiles
//! of 16 channels x 6 positions that sum every element in the same order): no im2col matrix,
//! no repacked input. Each
//! register tile is 32 output channels (two 16-lane vectors) x up to 12 consecutive output
//! positions of one output row; for every input channel and tap it loads the 32 channels'
//! weights once and adds them times each position's input value (a broadcast), so 24 FMAs
//! share two weight loads. Depth and height taps that fall in the zero padding are skipped per
//! row (at D = 4 frames a 3-deep kernel would otherwise spend a sixth of its work on zeros);
//! width padding is a zero-padded copy of the input rows.
//!
//! Weights are packed as (ceil(Cout / 32), Cin, KD, KH, KW, 32), zero past Cout, once per
//! weight tensor (the executor keeps the packed copy while the tensor lives), and
//! walked in blocks of input channels small enough to stay in L2 while a run of output rows
//! reuses them. The threads take (channel block, run of tiles) units of one window at a time.
//!
//! Measured against the im2col + `gemm` path it replaces (`cargo bench --bench cpu_kernels`,
//! MMGCN's encoder at 480x640, 2 cores, median of 15 interleaved rounds): conv3 (192 -> 192,
//! 3x7x7, stride (1, 3, 3)) in 0.70x the time, conv1 0.62x, the Inception blocks' 3^3 and
//! 5^3 convs 0.82x and 0.50x (an earlier run of the same kernel, before the tiles wrote bias
//! and ReLU themselves: 0.68x, 0.79x, 0.76x, 0.53x). Routed through the same tile, 1x1 convs were slower
//! than `gemm` (TFGCN 0.28 s against 0.22 s: the tile's transposed write-back costs as much as
//! a 1x1 tile's few FMAs) and PGCN's 9x1 convs (frames flattened into one row, taps as shifts
//! of V) 1-13% slower at every weight-block size tried; a second K x 1 kernel with vectors
//! along positions (6 channels x 64 positions, input read in place, no transposed write-back)
//! came out level with `gemm` (0.98-1.09x the time on PGCN's 9x1 shapes), so 1x1 and K x 1
//! convs stay GEMMs.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

use std::ops::Range;

use rayon::prelude::*;

use super::{Isa, SendPtr};
use crate::ops::volume::Conv3d;

/// Output channels per tile: two AVX-512 vectors.
const CO: usize = 32;
/// Output positions per tile: 24 accumulators + 2 weight vectors + 1 broadcast of 32 registers.
const NR: usize = 12;
/// Bytes of packed weights one block of input channels may hold: an eighth of a 2 MiB L2, so
/// the input rows a run of tiles reads stay beside them (measured here on conv3: 128 KiB beat
/// 64, 256 and 512 KiB, by 10-30% through this machine's noise).
const WEIGHT_BLOCK_BYTES: usize = 128 << 10;
/// Units of work (runs of tiles) per thread and window, so that uneven units still balance.
const UNITS_PER_THREAD: usize = 8;

/// The sizes of one conv3d: x (Cin, D, H, W) per window, w (Cout, Cin, KD, KH, KW), output
/// (OD, OH, OW), and the input's row length once padded in W.
#[derive(Clone, Copy)]
pub(super) struct Shape {
    pub x: [usize; 4],
    pub w: [usize; 5],
    pub out: [usize; 3],
    pub p: Conv3d,
}

impl Shape {
    fn taps(&self) -> usize {
        self.w[2] * self.w[3] * self.w[4]
    }

    fn padded_width(&self) -> usize {
        self.x[3] + 2 * self.p.padding[2]
    }

    /// Floats of the W-padded input of one window (0: the input is read in place).
    pub fn padded_len(&self) -> usize {
        if self.p.padding[2] == 0 {
            0
        } else {
            self.x[0] * self.x[1] * self.x[2] * self.padded_width()
        }
    }

    /// (Cout, Cin, taps) of the weights.
    pub fn weights(&self) -> (usize, usize, usize) {
        (self.w[0], self.w[1], self.taps())
    }

    /// The taps `lo..hi` of a kernel axis of `k` taps whose input index `o * stride + j -
    /// padding` lies inside `0..len`.
    fn valid_taps(o: usize, k: usize, stride: usize, pad: usize, len: usize) -> (usize, usize) {
        let start = o * stride;
        let lo = pad.saturating_sub(start).min(k);
        let hi = (len + pad).saturating_sub(start).min(k).max(lo);
        (lo, hi)
    }
}

/// Floats of `pack_weights`' output for w (Cout, Cin, taps).
pub(super) fn packed_len((cout, cin, taps): (usize, usize, usize)) -> usize {
    cout.div_ceil(CO) * CO * cin * taps
}

/// `packed` (ceil(Cout / 32), Cin, taps, 32) := w (Cout, Cin, taps), zero past Cout.
pub(super) fn pack_weights(
    packed: &mut [f32],
    w: &[f32],
    (cout, cin, taps): (usize, usize, usize),
) {
    packed[..packed_len((cout, cin, taps))]
        .par_chunks_mut(taps * CO)
        .enumerate()
        .for_each(|(r, dst)| {
            let (block, c) = (r / cin, r % cin);
            for (lane, o) in (block * CO..block * CO + CO).enumerate() {
                for tap in 0..taps {
                    dst[tap * CO + lane] = if o < cout {
                        w[(o * cin + c) * taps + tap]
                    } else {
                        0.0
                    };
                }
            }
        });
}

/// w (Cout, Cin, taps) := the inverse of [`pack_weights`] (a permutation: exact).
pub(super) fn unpack_weights(packed: &[f32], (cout, cin, taps): (usize, usize, usize)) -> Vec<f32> {
    let mut w = vec![0.0; cout * cin * taps];
    for (i, wi) in w.iter_mut().enumerate() {
        let (o, c, tap) = (i / (cin * taps), i / taps % cin, i % taps);
        *wi = packed[(((o / CO) * cin + c) * taps + tap) * CO + o % CO];
    }
    w
}

/// `out` (Cin, D, H, W + 2 * pw) := x (Cin, D, H, W) with `pw` zeros either side of each row.
pub(super) fn pad_rows(out: &mut [f32], x: &[f32], s: &Shape) {
    let (w, pw) = (s.x[3], s.p.padding[2]);
    out[..s.padded_len()]
        .par_chunks_mut(s.padded_width())
        .zip(x.par_chunks(w))
        .for_each(|(dst, src)| {
            dst[..pw].fill(0.0);
            dst[pw..pw + w].copy_from_slice(src);
            dst[pw + w..].fill(0.0);
        });
}

/// y (Cout, OD, OH, OW) := act(bias + conv3d of one window x (Cin, D, H, W + 2 * pw)) with
/// the packed weights, `act` the conv's (ReLU or none). Every element of y is written (the
/// first block of input channels stores, later ones add, the last applies the ReLU), so y
/// needs no filling first. The caller checks that the CPU has AVX-512F (`Cpu::avx512`).
pub(super) fn conv3d_window(
    y: &mut [f32],
    x: &[f32],
    packed: &[f32],
    s: &Shape,
    bias: Option<&[f32]>,
    (isa, threads): (Isa, usize),
) {
    let (cout, cin, taps) = (s.w[0], s.w[1], s.taps());
    let [od, oh, ow] = s.out;
    assert_eq!(y.len(), cout * od * oh * ow, "direct conv3d: output size");
    assert!(
        x.len() >= s.x[0] * s.x[1] * s.x[2] * s.padded_width(),
        "direct conv3d: input"
    );
    assert!(
        packed.len() >= packed_len(s.weights()),
        "direct conv3d: packed weights"
    );
    let ci_block = (WEIGHT_BLOCK_BYTES / (taps * CO * 4)).clamp(1, cin);
    if let Some(b) = bias {
        assert_eq!(b.len(), cout, "direct conv3d: bias");
    }
    let epilogue = Epilogue {
        bias,
        relu: s.p.act.is_relu(),
    };
    let y_ptr = SendPtr(y.as_mut_ptr());
    let grid = Grid {
        blocks: cout.div_ceil(CO),
        rows: od * oh,
        row_len: ow,
        cin,
        ci_block,
    };
    grid.run(threads, |block, row, ox0, channels| {
        // SAFETY: tiles write disjoint (channel block, positions) parts of y, inside it
        // (asserted sizes); x and packed are read within the sizes asserted above.
        unsafe {
            conv_tile(
                isa,
                y_ptr,
                x,
                packed,
                s,
                (block, row, ox0),
                channels,
                epilogue,
            )
        };
    });
}

/// The tiles of one window's output: `blocks` channel blocks x `rows` rows of `row_len`
/// positions, each summed over `cin` input channels `ci_block` at a time.
struct Grid {
    blocks: usize,
    rows: usize,
    row_len: usize,
    cin: usize,
    ci_block: usize,
}

impl Grid {
    /// Runs `tile(block, row, first position, input channels)` for every tile and block of
    /// input channels, on the threads. Units are runs of tiles (row-major) of one channel
    /// block, all of one length (but the last, by less than one tile per run): whole rows when
    /// there are many, parts of a row when there are few.
    fn run(&self, threads: usize, tile: impl Fn(usize, usize, usize, Range<usize>) + Sync) {
        let tiles_per_row = self.row_len.div_ceil(NR);
        let tiles = self.rows * tiles_per_row;
        let longest = (self.blocks * tiles)
            .div_ceil(UNITS_PER_THREAD * threads.max(1))
            .clamp(1, tiles);
        // Runs of equal length: a short last run left the threads finishing apart (MMGCN's
        // conv3 took 0.89x the time with 3 runs of 108 tiles instead of 122, 122 and 80).
        let runs = tiles.div_ceil(longest);
        let per_unit = tiles.div_ceil(runs);
        let units = self.blocks * runs;
        (0..units).into_par_iter().for_each(|u| {
            let (block, t0) = (u % self.blocks, (u / self.blocks) * per_unit);
            for c0 in (0..self.cin).step_by(self.ci_block) {
                let channels = c0..(c0 + self.ci_block).min(self.cin);
                for t in t0..(t0 + per_unit).min(tiles) {
                    let (row, ox0) = (t / tiles_per_row, (t % tiles_per_row) * NR);
                    tile(block, row, ox0, channels.clone());
                }
            }
        });
    }
}

/// What a tile's write-back does besides its sums: the tile of the first block of input
/// channels stores `bias + sums`, later ones add their sums, the last applies the ReLU.
#[derive(Clone, Copy)]
struct Epilogue<'a> {
    bias: Option<&'a [f32]>,
    relu: bool,
}

/// Runs one tile of `n` positions and writes it to y (Cout, cols) at channel block `block`,
/// positions `p0 .. p0 + n`: `first` / `last` say whether its input channels are the first /
/// last block (see [`Epilogue`]).
///
/// # Safety
/// The tile's reads from `x` at `x_first` and `packed` at `w_first` stay inside them, and
/// y holds Cout * cols floats.
unsafe fn add_tile(
    y: SendPtr,
    tile: &Tile,
    (x, x_first): (&[f32], usize),
    (packed, w_first): (&[f32], usize),
    (block, p0, n): (usize, usize, usize),
    (cout, cols): (usize, usize),
    (first, last, epilogue): (bool, bool, Epilogue<'_>),
) {
    let mut acc = [[0f32; CO]; NR];
    let co = CO.min(cout - block * CO);
    // SAFETY: the caller's.
    unsafe {
        if tile.channels > 0 {
            let (xs, ws) = (x.as_ptr().add(x_first), packed.as_ptr().add(w_first));
            run_tile(n, tile, xs, ws, &mut acc);
        }
        let y0 = y.0.add(block * CO * cols + p0);
        for l in 0..co {
            let bias = epilogue.bias.map_or(0.0, |b| b[block * CO + l]);
            for (j, lanes) in acc[..n].iter().enumerate() {
                let out = y0.add(l * cols + j);
                let mut v = lanes[l] + if first { bias } else { *out };
                if last && epilogue.relu {
                    v = v.max(0.0);
                }
                *out = v;
            }
        }
    }
}

/// Adds input channels `channels` to the tile of channel block `block`, output row `row`
/// (= z * OH + oy), positions `ox0 .. ox0 + 12` (fewer at the row's end); a tile with no
/// tap inside the input still writes its bias.
#[allow(clippy::too_many_arguments)]
unsafe fn conv_tile(
    isa: Isa,
    y: SendPtr,
    x: &[f32],
    packed: &[f32],
    s: &Shape,
    (block, row, ox0): (usize, usize, usize),
    channels: Range<usize>,
    epilogue: Epilogue<'_>,
) {
    let [cin, d, h, _] = s.x;
    let [_, _, kd, kh, kw] = s.w;
    let [od, oh, ow] = s.out;
    let (z, oy) = (row / oh, row % oh);
    let (a_lo, a_hi) = Shape::valid_taps(z, kd, s.p.stride[0], s.p.padding[0], d);
    let (p_lo, p_hi) = Shape::valid_taps(oy, kh, s.p.stride[1], s.p.padding[1], h);
    let inside = a_lo < a_hi && p_lo < p_hi;
    let (first, last) = (channels.start == 0, channels.end == cin);
    let wp = s.padded_width();
    // Without a tap inside, nothing is read (the tile sums no channel) and the offsets are 0.
    let (zs, ys) = if inside {
        (
            z * s.p.stride[0] + a_lo - s.p.padding[0],
            oy * s.p.stride[1] + p_lo - s.p.padding[1],
        )
    } else {
        (0, 0)
    };
    let taps = kd * kh * kw;
    let tile = Tile {
        isa,
        channels: if inside { channels.len() } else { 0 },
        x_channel: d * h * wp,
        x_depth: h * wp,
        x_row: wp,
        x_step: s.p.stride[2],
        w_channel: taps * CO,
        w_depth: kh * kw * CO,
        w_row: kw * CO,
        depth_taps: a_hi - a_lo,
        row_taps: p_hi - p_lo,
        kw,
    };
    let (x_row, w_first) = if inside {
        (
            ((channels.start * d + zs) * h + ys) * wp + ox0 * s.p.stride[2],
            ((block * cin + channels.start) * taps + (a_lo * kh + p_lo) * kw) * CO,
        )
    } else {
        (0, 0)
    };
    let n = NR.min(ow - ox0);
    // SAFETY: the tile reads x from row (zs, ys) of channel `channels.start` on, over
    // `channels` x the valid taps x positions (ox0 + j) * sw + q < W + 2 * pw, all inside the
    // padded window; the weights it reads are those of this block and these channels; it
    // writes y's elements (block * 32 + l, row, ox0 + j), l < co, j < n, inside y.
    unsafe {
        add_tile(
            y,
            &tile,
            (x, x_row),
            (packed, w_first),
            (block, row * ow + ox0, n),
            (s.w[0], od * oh * ow),
            (first, last, epilogue),
        )
    }
}

/// The strides a tile walks: x in floats per input channel / depth tap / row tap / output
/// position, packed weights per input channel / depth tap / row tap; how many of each to sum.
struct Tile {
    /// Whose kernel sums it.
    isa: Isa,
    channels: usize,
    x_channel: usize,
    x_depth: usize,
    x_row: usize,
    x_step: usize,
    w_channel: usize,
    w_depth: usize,
    w_row: usize,
    depth_taps: usize,
    row_taps: usize,
    kw: usize,
}

/// `acc[j][lane]` := the tile's sum for position j < n (n in 1..=12) and output lane.
unsafe fn run_tile(n: usize, t: &Tile, x: *const f32, w: *const f32, acc: &mut [[f32; CO]; NR]) {
    if t.isa == Isa::Avx2 {
        // SAFETY: the caller's; the caller checked AVX2 and FMA.
        return unsafe { run_tile_avx2(n, t, x, w, acc) };
    }
    macro_rules! dispatch {
        ($($n:literal)*) => {
            // SAFETY: the caller's (see conv_tile); the caller checked AVX-512F (`t.isa`).
            match n {
                $($n => unsafe { tile::<$n>(t, x, w, acc) },)*
                _ => unreachable!("tile of {n} positions"),
            }
        };
    }
    dispatch!(1 2 3 4 5 6 7 8 9 10 11 12)
}

/// The tile's FMAs: lo / hi[j] sum lanes 0..16 / 16..32 of the weights times the input at
/// position j, in registers, stored to `acc` at the end.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn tile<const N: usize>(t: &Tile, x: *const f32, w: *const f32, acc: &mut [[f32; CO]; NR]) {
    let mut lo = [_mm512_setzero_ps(); N];
    let mut hi = [_mm512_setzero_ps(); N];
    // SAFETY: every address is inside the caller's slices (see conv_tile); acc[j] holds 32.
    unsafe {
        for c in 0..t.channels {
            for a in 0..t.depth_taps {
                for p in 0..t.row_taps {
                    let xr = x.add(c * t.x_channel + a * t.x_depth + p * t.x_row);
                    let wr = w.add(c * t.w_channel + a * t.w_depth + p * t.w_row);
                    prefetch_lines(xr.wrapping_add(t.x_row), X_ROW_LINES);
                    for q in 0..t.kw {
                        prefetch_lines(wr.wrapping_add(q * CO + WEIGHT_PREFETCH), 2);
                        let w0 = _mm512_loadu_ps(wr.add(q * CO));
                        let w1 = _mm512_loadu_ps(wr.add(q * CO + 16));
                        for j in 0..N {
                            let v = _mm512_set1_ps(*xr.add(j * t.x_step + q));
                            lo[j] = _mm512_fmadd_ps(w0, v, lo[j]);
                            hi[j] = _mm512_fmadd_ps(w1, v, hi[j]);
                        }
                    }
                }
            }
        }
        for j in 0..N {
            _mm512_storeu_ps(acc[j].as_mut_ptr(), lo[j]);
            _mm512_storeu_ps(acc[j].as_mut_ptr().add(16), hi[j]);
        }
    }
}

/// Floats ahead of the current tap whose weights a tile prefetches: 16 taps, 2 KiB.
const WEIGHT_PREFETCH: usize = 16 * CO;
/// Cache lines of the next input row a tile prefetches: 12 positions at stride 3 under a
/// 7-wide kernel (MMGCN's conv1 and conv3) read 43 floats.
const X_ROW_LINES: usize = 3;

/// Prefetches `lines` cache lines from `at` into L1. Prefetching the next input row and the
/// weights 16 taps ahead made MMGCN's conv3 0.94x and conv1 0.90x as long (the Inception
/// convs level; median of 12-16 rounds in one process, the order rotated each round).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn prefetch_lines(at: *const f32, lines: usize) {
    for l in 0..lines {
        // Prefetches never fault, so `at` may point past the slices (wrapping arithmetic).
        _mm_prefetch::<_MM_HINT_T0>(at.wrapping_add(16 * l) as *const i8);
    }
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn tile<const N: usize>(_: &Tile, _: *const f32, _: *const f32, _: &mut [[f32; CO]; NR]) {
    unreachable!("the direct conv3d runs only where the CPU has AVX-512F")
}

/// Positions per AVX2 sub-tile: 12 accumulators (6 positions x 2 vectors of 8 channels) + 2
/// weight vectors + 1 broadcast of 16 registers.
const NR2: usize = 6;

/// [`run_tile`] on AVX2 + FMA: the 32-channel x n-position tile as sub-tiles of 16 channels x
/// up to 6 positions, each summed over every channel and tap in registers. Every element is
/// summed in the AVX-512 tile's order (channel, depth, row, column tap), so the two agree to
/// the bit.
///
/// # Safety
/// As [`run_tile`]; the CPU has AVX2 and FMA.
unsafe fn run_tile_avx2(
    n: usize,
    t: &Tile,
    x: *const f32,
    w: *const f32,
    acc: &mut [[f32; CO]; NR],
) {
    macro_rules! dispatch {
        ($m:expr, $half:expr, $j0:expr; $($k:literal)*) => {
            // SAFETY: the caller's.
            match $m {
                $($k => unsafe { sub_tile_avx2::<$k>(t, x, w, acc, $half, $j0) },)*
                _ => unreachable!("sub-tile of {} positions", $m),
            }
        };
    }
    for half in 0..CO / 16 {
        for j0 in (0..n).step_by(NR2) {
            dispatch!(NR2.min(n - j0), half, j0; 1 2 3 4 5 6);
        }
    }
}

/// Channels 16 half .. 16 half + 16 of positions j0 .. j0 + M of the tile, into `acc`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn sub_tile_avx2<const M: usize>(
    t: &Tile,
    x: *const f32,
    w: *const f32,
    acc: &mut [[f32; CO]; NR],
    half: usize,
    j0: usize,
) {
    let mut lo = [_mm256_setzero_ps(); M];
    let mut hi = [_mm256_setzero_ps(); M];
    // SAFETY: every address is inside the caller's slices (see conv_tile); acc[j] holds 32.
    unsafe {
        for c in 0..t.channels {
            for a in 0..t.depth_taps {
                for p in 0..t.row_taps {
                    let xr = x.add(c * t.x_channel + a * t.x_depth + p * t.x_row);
                    let wr = w.add(c * t.w_channel + a * t.w_depth + p * t.w_row + 16 * half);
                    for q in 0..t.kw {
                        let w0 = _mm256_loadu_ps(wr.add(q * CO));
                        let w1 = _mm256_loadu_ps(wr.add(q * CO + 8));
                        for j in 0..M {
                            let v = _mm256_set1_ps(*xr.add((j0 + j) * t.x_step + q));
                            lo[j] = _mm256_fmadd_ps(w0, v, lo[j]);
                            hi[j] = _mm256_fmadd_ps(w1, v, hi[j]);
                        }
                    }
                }
            }
        }
        for j in 0..M {
            let out = acc[j0 + j].as_mut_ptr().add(16 * half);
            _mm256_storeu_ps(out, lo[j]);
            _mm256_storeu_ps(out.add(8), hi[j]);
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn sub_tile_avx2<const M: usize>(
    _: &Tile,
    _: *const f32,
    _: *const f32,
    _: &mut [[f32; CO]; NR],
    _: usize,
    _: usize,
) {
    unreachable!("the direct conv3d runs only where the CPU has AVX2 or AVX-512F")
}
