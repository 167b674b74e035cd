//! The wgpu wrappers of pointwise, temporal and node convs: kernel choice per family, tilings and
//! loop budgets.
//! Parameters and shape rules: [`crate::ops::conv`]; kernels: `kernels/`.

use super::{bias_f32, u32_of, weight_f32};
use crate::device::{Context, Kernel, KernelFamily};
use crate::error::Result;
use crate::ops::Activation;
use crate::ops::conv::*;
use crate::tensor::GpuTensor;

const BLOCKED_POINTWISE: Kernel = Kernel {
    name: "blocked/pointwise_conv",
    source: include_str!("../../../kernels/blocked/pointwise_conv.wgsl"),
    entry: "main",
};

const TEMPORAL: Kernel = Kernel {
    name: "temporal_conv",
    source: include_str!("../../../kernels/shared/temporal_conv.wgsl"),
    entry: "main",
};

const BLOCKED_TEMPORAL: Kernel = Kernel {
    name: "blocked/temporal_conv",
    source: include_str!("../../../kernels/blocked/temporal_conv.wgsl"),
    entry: "main",
};

/// The tiled family's convs (`kernels/tiled/`, written by `tools/gen_gpu_kernels.py`).
const TILED_POINTWISE: Kernel = Kernel {
    name: "tiled/pointwise_conv",
    source: include_str!("../../../kernels/tiled/pointwise_conv.wgsl"),
    entry: "main",
};

const TILED_TEMPORAL: Kernel = Kernel {
    name: "tiled/temporal_conv",
    source: include_str!("../../../kernels/tiled/temporal_conv.wgsl"),
    entry: "main",
};

/// Their vec4 variants: w and x (pointwise) or w (temporal) loaded 4 at a time, where the
/// shapes keep every vec4 aligned.
const TILED_POINTWISE_VEC4: Kernel = Kernel {
    name: "tiled/pointwise_conv_vec4",
    source: include_str!("../../../kernels/tiled/pointwise_conv_vec4.wgsl"),
    entry: "main",
};

const TILED_TEMPORAL_VEC4: Kernel = Kernel {
    name: "tiled/temporal_conv_vec4",
    source: include_str!("../../../kernels/tiled/temporal_conv_vec4.wgsl"),
    entry: "main",
};

/// How a conv kernel tiles its output: invocations per workgroup and the (output channels,
/// columns) block each invocation accumulates; for the tiled family's kernels also the depth
/// indices staged a step and the workgroup memory that takes (their sizes are the override
/// constants `WG` and `STEP`; the blocked family's `WG_X` and `WG_Y`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Tiling {
    pub(super) wg: (u32, u32),
    pub(super) block: (u32, u32),
    /// Depth indices per step of the tiled family's tiles; 0 for the blocked family.
    pub(super) step: u32,
    /// Bytes of `var<workgroup>` memory; 0 for the blocked family.
    pub(super) workgroup_bytes: u32,
    /// The tiled family's vec4 variants: w, and B, loaded as vec4s (`*_vec4.wgsl`).
    pub(super) vec4: (bool, bool),
}

impl Tiling {
    /// The tiled family's template at `wg` x `wg` invocations, 4 x 4 outputs each (a tile of
    /// 4 wg x 4 wg), `step` depth indices a step: w's and B's tile x step blocks in workgroup
    /// memory.
    const fn tiled(wg: u32, step: u32) -> Self {
        Self {
            wg: (wg, wg),
            block: (4, 4),
            step,
            workgroup_bytes: 2 * 4 * wg * step * 4,
            vec4: (false, false),
        }
    }

    /// The same tile, w (and B) loaded as vec4s.
    pub(super) const fn with_vec4(self, w: bool, b: bool) -> Self {
        Self {
            vec4: (w, b),
            ..self
        }
    }

    /// Output channels (and columns) of one workgroup's tile.
    pub(super) fn tile(self) -> (u32, u32) {
        (self.block.0 * self.wg.1, self.block.1 * self.wg.0)
    }
}

/// The tiled family's conv tiles: 64 x 64 (16 x 16 invocations, 8 KiB) by default, 32 x 32
/// (8 x 8, 4 KiB) for convs of at most 32 output channels, where a 64-row tile would compute
/// at least half its rows for nothing and launch a quarter of the workgroups.
const TILED_TILING: Tiling = Tiling::tiled(16, 16);

const TILED_TILING_NARROW: Tiling = Tiling::tiled(8, 16);

