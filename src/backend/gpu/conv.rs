//! The wgpu wrappers of pointwise, temporal and node convs: kernel choice per family, tilings and
//! loop budgets.
//! Parameters and shape rules: [`crate::ops::conv`]; kernels: `kernels/`.

use super::gemm::{ConvKernel, Gemm, Tiling, tiled_tiling};
use super::nested_loop_trips as nest;
use super::params::*;
use super::tune::call::{TunedCall, TunedOp};
use super::tune::candidates::{Candidate, Pick};
use super::{bias_f32, blocked_tiles as blocked, weight_f32};
use crate::device::Overrides;
use crate::device::kernel;
use crate::device::params::KernelParams;
use crate::device::{Context, Kernel, Precision};
use crate::error::Result;
use crate::gpu_tensor::GpuTensor;
use crate::ops::Activation;
use crate::ops::conv::*;

pub(super) const BLOCKED_POINTWISE: ConvKernel =
    ConvKernel::new(kernel!(blocked / pointwise_conv), blocked_pointwise_trips);

pub(super) const TEMPORAL: ConvKernel = ConvKernel::new(kernel!(temporal_conv), temporal_trips);

pub(super) const BLOCKED_TEMPORAL: ConvKernel =
    ConvKernel::new(kernel!(blocked / temporal_conv), blocked_temporal_trips);

/// The tiled family's convs (`kernels/tiled/`, written by `tools/gen_tiled_kernels.py`).
pub(super) const TILED_POINTWISE: ConvKernel =
    ConvKernel::new(kernel!(tiled / pointwise_conv), tiled_conv_trips);

pub(super) const TILED_TEMPORAL: ConvKernel =
    ConvKernel::new(kernel!(tiled / temporal_conv), tiled_conv_trips);

/// Their vec4 variants: w and x (pointwise) or w (temporal) loaded 4 at a time, where the
/// shapes keep every vec4 aligned.
pub(super) const TILED_POINTWISE_VEC4: ConvKernel =
    ConvKernel::new(kernel!(tiled / pointwise_conv_vec4), tiled_conv_trips);

pub(super) const TILED_TEMPORAL_VEC4: ConvKernel =
    ConvKernel::new(kernel!(tiled / temporal_conv_vec4), tiled_conv_trips);

/// Every blocked conv stores its block's rows x 4 calls of 4 columns.
fn blocked_stores(tiling: Tiling) -> u64 {
    let Tiling::Blocked { block, .. } = tiling else {
        unreachable!("the blocked convs run blocked tilings only")
    };
    block.0 as u64 * 4 * nest(&[4])
}

fn blocked_pointwise_trips(t: Tiling, cin_g: u64, _k: u64) -> u64 {
    let chunk = blocked::POINTWISE_CHUNK;
    nest(&[cin_g.div_ceil(chunk), chunk]) + blocked_stores(t)
}

fn blocked_temporal_trips(t: Tiling, cin_g: u64, k: u64) -> u64 {
    let chunk = blocked::TEMPORAL_CHUNK;
    nest(&[cin_g.div_ceil(chunk), chunk, k]) + blocked_stores(t)
}

/// `kernels/shared/temporal_conv.wgsl`: 4 x 4 blocks, no chunks.
fn temporal_trips(_t: Tiling, cin_g: u64, k: u64) -> u64 {
    nest(&[4, cin_g, k, 4]) + nest(&[cin_g, k, 4]) + 2 * nest(&[4, 4])
}

/// The tiled template over a depth of every channel's taps.
fn tiled_conv_trips(t: Tiling, cin_g: u64, k: u64) -> u64 {
    tiled_gemm_loop_trips(t, cin_g * k)
}

/// Whether x (N, Cin, T, V) keeps a 1x1 conv's vec4s aligned: Cin (w's rows) and T*V (x's
/// channel planes) multiples of 4.
fn vec4_aligned(x: &[usize]) -> bool {
    x[1].is_multiple_of(4) && (x[2] * x[3]).is_multiple_of(4)
}

/// `kernels/shared/temporal_conv.wgsl`: 4 x 4 blocks, any groups (depthwise included).
const TEMPORAL_TILING: Tiling = Tiling::Blocked {
    wg: (8, 8),
    block: (4, 4),
};

