//! What the GEMM-shaped ops (pointwise, K x 1 and 3D convs) share across kernel families:
//! each family's [`Tiling`], a conv kernel with its loop-trip rule ([`ConvKernel`]), the
//! coop family's kernel sets ([`CoopKernels`]) and which of them an op runs ([`Gemm`]).
//! The ops are in `conv.rs` and `volume.rs`; the coop self-check, which runs them, in
//! `coop.rs`.

use super::coop_tiles;
use super::coop_tiles as tiles;
use super::nested_loop_trips as nest;
use super::tiled_tiles as tiled;
use crate::device::Overrides;
use crate::device::kernel;
use crate::device::{Context, CoopSupport, Kernel, Precision};

/// A conv kernel and the rule for the loop iterations one of its invocations runs at a tiling,
/// for a weight of `cin_g` input channels per group and `k` taps (an upper bound from its loop
/// nest, both of a branch's paths counted: SIMD lanes may take either), for
/// [`Context::check_loop_trips`].
pub(super) struct ConvKernel {
    pub(super) kernel: Kernel,
    pub(super) trips: fn(Tiling, u64, u64) -> u64,
}

impl ConvKernel {
    pub(super) const fn new(kernel: Kernel, trips: fn(Tiling, u64, u64) -> u64) -> Self {
        Self { kernel, trips }
    }
}

/// How a conv kernel tiles its output, by family.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Tiling {
    /// Register blocks, no workgroup memory: `wg` (columns, rows) invocations (the override
    /// constants `WG_X`, `WG_Y`), each accumulating `block` (output channels, columns).
    Blocked { wg: (u32, u32), block: (u32, u32) },
    /// `wg` x `wg` invocations of PER x PER outputs, w's and B's tile x `step` blocks staged
    /// through workgroup memory (the override constants `WG`, `STEP`); `vec4`: w, and B,
    /// loaded as vec4s (`*_vec4.wgsl`).
    Tiled {
        wg: u32,
        step: u32,
        vec4: (bool, bool),
    },
    /// The coop family's tile (`kernels/coop/`, sizes in `coop_tiles`): SUBGROUPS subgroups of
    /// `sg` invocations (the override constant `SG`); `split_b`: x staged as two f16 halves
    /// (it is stored in f32; the override constant `SPLIT_B`).
    Coop { sg: u32, split_b: bool, frag: u32 },
}

impl Tiling {
    /// The tiled family's template at `wg` x `wg` invocations, `step` depth indices a step.
    pub(super) const fn tiled(wg: u32, step: u32) -> Self {
        Self::Tiled {
            wg,
            step,
            vec4: (false, false),
        }
    }

    /// The same tile, w (and B) loaded as vec4s (the blocked family has no such variant).
    pub(super) const fn with_vec4(self, w: bool, b: bool) -> Self {
        match self {
            Self::Tiled { wg, step, .. } => Self::Tiled {
                wg,
                step,
                vec4: (w, b),
            },
            other => other,
        }
    }

    /// The coop family's tile for x stored in `x_precision` on `ctx`: the adapter's
    /// smallest subgroup (what its kernels are arranged for; the self-check catches an
    /// adapter that runs another) for the real kernels, the kernels' own default for the
    /// emulated twins.
    pub(super) fn coop(ctx: &Context, kernels: &CoopKernels, x_precision: Precision) -> Self {
        let adapter = ctx.adapter().subgroup_sizes.0;
        let sg = if kernels.emulated || adapter == 0 {
            coop_tiles::SG
        } else {
            adapter
        };
        Self::Coop {
            sg,
            split_b: x_precision == Precision::F32,
            frag: kernels.frag,
        }
    }

    /// Invocations per workgroup (columns, rows).
    pub(super) fn wg(self) -> (u32, u32) {
        match self {
            Self::Blocked { wg, .. } => wg,
            Self::Tiled { wg, .. } => (wg, wg),
            Self::Coop { sg, .. } => (coop_tiles::SUBGROUPS * sg, 1),
        }
    }

    /// Output channels (and columns) of one workgroup's tile.
    pub(super) fn tile(self) -> (u32, u32) {
        let (wg, block) = match self {
            Self::Blocked { wg, block } => (wg, block),
            Self::Tiled { wg, .. } => ((wg, wg), (tiled::PER, tiled::PER)),
            Self::Coop { .. } => return (coop_tiles::TILE, coop_tiles::TILE),
        };
        (block.0 * wg.1, block.1 * wg.0)
    }