/// Whether x (N, Cin, T, V) keeps a 1x1 conv's vec4s aligned: Cin (w's rows) and T*V (x's
/// channel planes) multiples of 4.
fn vec4_aligned(x: &[usize]) -> bool {
    x[1].is_multiple_of(4) && (x[2] * x[3]).is_multiple_of(4)
}

/// The tiled family's tile for a conv of `cout` output channels.
pub(super) fn tiled_tiling(cout: usize) -> Tiling {
    if cout <= 32 {
        TILED_TILING_NARROW
    } else {
        TILED_TILING
    }
}

/// `temporal_conv.wgsl`: 4 x 4 blocks, any groups (depthwise included).
const TEMPORAL_TILING: Tiling = Tiling {
    wg: (8, 8),
    block: (4, 4),
    step: 0,
    workgroup_bytes: 0,
    vec4: (false, false),
};

/// The generated kernels (`tools/gen_conv_kernels.py`, POINTWISE and TEMPORAL): 16 x 16
/// blocks. On lavapipe every storage load costs a loop over SIMD lanes, so FMAs per load
/// decide the speed: the 256 -> 512 pointwise check ran at 0.77 GFLOP/s with
/// 4 x 4 blocks, 1.47 with 8 x 8, 2.57 with 16 x 16. Both sum their input channels in chunks
/// (two-level), which cut the check cases' relative error 2.5-3x for 3-7% of the speed.
const BLOCKED_TILING: Tiling = Tiling {
    wg: (8, 2),
    block: (16, 16),
    step: 0,
    workgroup_bytes: 0,
    vec4: (false, false),
};

fn conv_constants(
    tiling: Tiling,
    bias: bool,
    residual: bool,
    act: Activation,
) -> Vec<(&'static str, f64)> {
    let mut c = vec![
        ("HAS_BIAS", bias as u8 as f64),
        ("HAS_RESIDUAL", residual as u8 as f64),
        ("RELU", act.is_relu() as u8 as f64),
    ];
    c.extend(tiling_constants(tiling));
    c
}

/// The override constants that size a conv kernel's workgroup and tiles.
pub(super) fn tiling_constants(tiling: Tiling) -> Vec<(&'static str, f64)> {
    if tiling.step > 0 {
        vec![("WG", tiling.wg.0 as f64), ("STEP", tiling.step as f64)]
    } else {
        vec![("WG_X", tiling.wg.0 as f64), ("WG_Y", tiling.wg.1 as f64)]
    }
}

fn conv_grid(tiling: Tiling, out: [usize; 4]) -> [u32; 3] {
    let cols = (out[2] * out[3]) as u32;
    [
        cols.div_ceil(tiling.block.1 * tiling.wg.0),
        (out[1] as u32).div_ceil(tiling.block.0 * tiling.wg.1),
        out[0] as u32,
    ]
}

/// The tensors one conv dispatch binds, in the kernels' binding order.
struct ConvOperands<'a> {
    x: &'a GpuTensor,
    w: &'a GpuTensor,
    bias: Option<&'a GpuTensor>,
    residual: Option<&'a GpuTensor>,
}

/// Loop iterations of one invocation of a conv kernel with weights `w` (Cout, Cin/groups[, K]),
/// an upper bound from each kernel's loop nest (both of a branch's paths counted: SIMD lanes
/// may take either), for [`Context::check_loop_trips`].
fn conv_loop_trips(kernel: &Kernel, tiling: Tiling, w: &[usize]) -> u64 {
    use super::nested_loop_trips as nest;
    let cin_g = w[1] as u64;
    let k = w.get(2).copied().unwrap_or(1) as u64;
    let (rows, chunk) = (BLOCKED_TILING.block.0 as u64, 16u64);
    // Every blocked kernel stores rows x 4 calls of 4 columns.
    let stores = rows * 4 * nest(&[4]);
    match kernel.name {
        "blocked/pointwise_conv" => nest(&[cin_g.div_ceil(chunk), chunk]) + stores,
        // The tiled family's template (a tiling with a step); depth: channels, or x taps.
        _ if tiling.step > 0 => tiled_gemm_loop_trips(tiling, cin_g * k),
        "blocked/temporal_conv" => nest(&[cin_g.div_ceil(4), 4, k]) + stores,
        _ => nest(&[4, cin_g, k, 4]) + nest(&[cin_g, k, 4]) + 2 * nest(&[4, 4]),
    }
}