/// The generated blocked kernels (`tools/gen_blocked_kernels.py`): 16 x 16 blocks. On lavapipe
/// every storage load costs a loop over SIMD lanes, so FMAs per load decide the speed: the
/// 256 -> 512 pointwise check ran at 0.77 GFLOP/s with 4 x 4 blocks, 1.47 with 8 x 8, 2.57
/// with 16 x 16. Both sum their input channels in chunks (two-level), which cut the check
/// cases' relative error 2.5-3x for 3-7% of the speed.
const BLOCKED_POINTWISE_TILING: Tiling = Tiling::Blocked {
    wg: blocked::POINTWISE_WG,
    block: blocked::POINTWISE_BLOCK,
};

const BLOCKED_TEMPORAL_TILING: Tiling = Tiling::Blocked {
    wg: blocked::TEMPORAL_WG,
    block: blocked::TEMPORAL_BLOCK,
};

fn conv_constants(
    (tiling, depth): (Tiling, usize),
    bias: bool,
    residual: bool,
    act: Activation,
) -> Overrides {
    Overrides::new()
        .flag("HAS_BIAS", bias)
        .flag("HAS_RESIDUAL", residual)
        .flag("RELU", act.is_relu())
        .with(tiling.constants(depth))
}

fn conv_grid(tiling: Tiling, out: [usize; 4]) -> [u32; 3] {
    let cols = (out[2] * out[3]) as u32;
    let (rows, columns) = tiling.tile();
    [
        cols.div_ceil(columns),
        (out[1] as u32).div_ceil(rows),
        out[0] as u32,
    ]
}

/// The tensors one conv dispatch binds, in the kernels' binding order.
#[derive(Clone, Copy)]
pub(super) struct ConvOperands<'a> {
    pub(super) x: &'a GpuTensor,
    pub(super) w: &'a GpuTensor,
    pub(super) bias: Option<&'a GpuTensor>,
    pub(super) residual: Option<&'a GpuTensor>,
}

impl<'a> ConvOperands<'a> {
    pub(super) fn new(
        x: &'a GpuTensor,
        w: &'a GpuTensor,
        bias: Option<&'a GpuTensor>,
        residual: Option<&'a GpuTensor>,
    ) -> Self {
        Self {
            x,
            w,
            bias,
            residual,
        }
    }
}

/// Loop iterations of one invocation of the tiled family's tiled GEMM template
/// (`tools/gen_tiled_kernels.py`) at `tiling` over `depth` depth indices: per step of
/// `tiling.step` indices, its share of the loads of w's and B's blocks (tile x step /
/// invocations values, or a quarter as many vec4s, each scattered by a loop of 4) and `step`
/// FMA steps; then 4 x 4 stores.
pub(super) fn tiled_gemm_loop_trips(tiling: Tiling, depth: u64) -> u64 {
    let Tiling::Tiled { wg, step, vec4 } = tiling else {
        unreachable!("the tiled GEMM template runs tiled tilings only")
    };
    let values = (tiling.tile().0 * step / (wg * wg)) as u64;
    let step = step as u64;
    let load = |vec4: bool| {
        if vec4 {
            nest(&[values / 4, 4])
        } else {
            nest(&[values])
        }
    };
    let per_step = load(vec4.0) + load(vec4.1) + nest(&[step]);
    let steps = depth.div_ceil(step);
    nest(&[steps]) + steps * per_step + nest(&[4, 4])
}