    /// Bytes of `var<workgroup>` memory: w's and B's tile x step blocks, f32 (tiled); the
    /// f16 halves' blocks and the accumulator tile (coop).
    pub(super) fn workgroup_bytes(self) -> u32 {
        match self {
            Self::Blocked { .. } => 0,
            Self::Tiled { step, .. } => 2 * self.tile().0 * step * 4,
            Self::Coop { frag, .. } => coop_tiles::workgroup_bytes(frag),
        }
    }

    /// The override constants that size the kernel's workgroup and tiles, for a dispatch that
    /// sums `depth` depth indices: the tiled family's two-level sum only where that is more
    /// than one block of steps (with one block it is the same sum, in more registers).
    pub(super) fn constants(self, depth: usize) -> Overrides {
        match self {
            Self::Blocked { wg, .. } => Overrides::new().size("WG_X", wg.0).size("WG_Y", wg.1),
            Self::Tiled { wg, step, .. } => Overrides::new()
                .size("WG", wg)
                .size("STEP", step)
                .flag("TWO_LEVEL", depth > (tiled::BLOCK * step) as usize),
            Self::Coop { sg, split_b, .. } => {
                Overrides::new().size("SG", sg).flag("SPLIT_B", split_b)
            }
        }
    }
}

/// The tiled family's conv tiles: 64 x 64 (16 x 16 invocations, steps of 16, 8 KiB) by
/// default, 32 x 32 (8 x 8, steps of 8, 2 KiB) for convs of at most 32 output channels, where
/// a 64-row tile would compute at least half its rows for nothing and launch a quarter of the
/// workgroups.
const TILED_TILING: Tiling = Tiling::tiled(tiled::WG, tiled::STEP);

const TILED_TILING_NARROW: Tiling = Tiling::tiled(tiled::NARROW_WG, tiled::NARROW_STEP);

/// The tiled family's tile for a conv of `cout` output channels.
pub(super) fn tiled_tiling(cout: usize) -> Tiling {
    if cout <= tiled::NARROW_COUT {
        TILED_TILING_NARROW
    } else {
        TILED_TILING
    }
}

/// The kernels a GEMM-shaped op runs.
#[derive(Clone, Copy)]
pub(crate) enum Gemm<'a> {
    Blocked,
    Tiled,
    Coop(&'a CoopKernels),
}

/// One set of the coop family's kernels: the real ones or their emulated twins.
pub struct CoopKernels {
    pub(super) pointwise: ConvKernel,
    pub(super) temporal: ConvKernel,
    pub(super) conv3d: Kernel,
    /// The twins: arranged for the kernels' own subgroup size, whatever the adapter's.
    pub(super) emulated: bool,
    /// The fragment's M = N = K: 16 (`kernels/coop/*.wgsl`) or 8 (`*_8x8.wgsl`).
    pub(super) frag: u32,
}

impl CoopKernels {
    /// This set with each kernel's source passed through `edit` and its name marked (a
    /// context caches pipelines by name), both leaked: a test's deliberately wrong variant,
    /// which the self-check must refuse.
    pub fn edited(&self, edit: impl Fn(&str) -> String) -> Self {
        static EDITS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = EDITS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let leak = |k: &Kernel| Kernel {
            source: Box::leak(edit(k.source).into_boxed_str()),
            name: Box::leak(format!("{} (edit {n})", k.name).into_boxed_str()),
            ..*k
        };
        Self {
            pointwise: ConvKernel::new(leak(&self.pointwise.kernel), self.pointwise.trips),
            temporal: ConvKernel::new(leak(&self.temporal.kernel), self.temporal.trips),
            conv3d: leak(&self.conv3d),
            emulated: self.emulated,
            frag: self.frag,
        }
    }
}

/// `kernels/coop/*.wgsl`: cooperative matrices of 16 x 16 x 16 (the adapter's tensor cores).
pub static COOP: CoopKernels = CoopKernels {
    pointwise: ConvKernel::new(kernel!(coop / pointwise_conv), coop_conv_trips),
    temporal: ConvKernel::new(kernel!(coop / temporal_conv), coop_conv_trips),
    conv3d: kernel!(coop / conv3d),
    emulated: false,
    frag: 16,
};

