//! The wgpu wrappers of the image encoder's conv3d and 3D max pooling.
//! Parameters and shape rules: [`crate::ops::volume`]; kernels: `kernels/`.

use mmgcn_reference::Window3d;

use super::blocked_tiles as blocked;
use super::conv;
use super::gemm::{self, Gemm, Tiling};
use super::params::*;
use super::tune::candidates::{Candidate, Pick};
use super::u32_of;
use crate::device::Overrides;
use crate::device::kernel;
use crate::device::{Context, Kernel, Precision};
use crate::error::Result;
use crate::gpu_tensor::GpuTensor;
use crate::ops::volume::*;

const BLOCKED_CONV3D: Kernel = kernel!(blocked / conv3d);

/// The tiled family's conv3d (`kernels/tiled/conv3d.wgsl`, written by `tools/gen_tiled_kernels.py`):
/// the same 64 x 64 workgroup-memory tiles as its pointwise and temporal convs.
const TILED_CONV3D: Kernel = kernel!(tiled / conv3d);

/// Its vec4 variant: w loaded 4 at a time where the channel range keeps w's vec4s whole.
const TILED_CONV3D_VEC4: Kernel = kernel!(tiled / conv3d_vec4);

const MAX_POOL3D: Kernel = kernel!(max_pool3d);

/// The generated blocked conv3d's tiling (`tools/gen_blocked_kernels.py`, CONV3D): 8 x 4
/// invocations, each 16 output channels x 8 positions, each input channel's taps summed apart
/// (on the 48 -> 48 3x7x7 check case: rel error 8.1e-7 -> 1.8e-7 for 5% of the speed).
const CONV3D_TILING: Tiling = Tiling::Blocked {
    wg: blocked::CONV3D_WG,
    block: blocked::CONV3D_BLOCK,
};

/// One family's conv3d kernel and its tiling (a tiled-family tiling has a `step`), with the
/// variant loading w as vec4s, for dispatches whose depth range keeps them whole.
struct Conv3dKernel<'a> {
    kernel: &'a Kernel,
    vec4: Option<&'a Kernel>,
    tiling: Tiling,
}

impl Conv3dKernel<'_> {
    /// The kernel of `gemm`; the tiled family's at the tile its pointwise and temporal convs
    /// take for `cout` output channels, the coop family's at its tile for x `x`.
    fn of<'a>(
        ctx: &Context,
        (gemm, pick): (Gemm<'a>, Option<Pick>),
        x: &GpuTensor,
        cout: usize,
    ) -> Conv3dKernel<'a> {
        let tuned = pick.and_then(|pick| tuned_kernel(ctx, gemm, pick, x.precision()));
        if let Some((kernel, vec4, tiling)) = tuned {
            return Conv3dKernel {
                kernel,
                vec4,
                tiling,
            };
        }
        match gemm {
            Gemm::Blocked => Conv3dKernel {
                kernel: &BLOCKED_CONV3D,
                vec4: None,
                tiling: CONV3D_TILING,
            },
            Gemm::Tiled => Conv3dKernel {
                kernel: &TILED_CONV3D,
                vec4: Some(&TILED_CONV3D_VEC4),
                tiling: gemm::tiled_tiling(cout),
            },
            Gemm::Coop(k) => Conv3dKernel {
                kernel: &k.conv3d,
                vec4: None,
                tiling: Tiling::coop(ctx, k, x.precision()),
            },
        }
    }

    /// Loop iterations of one invocation summing `channels` input channels of `kernel` taps.
    fn trips(&self, channels: usize, kernel: [usize; 3]) -> u64 {
        let t = self.tiling;
        let depth = (channels * kernel.iter().product::<usize>()) as u64;
        match t {
            Tiling::Blocked { .. } => return conv3d_loop_trips(channels, kernel),
            Tiling::Coop { .. } => return gemm::gemm_loop_trips(t, depth),
            Tiling::Tiled { .. } => {}
        }
        // Either variant may run a range: the larger count.
        let vec4 = t.with_vec4(true, false);
        conv::tiled_gemm_loop_trips(t, depth).max(conv::tiled_gemm_loop_trips(vec4, depth))
    }
}