/// A pointwise or K x 1 conv's kernel and tiling at `c` on `gemm`, for `call`'s shapes;
/// None where `c` does not apply (another family's, or vec4 on shapes it does not fit), and
/// the rule's choice runs.
fn tuned_kernel<'a>(
    ctx: &Context,
    gemm: Gemm<'a>,
    pick: Pick,
    call: &TunedCall,
    precision: Precision,
) -> Option<(&'a ConvKernel, Tiling)> {
    let c = pick.candidate;
    let pointwise = call.op == TunedOp::Pointwise;
    match (c, gemm) {
        (Candidate::Blocked { wg }, Gemm::Blocked) => {
            let (kernel, block) = if pointwise {
                (&BLOCKED_POINTWISE, blocked::POINTWISE_BLOCK)
            } else {
                (&BLOCKED_TEMPORAL, blocked::TEMPORAL_BLOCK)
            };
            Some((kernel, Tiling::Blocked { wg, block }))
        }
        (Candidate::Tiled { wg, step, vec4 }, Gemm::Tiled | Gemm::Coop(_)) => {
            let tiling = match pick.checked {
                true => c.tiling()?,
                false => Tiling::tiled(wg, step),
            };
            let vec4 = vec4 && call.vec4_aligned();
            let kernel = match (pointwise, vec4) {
                (true, true) => &TILED_POINTWISE_VEC4,
                (true, false) => &TILED_POINTWISE,
                (false, true) => &TILED_TEMPORAL_VEC4,
                (false, false) => &TILED_TEMPORAL,
            };
            Some((kernel, tiling.with_vec4(vec4, vec4 && pointwise)))
        }
        (Candidate::Coop, Gemm::Coop(k)) => {
            let kernel = if pointwise { &k.pointwise } else { &k.temporal };
            Some((kernel, Tiling::coop(ctx, k, precision)))
        }
        _ => None,
    }
}