/// `kernels/coop/*_emulated.wgsl`: the same kernels, each cooperative operation emulated.
pub static COOP_EMULATED: CoopKernels = CoopKernels {
    pointwise: ConvKernel::new(kernel!(coop / pointwise_conv_emulated), coop_conv_trips),
    temporal: ConvKernel::new(kernel!(coop / temporal_conv_emulated), coop_conv_trips),
    conv3d: kernel!(coop / conv3d_emulated),
    emulated: true,
    frag: 16,
};

/// `kernels/coop/*_8x8.wgsl`: the same tile on 8 x 8 x 8 fragments, for adapters that report
/// only those (Apple's simdgroup matrices).
pub static COOP_8X8: CoopKernels = CoopKernels {
    pointwise: ConvKernel::new(kernel!(coop / pointwise_conv_8x8), coop_conv_trips),
    temporal: ConvKernel::new(kernel!(coop / temporal_conv_8x8), coop_conv_trips),
    conv3d: kernel!(coop / conv3d_8x8),
    emulated: false,
    frag: 8,
};

/// `kernels/coop/*_8x8_emulated.wgsl`: their twins.
pub static COOP_8X8_EMULATED: CoopKernels = CoopKernels {
    pointwise: ConvKernel::new(kernel!(coop / pointwise_conv_8x8_emulated), coop_conv_trips),
    temporal: ConvKernel::new(kernel!(coop / temporal_conv_8x8_emulated), coop_conv_trips),
    conv3d: kernel!(coop / conv3d_8x8_emulated),
    emulated: true,
    frag: 8,
};

/// The real kernels for `ctx`'s adapter: its fragment size, 16 where it reports both.
pub(super) fn real_kernels(ctx: &Context) -> &'static CoopKernels {
    match CoopSupport::of(ctx.cooperative_matrices(), ctx.features()) {
        CoopSupport::Fits(8) => &COOP_8X8,
        _ => &COOP,
    }
}

/// The coop template over a depth of every channel's taps.
pub(super) fn coop_conv_trips(t: Tiling, cin_g: u64, k: u64) -> u64 {
    gemm_loop_trips(t, cin_g * k)
}

/// Loop iterations of one invocation of the coop template at `tiling` over `depth` depth
/// indices, as the emulated twin runs them (an upper bound for the real kernel, whose
/// cooperative operations are no loops): per step, its share of w's and B's blocks, the loop
/// over the step's fragments and in it each multiply-add's loop over the fragment's depth,
/// `TWIN_UNROLL` indices a trip (B's low half counted: both of a branch's paths count); then
/// per accumulator its store (a loop over a lane's elements) and its epilogue.
pub(super) fn gemm_loop_trips(tiling: Tiling, depth: u64) -> u64 {
    let Tiling::Coop { sg, frag, .. } = tiling else {
        unreachable!("the coop template runs coop tilings only")
    };
    debug_assert!(
        tiles::FRAG_SIZES.contains(&frag),
        "no kernels for {frag} x {frag}"
    );
    let threads = (tiles::SUBGROUPS * sg) as u64;
    let (tile, kstep) = (tiles::TILE as u64, tiles::KSTEP as u64);
    let elems = ((frag * frag) / sg).max(1) as u64;
    let frags = (tiles::REGION / frag) as u64;
    let accumulators = frags * frags;
    let fragments = kstep / frag as u64;
    let mma = nest(&[frag.div_ceil(tiles::TWIN_UNROLL) as u64]);
    let steps = depth.div_ceil(kstep);
    let per_step = 2 * nest(&[tile * kstep / threads])
        + nest(&[fragments])
        + fragments * 3 * accumulators * mma;
    let write_out = nest(&[((tiles::SUBGROUPS * frag * frag) as u64 / threads).max(1)]);
    nest(&[steps]) + steps * per_step + accumulators * (nest(&[elems]) + write_out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fragment sizes the adapter check takes are the ones the generator wrote kernels
    /// for, and each kernel set says its own.
    #[test]
    fn kernel_sets_cover_the_sizes_the_adapter_check_takes() {
        assert_eq!(tiles::FRAG_SIZES, CoopSupport::FRAG_SIZES);
        for (set, frag) in [
            (&COOP, 16),
            (&COOP_EMULATED, 16),
            (&COOP_8X8, 8),
            (&COOP_8X8_EMULATED, 8),
        ] {
            assert_eq!(set.frag, frag);
            let suffix = if frag == 16 { "" } else { "_8x8" };
            assert!(set.conv3d.name.starts_with(&format!("coop/conv3d{suffix}")));
        }
    }
}