/// conv3d's kernel, its vec4 variant and tiling at `c` on `gemm`; None where `c` does not
/// apply.
fn tuned_kernel<'a>(
    ctx: &Context,
    gemm: Gemm<'a>,
    pick: Pick,
    precision: Precision,
) -> Option<(&'a Kernel, Option<&'a Kernel>, Tiling)> {
    match (pick.candidate, gemm) {
        (Candidate::Blocked { wg }, Gemm::Blocked) => Some((
            &BLOCKED_CONV3D,
            None,
            Tiling::Blocked {
                wg,
                block: blocked::CONV3D_BLOCK,
            },
        )),
        (Candidate::Tiled { wg, step, .. }, Gemm::Tiled | Gemm::Coop(_)) => {
            (!pick.checked || Candidate::tiled_fits(wg, step, true)).then_some((
                &TILED_CONV3D,
                Some(&TILED_CONV3D_VEC4),
                Tiling::tiled(wg, step),
            ))
        }
        (Candidate::Coop, Gemm::Coop(k)) => {
            Some((&k.conv3d, None, Tiling::coop(ctx, k, precision)))
        }
        _ => None,
    }
}

/// Every kernel source conv3d's tile candidates run on `gemm` (the tuning cache's hash).
pub(super) fn tuned_sources(gemm: Gemm<'_>) -> Vec<&'static str> {
    let tiled = [TILED_CONV3D.source, TILED_CONV3D_VEC4.source];
    match gemm {
        Gemm::Blocked => vec![BLOCKED_CONV3D.source],
        Gemm::Tiled => tiled.to_vec(),
        Gemm::Coop(k) => std::iter::once(k.conv3d.source).chain(tiled).collect(),
    }
}

/// `y[n, o, z, i, j] = act(bias[o] + sum_{c,a,p,q} w[o, c, a, p, q] x[n, c, z*sd - pd + a, i*sh - ph + p, j*sw - pw + q])`.
///
/// x: (N, Cin, D, H, W); w: (Cout, Cin, KD, KH, KW); bias: (Cout). y: (N, Cout, OD, OH, OW).
/// Kernels: `kernels/blocked/conv3d.wgsl` (blocked family: implicit GEMM, 16 x 8 register blocks) or
/// `kernels/tiled/conv3d.wgsl` (tiled family: implicit GEMM in 64 x 64 workgroup-memory tiles of
/// 256 invocations, 4 x 4 outputs each; `conv3d_vec4.wgsl` where Cin is a multiple of 4).
/// A 1 x 1 x 1 conv is
/// cheaper as the pointwise conv over (D, H*W), which the image encoder uses instead.
/// Runs on the GEMM kernels `gemm` ([`super::coop::gemm`] picks the context's).
pub(super) fn conv3d_in(
    ctx: &Context,
    gemm: (Gemm<'_>, Option<Pick>),
    out: [usize; 5],
    x: &GpuTensor,
    w: &GpuTensor,
    bias: Option<&GpuTensor>,
    p: Conv3d,
) -> Result<GpuTensor> {
    const OP: &str = "conv3d";
    let (w, bias) = (&super::weight_f32(ctx, w)?, super::bias_f32(ctx, bias)?);
    let bias = bias.as_ref();
    let cin = x.shape()[1];
    let [_, _, kd, kh, kw] = ncdhw(OP, "w", w.shape())?;
    let y = GpuTensor::uninit_as(ctx, OP, &out, x.precision())?;
    let mut params = conv3d_params(x.shape(), w.shape(), out, p)?;
    let cols = u32_of(OP, "output positions", out[2] * out[3] * out[4])?;
    let family = Conv3dKernel::of(ctx, gemm, x, out[1]);
    let (name, tiling) = (family.kernel.name, family.tiling);
    if tiling.workgroup_bytes() > 0 {
        let (x, y) = tiling.wg();
        ctx.check_workgroup(name, x * y, tiling.workgroup_bytes())?;
    }
    let unused = ctx.unused_binding();
    let chunks = super::split_reduction(ctx, name, cin, |c| family.trips(c, [kd, kh, kw]))?;
    let last = chunks.len() - 1;
    for (i, &(c_lo, c_hi)) in chunks.iter().enumerate() {
        [params.c_lo, params.c_hi] = u32s(OP, [c_lo, c_hi])?;
        // The bias once (first), the ReLU after the whole sum (last).
        let bias = bias.filter(|_| i == 0);
        let taps = kd * kh * kw;
        let constants = tiling
            .constants((c_hi - c_lo) * taps)
            .flag("HAS_BIAS", bias.is_some())
            .flag("RELU", p.act.is_relu() && i == last)
            .flag("ACCUMULATE", i > 0);
        // w's rows (Cin x taps) and the range's ends on multiples of 4: every vec4 whole.
        let aligned = [cin, c_lo, c_hi]
            .iter()
            .all(|c| (c * taps).is_multiple_of(4));
        let kernel = match family.vec4 {
            Some(k) if aligned => k,
            _ => family.kernel,
        };
        ctx.dispatch(
            kernel,
            &constants,
            bytemuck::bytes_of(&params),
            &[
                x.binding(),
                w.raw_binding(),
                bias.map_or(unused, |b| b.raw_binding()),
                y.binding(),
            ],
            [
                cols.div_ceil(tiling.tile().1),
                (out[1] as u32).div_ceil(tiling.tile().0),
                out[0] as u32,
            ],
        )?;
    }
    ctx.add_flops(crate::ops::conv_flops(&out, w.numel()));
    Ok(y)
}

/// The kernel's uniform parameters, the channel range (`c_lo..c_hi`) left to the caller.
fn conv3d_params(x: &[usize], w: &[usize], out: [usize; 5], p: Conv3d) -> Result<Conv3dParams> {
    const OP: &str = "conv3d";
    let [n, cin, d, h, wd] = ncdhw(OP, "x", x)?;
    let [_, _, kd, kh, kw] = ncdhw(OP, "w", w)?;
    let [n, cin, cout, d, h, w, od, oh, ow, kd, kh, kw] = u32s(
        OP,
        [n, cin, out[1], d, h, wd, out[2], out[3], out[4], kd, kh, kw],
    )?;
    let [sd, sh, sw] = u32s(OP, p.stride)?;
    let [pd, ph, pw] = u32s(OP, p.padding)?;
    Ok(Conv3dParams {
        n,
        cin,
        cout,
        d,
        h,
        w,
        od,
        oh,
        ow,
        kd,
        kh,
        kw,
        sd,
        sh,
        sw,
        pd,
        ph,
        pw,
        c_lo: 0,
        c_hi: 0,
    })
}

/// Loop iterations of one conv3d invocation summing `channels` input channels: both paths'
/// loops over (channel, KD, KH, KW) count (lanes of one SIMD group may take either), plus
/// the epilogue's 2 x 16 stores of 4 columns.
fn conv3d_loop_trips(channels: usize, kernel: [usize; 3]) -> u64 {
    let [kd, kh, kw] = kernel.map(|k| k as u64);
    let path = super::nested_loop_trips(&[channels as u64, kd, kh, kw]);
    let stores = 2 * blocked::CONV3D_BLOCK.0 as u64 * super::nested_loop_trips(&[4]);
    2 * path + stores
}

/// 3D max pooling. x: (N, C, D, H, W) -> (N, C, OD, OH, OW). Kernel `kernels/shared/max_pool3d.wgsl`.
pub fn max_pool3d(
    ctx: &Context,
    out: [usize; 5],
    x: &GpuTensor,
    win: Window3d,
) -> Result<GpuTensor> {
    const OP: &str = "max_pool3d";
    let [_, _, d, h, w] = ncdhw(OP, "x", x.shape())?;
    ctx.check_loop_trips(OP, super::nested_loop_trips(&win.kernel.map(|k| k as u64)))?;
    let len = out.iter().product();
    let [len, d, h, w, od, oh, ow] = u32s(OP, [len, d, h, w, out[2], out[3], out[4]])?;
    let [kd, kh, kw] = u32s(OP, win.kernel)?;
    let [sd, sh, sw] = u32s(OP, win.stride)?;
    let [pd, ph, pw] = u32s(OP, win.padding)?;
    let params = MaxPool3dParams {
        len,
        d,
        h,
        w,
        od,
        oh,
        ow,
        kd,
        kh,
        kw,
        sd,
        sh,
        sw,
        pd,
        ph,
        pw,
    };
    super::map_elements(ctx, (OP, &MAX_POOL3D), &Overrides::new(), x, &out, params)
}