/// Every kernel source a pointwise (or else K x 1) conv's tile candidates run on `gemm`:
/// what the tuning cache's kernel hash covers.
pub(super) fn tuned_sources(gemm: Gemm<'_>, pointwise: bool) -> Vec<&'static str> {
    let (blocked, tiled, vec4) = match pointwise {
        true => (&BLOCKED_POINTWISE, &TILED_POINTWISE, &TILED_POINTWISE_VEC4),
        false => (&BLOCKED_TEMPORAL, &TILED_TEMPORAL, &TILED_TEMPORAL_VEC4),
    };
    let tiled = [tiled.kernel.source, vec4.kernel.source];
    match gemm {
        Gemm::Blocked => vec![blocked.kernel.source],
        Gemm::Tiled => tiled.to_vec(),
        Gemm::Coop(k) => {
            let own = if pointwise { &k.pointwise } else { &k.temporal };
            std::iter::once(own.kernel.source).chain(tiled).collect()
        }
    }
}

/// Allocates y and records one conv kernel: both conv kernels share bindings, override
/// constants and grid; `params` is the kernel's uniform.
fn record_conv<P: KernelParams>(
    ctx: &Context,
    op: &'static str,
    (conv, tiling): (&ConvKernel, Tiling),
    out: [usize; 4],
    t: ConvOperands<'_>,
    params: P,
    act: Activation,
) -> Result<GpuTensor> {
    let kernel = &conv.kernel;
    // Budgets are the kernel's, so their errors name it; sizes are the op's.
    let (cin_g, k) = (
        t.w.shape()[1] as u64,
        t.w.shape().get(2).map_or(1, |&k| k as u64),
    );
    ctx.check_loop_trips(kernel.name, (conv.trips)(tiling, cin_g, k))?;
    if tiling.workgroup_bytes() > 0 {
        let (x, y) = tiling.wg();
        ctx.check_workgroup(kernel.name, x * y, tiling.workgroup_bytes())?;
    }
    let y = GpuTensor::uninit_as(ctx, op, &out, t.x.precision())?;
    let unused = ctx.unused_binding();
    ctx.dispatch(
        kernel,
        &conv_constants(
            (tiling, (cin_g * k) as usize),
            t.bias.is_some(),
            t.residual.is_some(),
            act,
        ),
        bytemuck::bytes_of(&params),
        &[
            t.x.binding(),
            t.w.raw_binding(),
            t.bias.map_or(unused, |b| b.raw_binding()),
            t.residual.map_or(unused, |r| r.binding()),
            y.binding(),
        ],
        conv_grid(tiling, out),
    )?;
    ctx.add_flops(crate::ops::conv_flops(&out, t.w.numel()));
    Ok(y)
}

/// `y[n, o, t, v] = act(bias[o] + sum_c w[o, c] x[n, c, t*t_stride, v] + residual[n, o, t, v])`.
///
/// x: (N, Cin, Tin, V); w: (Cout, Cin); bias: (Cout); residual and y: (N, Cout, ceil(Tin/t_stride), V).
/// Kernels: `kernels/blocked/pointwise_conv.wgsl` (blocked family: 16 x 16 register blocks, no
/// workgroup memory) or `kernels/tiled/pointwise_conv.wgsl` (tiled family: 64 x 64 tiles of 256
/// invocations staged through workgroup memory, 4 x 4 outputs each).
/// Runs on the GEMM kernels `gemm` ([`super::coop::gemm`] picks the context's).
pub(super) fn pointwise_conv_in(
    ctx: &Context,
    (gemm, pick): (Gemm<'_>, Option<(Pick, &TunedCall)>),
    out: [usize; 4],
    t: ConvOperands<'_>,
    p: Pointwise,
) -> Result<GpuTensor> {
    let ConvOperands { x, w, bias, .. } = t;
    let tuned = pick.and_then(|(pick, call)| tuned_kernel(ctx, gemm, pick, call, x.precision()));
    let kernel = tuned.unwrap_or_else(|| match gemm {
        Gemm::Blocked => (&BLOCKED_POINTWISE, BLOCKED_POINTWISE_TILING),
        // vec4s of w's rows and x's channel planes stay aligned, and a 1x1 conv of stride
        // 1 reads B where it writes y.
        Gemm::Tiled if vec4_aligned(x.shape()) && p.t_stride == 1 => (
            &TILED_POINTWISE_VEC4,
            tiled_tiling(out[1]).with_vec4(true, true),
        ),
        Gemm::Tiled => (&TILED_POINTWISE, tiled_tiling(out[1])),
        Gemm::Coop(k) => (&k.pointwise, Tiling::coop(ctx, k, x.precision())),
    });
    let (w, bias) = (&weight_f32(ctx, w)?, bias_f32(ctx, bias)?);
    record_conv(
        ctx,
        "pointwise_conv",
        kernel,
        out,
        ConvOperands::new(x, w, bias.as_ref(), t.residual),
        pointwise_params(out, x.shape(), p.t_stride)?,
        p.act,
    )
}

/// `y[n, o, t, v] = act(bias[o] + residual[n, o, t, v] + sum_{c, k} w[o, c, k] x[n, g*Cg + c, t*stride - padding + k*dilation, v])`.
///
/// x: (N, Cin, Tin, V); w: (Cout, Cin/groups, K); bias: (Cout); residual and y:
/// (N, Cout, Tout, V). Covers the 9x1 convs, the dilated 5x1 branches and depthwise 3x1.
/// Kernels: in the blocked family `kernels/blocked/temporal_conv.wgsl` (16 x 16 register blocks,
/// when blocks of 16 output channels stay in one group) and `kernels/shared/temporal_conv.wgsl`
/// (4 x 4, any groups); in the tiled family `kernels/tiled/temporal_conv.wgsl` (an implicit GEMM
/// in 64 x 64 workgroup tiles) for one group, the shared 4 x 4 kernel for the rest.
/// Runs on the GEMM kernels `gemm` ([`super::coop::gemm`] picks the context's).
pub(super) fn temporal_conv_in(
    ctx: &Context,
    (gemm, pick): (Gemm<'_>, Option<(Pick, &TunedCall)>),
    out: [usize; 4],
    t: ConvOperands<'_>,
    p: Temporal,
) -> Result<GpuTensor> {
    let ConvOperands { x, w, bias, .. } = t;
    // Blocks of 16 channels lie in one group when Cout/groups is a multiple of 16.
    let blocked =
        (out[1] / p.groups).is_multiple_of(blocked::TEMPORAL_BLOCK.0 as usize) || p.groups == 1;
    // The tiled family keeps grouped convs off the 16 x 16 register blocks, which would spill
    // on a SIMT GPU: they take the 4 x 4 kernel.
    let tuned = pick.and_then(|(pick, call)| tuned_kernel(ctx, gemm, pick, call, x.precision()));
    let kernel = tuned.unwrap_or_else(|| match gemm {
        Gemm::Coop(k) if p.groups == 1 => (&k.temporal, Tiling::coop(ctx, k, x.precision())),
        // w's rows (Cin x K) stay vec4-aligned.
        Gemm::Tiled if p.groups == 1 && (w.shape()[1] * w.shape()[2]).is_multiple_of(4) => (
            &TILED_TEMPORAL_VEC4,
            tiled_tiling(out[1]).with_vec4(true, false),
        ),
        Gemm::Tiled if p.groups == 1 => (&TILED_TEMPORAL, tiled_tiling(out[1])),
        Gemm::Tiled | Gemm::Coop(_) => (&TEMPORAL, TEMPORAL_TILING),
        Gemm::Blocked if blocked => (&BLOCKED_TEMPORAL, BLOCKED_TEMPORAL_TILING),
        Gemm::Blocked => (&TEMPORAL, TEMPORAL_TILING),
    });
    let (w, bias) = (&weight_f32(ctx, w)?, bias_f32(ctx, bias)?);
    record_conv(
        ctx,
        "temporal_conv",
        kernel,
        out,
        ConvOperands::new(x, w, bias.as_ref(), t.residual),
        temporal_params(out, x.shape(), w.shape()[2], p)?,
        p.act,
    )
}

const NODE_CONV: Kernel = kernel!(node_conv);

/// `y[n,o,t,0] = act(bias[o] + sum_{c,k,v} w[o,c,k,v] x[n, g*Cg + c, t*stride - padding + k, v])`.
///
/// x: (N, Cin, Tin, V); w: (Cout, Cin/groups, K, V); bias: (Cout); y: (N, Cout, Tout, 1).
/// Kernel `kernels/shared/node_conv.wgsl` (one output per invocation: these convs are small).
pub fn node_conv(
    ctx: &Context,
    out: [usize; 4],
    x: &GpuTensor,
    w: &GpuTensor,
    bias: Option<&GpuTensor>,
    p: NodeConv,
) -> Result<GpuTensor> {
    const OP: &str = "node_conv";
    let (w, bias) = (&weight_f32(ctx, w)?, bias_f32(ctx, bias)?);
    let bias = bias.as_ref();
    let ws = w.shape();
    ctx.check_loop_trips(
        OP,
        super::nested_loop_trips(&[ws[1], ws[2], ws[3]].map(|d| d as u64)),
    )?;
    let y = GpuTensor::uninit_as(ctx, OP, &out, x.precision())?;
    let s = x.shape();
    let len: usize = out.iter().product();
    let [
        len,
        cin,
        cout,
        t_in,
        t_out,
        v,
        kernel,
        stride,
        padding,
        groups,
    ] = u32s(
        OP,
        [
            len, s[1], out[1], s[2], out[2], s[3], ws[2], p.stride, p.padding, p.groups,
        ],
    )?;
    let params = NodeConvParams {
        len,
        cin,
        cout,
        t_in,
        t_out,
        v,
        kernel,
        stride,
        padding,
        groups,
        ..Default::default()
    };
    let unused = ctx.unused_binding();
    super::dispatch_elements(
        ctx,
        &NODE_CONV,
        &Overrides::new()
            .flag("HAS_BIAS", bias.is_some())
            .flag("RELU", p.act.is_relu()),
        out.iter().product(),
        params,
        &[
            x.binding(),
            w.raw_binding(),
            bias.map_or(unused, |b| b.raw_binding()),
            y.binding(),
        ],
    )?;
    ctx.add_flops(crate::ops::conv_flops(&out, w.numel()));
    Ok(y)
}

/// The 1x1 convs' uniform for x (N, Cin, Tin, V) -> `out`.
fn pointwise_params(out: [usize; 4], x: &[usize], t_stride: usize) -> Result<PointwiseParams> {
    let [n, cin, cout, t_in, t_out, v, t_stride] = u32s(
        "pointwise_conv",
        [out[0], x[1], out[1], x[2], out[2], out[3], t_stride],
    )?;
    Ok(PointwiseParams {
        n,
        cin,
        cout,
        t_in,
        t_out,
        v,
        t_stride,
        _pad: 0,
    })
}

/// The K x 1 convs' uniform for x (N, Cin, Tin, V) and `kernel` taps -> `out`.
fn temporal_params(
    out: [usize; 4],
    x: &[usize],
    kernel: usize,
    p: Temporal,
) -> Result<TemporalParams> {
    let [n, cin, cout, t_in, t_out, v] = u32s(
        "temporal_conv",
        [out[0], x[1], out[1], x[2], out[2], out[3]],
    )?;
    let [kernel, stride, dilation, padding, groups] = u32s(
        "temporal_conv",
        [kernel, p.stride, p.dilation, p.padding, p.groups],
    )?;
    Ok(TemporalParams {
        n,
        cin,
        cout,
        t_in,
        t_out,
        v,
        kernel,
        stride,
        dilation,
        padding,
        groups,
        _pad: 0,
    })
}