/// Loop iterations of one invocation of the tiled family's tiled GEMM template
/// (`tools/gen_gpu_kernels.py`) at `tiling` over `depth` depth indices: per step of
/// `tiling.step` indices, its share of the loads of w's and B's blocks (tile x step /
/// invocations values, or a quarter as many vec4s, each scattered by a loop of 4) and `step`
/// FMA steps; then 4 x 4 stores.
pub(super) fn tiled_gemm_loop_trips(tiling: Tiling, depth: u64) -> u64 {
    use super::nested_loop_trips as nest;
    let step = tiling.step as u64;
    let values = (tiling.tile().0 * tiling.step / (tiling.wg.0 * tiling.wg.1)) as u64;
    let load = |vec4: bool| {
        if vec4 {
            nest(&[values / 4, 4])
        } else {
            nest(&[values])
        }
    };
    let per_step = load(tiling.vec4.0) + load(tiling.vec4.1) + nest(&[step]);
    let steps = depth.div_ceil(step);
    nest(&[steps]) + steps * per_step + nest(&[4, 4])
}

/// Allocates y and records one conv kernel: both conv kernels share bindings, override
/// constants, grid and the (N, Cin, Cout, Tin, Tout, V, ...) head of their params.
fn record_conv(
    ctx: &Context,
    op: &'static str,
    (kernel, tiling): (&Kernel, Tiling),
    out: [usize; 4],
    t: ConvOperands<'_>,
    extra: &[(&'static str, usize)],
    act: Activation,
) -> Result<GpuTensor> {
    // Budgets are the kernel's, so their errors name it; sizes are the op's.
    ctx.check_loop_trips(kernel.name, conv_loop_trips(kernel, tiling, t.w.shape()))?;
    if tiling.workgroup_bytes > 0 {
        ctx.check_workgroup(
            kernel.name,
            tiling.wg.0 * tiling.wg.1,
            tiling.workgroup_bytes,
        )?;
    }
    let y = GpuTensor::uninit_as(ctx, op, &out, t.x.precision())?;
    let head = [
        ("batch", out[0]),
        ("input channels", t.x.shape()[1]),
        ("output channels", out[1]),
        ("input frames", t.x.shape()[2]),
        ("output frames", out[2]),
        ("nodes", out[3]),
    ];
    let mut params = head
        .iter()
        .chain(extra)
        .map(|&(what, v)| u32_of(op, what, v))
        .collect::<Result<Vec<u32>>>()?;
    // The uniform structs are padded to a multiple of 16 bytes.
    params.resize(params.len().div_ceil(4) * 4, 0);
    let unused = ctx.unused_binding();
    ctx.dispatch(
        kernel,
        &conv_constants(tiling, t.bias.is_some(), t.residual.is_some(), act),
        bytemuck::cast_slice(&params),
        &[
            t.x.binding(),
            t.w.raw_binding(),
            t.bias.map_or(unused, |b| b.raw_binding()),
            t.residual.map_or(unused, |r| r.binding()),
            y.binding(),
        ],
        conv_grid(tiling, out),
    )?;
    let per_output = t.w.numel() / out[1].max(1);
    ctx.add_flops(2 * (out.iter().product::<usize>() * per_output) as u64);
    Ok(y)
}

/// `y[n, o, t, v] = act(bias[o] + sum_c w[o, c] x[n, c, t*t_stride, v] + residual[n, o, t, v])`.
///
/// x: (N, Cin, Tin, V); w: (Cout, Cin); bias: (Cout); residual and y: (N, Cout, ceil(Tin/t_stride), V).
/// Kernels: `kernels/pointwise_conv.wgsl` (blocked family: 16 x 16 register blocks, no
/// workgroup memory) or `kernels/tiled/pointwise_conv.wgsl` (tiled family: 64 x 64 tiles of 256
/// invocations staged through workgroup memory, 4 x 4 outputs each).
pub fn pointwise_conv(
    ctx: &Context,
    out: [usize; 4],
    x: &GpuTensor,
    w: &GpuTensor,
    bias: Option<&GpuTensor>,
    residual: Option<&GpuTensor>,
    p: Pointwise,
) -> Result<GpuTensor> {
    let kernel = match ctx.kernel_family() {
        KernelFamily::Blocked => (&BLOCKED_POINTWISE, BLOCKED_TILING),
        // vec4s of w's rows and x's channel planes stay aligned, and a 1x1 conv of stride
        // 1 reads B where it writes y.
        KernelFamily::Tiled if vec4_aligned(x.shape()) && p.t_stride == 1 => (
            &TILED_POINTWISE_VEC4,
            tiled_tiling(out[1]).with_vec4(true, true),
        ),
        KernelFamily::Tiled => (&TILED_POINTWISE, tiled_tiling(out[1])),
    };
    let (w, bias) = (&weight_f32(ctx, w)?, bias_f32(ctx, bias)?);
    record_conv(
        ctx,
        "pointwise_conv",
        kernel,
        out,
        ConvOperands {
            x,
            w,
            bias: bias.as_ref(),
            residual,
        },
        &[("stride", p.t_stride)],
        p.act,
    )
}

/// `y[n, o, t, v] = act(bias[o] + residual[n, o, t, v] + sum_{c, k} w[o, c, k] x[n, g*Cg + c, t*stride - padding + k*dilation, v])`.
///
/// x: (N, Cin, Tin, V); w: (Cout, Cin/groups, K); bias: (Cout); residual and y:
/// (N, Cout, Tout, V). Covers the 9x1 convs, the dilated 5x1 branches and depthwise 3x1.
/// Kernels: in the blocked family `kernels/blocked/temporal_conv.wgsl` (16 x 16 register blocks,
/// when blocks of 16 output channels stay in one group) and `kernels/temporal_conv.wgsl`
/// (4 x 4, any groups); in the tiled family `kernels/tiled/temporal_conv.wgsl` (an implicit GEMM
/// in 64 x 64 workgroup tiles) for one group, the shared 4 x 4 kernel for the rest.
pub fn temporal_conv(
    ctx: &Context,
    out: [usize; 4],
    x: &GpuTensor,
    w: &GpuTensor,
    bias: Option<&GpuTensor>,
    residual: Option<&GpuTensor>,
    p: Temporal,
) -> Result<GpuTensor> {
    let extra = [
        ("kernel", w.shape()[2]),
        ("stride", p.stride),
        ("dilation", p.dilation),
        ("padding", p.padding),
        ("groups", p.groups),
    ];
    // Blocks of 16 channels lie in one group when Cout/groups is a multiple of 16.
    let blocked =
        (out[1] / p.groups).is_multiple_of(BLOCKED_TILING.block.0 as usize) || p.groups == 1;
    // The tiled family keeps grouped convs off the 16 x 16 register blocks, which would spill
    // on a SIMT GPU: they take the 4 x 4 kernel.
    let kernel = match ctx.kernel_family() {
        // w's rows (Cin x K) stay vec4-aligned.
        KernelFamily::Tiled if p.groups == 1 && (w.shape()[1] * w.shape()[2]).is_multiple_of(4) => {
            (
                &TILED_TEMPORAL_VEC4,
                tiled_tiling(out[1]).with_vec4(true, false),
            )
        }
        KernelFamily::Tiled if p.groups == 1 => (&TILED_TEMPORAL, tiled_tiling(out[1])),
        KernelFamily::Tiled => (&TEMPORAL, TEMPORAL_TILING),
        KernelFamily::Blocked if blocked => (&BLOCKED_TEMPORAL, BLOCKED_TILING),
        KernelFamily::Blocked => (&TEMPORAL, TEMPORAL_TILING),
    };
    let (w, bias) = (&weight_f32(ctx, w)?, bias_f32(ctx, bias)?);
    record_conv(
        ctx,
        "temporal_conv",
        kernel,
        out,
        ConvOperands {
            x,
            w,
            bias: bias.as_ref(),
            residual,
        },
        &extra,
        p.act,
    )
}

const NODE_CONV: Kernel = Kernel {
    name: "node_conv",
    source: include_str!("../../../kernels/shared/node_conv.wgsl"),
    entry: "main",
};

/// `y[n,o,t,0] = act(bias[o] + sum_{c,k,v} w[o,c,k,v] x[n, g*Cg + c, t*stride - padding + k, v])`.
///
/// x: (N, Cin, Tin, V); w: (Cout, Cin/groups, K, V); bias: (Cout); y: (N, Cout, Tout, 1).
/// Kernel `kernels/node_conv.wgsl` (one output per invocation: these convs are small).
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
    let params = [
        s[1],
        out[1],
        s[2],
        out[2],
        s[3],
        w.shape()[2],
        p.stride,
        p.padding,
        p.groups,
    ];
    let unused = ctx.unused_binding();
    super::dispatch_elements(
        ctx,
        &NODE_CONV,
        &[
            ("HAS_BIAS", bias.is_some() as u8 as f64),
            ("RELU", p.act.is_relu() as u8 as f64),
        ],
        out.iter().product(),
        &params,
        &[
            x.binding(),
            w.raw_binding(),
            bias.map_or(unused, |b| b.raw_binding()),
            y.binding(),
        ],
    )?;
    ctx.add_flops(2 * (out.iter().product::<usize>() * (w.numel() / out[1])) as u64);
    Ok(y)
}
