//! The wgpu wrappers of PGCN's attention adjacency and aggregation, CTR-GC's relations and
//! aggregation.
//! Parameters and shape rules: [`crate::ops::graph_conv`]; kernels: `kernels/`.

use super::graph_tiles::{GRAPH_TILING, GraphTiling};
use super::params::*;
use super::{dispatch_elements, u32_of};
use crate::device::Overrides;
use crate::device::kernel;
use crate::device::{Context, Kernel, KernelFamily, Precision};
use crate::error::Result;
use crate::gpu_tensor::GpuTensor;
use crate::ops::{Activation, nctv};

const PGCN_ATTENTION: Kernel = kernel!(pgcn_attention);

const GRAPH_AGGREGATE: Kernel = kernel!(graph_aggregate);

const CTR_RELATION: Kernel = kernel!(ctr_relation);

const CTR_AGGREGATE: Kernel = kernel!(ctr_aggregate);

/// The tiled family's ctr_aggregate (`kernels/tiled/ctr_aggregate.wgsl`): 32 x 8 invocations per
/// 32 frames of one channel, its adjacency and frames staged in workgroup memory; for graphs
/// of up to 32 nodes (a lane per node), wider ones run [`CTR_AGGREGATE`].
const TILED_CTR_AGGREGATE: Kernel = kernel!(tiled / ctr_aggregate);

/// The tiled family's pgcn_attention (`kernels/tiled/pgcn_attention.wgsl`): one workgroup of
/// 32 x 8 invocations per (sample, subset, split of Ce * T) computes the V x V product of its
/// split, its operands staged 32 rows at a time in workgroup memory; for graphs of up to 32
/// nodes.
const TILED_PGCN_ATTENTION: Kernel = kernel!(tiled / pgcn_attention);

const TILED_ATTENTION_FINISH: Kernel = kernel!(tiled / pgcn_attention_finish);

/// The tiled kernels' tile.
const TILE: GraphTiling = GRAPH_TILING;

/// PGCN's adjacency from attention over the whole sequence:
/// `out[n, i, v, w] = sigmoid(coef[i] * sum_{c,t} a_i[n,c,t,v] b_i[n,c,t,w] / (Ce*T)) + adj[i, v, w]`.
///
/// proj: (N, 2*S*Ce, T, V), the conv_a outputs of every subset then the conv_b outputs;
/// coef: (S); adj: (S, V, V), fixed A + PA. Out: (N, S, V, V). Kernels:
/// `kernels/shared/pgcn_attention.wgsl` (one entry per invocation) or, in the tiled family for V <= 32,
/// `kernels/tiled/pgcn_attention.wgsl` (a (sample, subset, split of Ce*T) per workgroup, both
/// operands shared through workgroup memory; `kernels/tiled/pgcn_attention_finish.wgsl` adds
/// the splits).
pub fn pgcn_attention(
    ctx: &Context,
    out: [usize; 4],
    proj: &GpuTensor,
    coef: &GpuTensor,
    adj: &GpuTensor,
) -> Result<GpuTensor> {
    const OP: &str = "pgcn_attention";
    let [n, s, v, _] = out;
    let ce = proj.shape()[1] / (2 * s);
    let t = proj.shape()[2];
    let y = GpuTensor::uninit_as(ctx, OP, &out, proj.precision())?;
    if ctx.kernel_family().fallback() == KernelFamily::Tiled && v <= TILE.max_nodes() {
        tiled_pgcn_attention(ctx, [proj, coef, adj], &y, [s, ce, t, v])?;
    } else {
        let trips = |len: usize| super::nested_loop_trips(&[len as u64]);
        let ranges = super::split_reduction(ctx, OP, ce * t, trips)?;
        let last = ranges.len() - 1;
        for (i, &(k_lo, k_hi)) in ranges.iter().enumerate() {
            let [subsets, ce32, t32, v32, k_lo, k_hi] = u32s(OP, [s, ce, t, v, k_lo, k_hi])?;
            let params = AttentionParams {
                subsets,
                ce: ce32,
                t: t32,
                v: v32,
                k_lo,
                k_hi,
                ..Default::default()
            };
            ctx.dispatch(
                &PGCN_ATTENTION,
                &Overrides::new()
                    .flag("ACCUMULATE", i > 0)
                    .flag("FINISH", i == last),
                bytemuck::bytes_of(&params),
                &[proj.binding(), coef.binding(), adj.binding(), y.binding()],
                [
                    u32_of(OP, "adjacency entries", (v * v).div_ceil(64))?,
                    params.subsets,
                    u32_of(OP, "batch", n)?,
                ],
            )?;
        }
    }
    ctx.add_flops(crate::ops::graph_conv::pgcn_attention_flops(
        out,
        proj.shape(),
    ));
    Ok(y)
}

/// The tiled family's pgcn_attention into y (N, S, V, V): K = Ce * T split into chunks of at
/// most 2,048 products (64 steps), one workgroup each, so a long sequence runs N * S * splits
/// workgroups; one split writes y itself, several write f32 partial sums that
/// `kernels/tiled/pgcn_attention_finish.wgsl` adds up in a second dispatch. Where the adapter
/// caps loop iterations, chunks shrink until an invocation's loops fit.
fn tiled_pgcn_attention(
    ctx: &Context,
    [proj, coef, adj]: [&GpuTensor; 3],
    y: &GpuTensor,
    [s, ce, t, v]: [usize; 4],
) -> Result<()> {
    const OP: &str = "pgcn_attention";
    let name = TILED_PGCN_ATTENTION.name;
    ctx.check_workgroup(name, TILE.threads() as u32, TILE.workgroup_bytes())?;
    let n = y.shape()[0];
    let len = ce * t;
    let chunk = tiled_attention_chunk(ctx, name, v)?;
    let splits = len.div_ceil(chunk);
    let [subsets, ce32, t32, v32, chunk, splits32] = u32s(OP, [s, ce, t, v, chunk, splits])?;
    let params = TiledAttentionParams {
        subsets,
        ce: ce32,
        t: t32,
        v: v32,
        chunk,
        splits: splits32,
        ..Default::default()
    };
    let grid = [splits32, subsets, u32_of(OP, "batch", n)?];
    let unused = ctx.unused_binding();
    let bindings = |out, partial| [proj.binding(), coef.binding(), adj.binding(), out, partial];
    if splits == 1 {
        let split = Overrides::new().flag("SPLIT", false);
        let b = bindings(y.binding(), unused);
        return ctx.dispatch(
            &TILED_PGCN_ATTENTION,
            &split,
            bytemuck::bytes_of(&params),
            &b,
            grid,
        );
    }
    // The partial sums stay f32 in an f16 context: they are sums, not stored activations.
    let partial = GpuTensor::uninit_as(ctx, OP, &[n, s, splits, v * v], Precision::F32)?;
    let b = bindings(unused, partial.raw_binding());
    ctx.dispatch(
        &TILED_PGCN_ATTENTION,
        &Overrides::new().flag("SPLIT", true),
        bytemuck::bytes_of(&params),
        &b,
        grid,
    )?;
    finish_tiled_attention(ctx, &partial, [coef, adj], y, [n, s, v, splits, len])
}

/// The products per split: the tile's chunk, less a step at a time while an invocation's
/// loops exceed the adapter's loop budget.
fn tiled_attention_chunk(ctx: &Context, name: &'static str, v: usize) -> Result<usize> {
    let mut chunk = TILE.chunk;
    while chunk > TILE.step
        && ctx
            .loop_budget()
            .is_some_and(|b| tiled_attention_loop_trips(chunk, v) > b)
    {
        chunk -= TILE.step;
    }
    ctx.check_loop_trips(name, tiled_attention_loop_trips(chunk, v))?;
    Ok(chunk)
}

/// y := sigmoid(coef * (the splits' partial sums added up) / (Ce * T)) + adj.
fn finish_tiled_attention(
    ctx: &Context,
    partial: &GpuTensor,
    [coef, adj]: [&GpuTensor; 2],
    y: &GpuTensor,
    [n, s, v, splits, len]: [usize; 5],
) -> Result<()> {
    const OP: &str = "pgcn_attention";
    ctx.check_loop_trips(
        TILED_ATTENTION_FINISH.name,
        super::nested_loop_trips(&[splits as u64]),
    )?;
    dispatch_elements(
        ctx,
        &TILED_ATTENTION_FINISH,
        &Overrides::new(),
        n * s * v * v,
        {
            let [len, subsets, vv, splits, products] =
                u32s(OP, [n * s * v * v, s, v * v, splits, len])?;
            AttentionFinishParams {
                len,
                subsets,
                vv,
                splits,
                products,
                ..Default::default()
            }
        },
        &[
            partial.raw_binding(),
            coef.binding(),
            adj.binding(),
            y.binding(),
        ],
    )
}

/// Loop iterations of one tiled-family pgcn_attention invocation summing `len` products: per
/// step, its share of the staging loop (step * V entries over the workgroup) and the step's
/// multiply-adds (and the loop's exit); then the 4 stores.
fn tiled_attention_loop_trips(len: usize, v: usize) -> u64 {
    use super::nested_loop_trips as nest;
    let steps = len.div_ceil(TILE.step) as u64;
    let per_step = (TILE.step * v).div_ceil(TILE.threads()) as u64 + 1 + (TILE.step as u64 + 1);
    nest(&[steps]) + steps * per_step + nest(&[4])
}

/// `y[n, i*C + c, t, w] = sum_v x[n, c, t, v] * adj[n, i, v, w]` for every subset i.
///
/// Rows (c, t) one `graph_aggregate` invocation computes: 8 on the blocked family (CPU
/// adapters pay per load, and 8 rows share each adjacency load), 4 on the tiled family (GPUs:
/// RADV gives the 8-row kernel 72 VGPRs, 4 waves per SIMD on GCN).
fn aggregate_rows(family: KernelFamily) -> usize {
    match family {
        KernelFamily::Blocked => 8,
        KernelFamily::Tiled | KernelFamily::Coop | KernelFamily::CoopEmulated => 4,
    }
}

/// x: (N, C, T, V); adj: (N, S, V, V). Out: (N, S*C, T, V). Kernel `kernels/shared/graph_aggregate.wgsl`.
pub fn graph_aggregate(
    ctx: &Context,
    out: [usize; 4],
    x: &GpuTensor,
    adj: &GpuTensor,
) -> Result<GpuTensor> {
    const OP: &str = "graph_aggregate";
    let [n, c, t, v] = nctv(OP, "x", x.shape())?;
    let rows = aggregate_rows(ctx.kernel_family().fallback());
    let trips = super::nested_loop_trips(&[adj.shape()[1] as u64, v as u64]);
    // Each subset ends with `rows` rows of 4-node stores.
    let stores = adj.shape()[1] as u64 * rows as u64 * super::nested_loop_trips(&[4]);
    ctx.check_loop_trips(OP, trips + stores)?;
    let y = GpuTensor::uninit_as(ctx, OP, &out, x.precision())?;
    // One invocation per `rows` rows (c, t) x 4 output nodes.
    let len = n * (c * t).div_ceil(rows) * v.div_ceil(4);
    let params = aggregate_params(OP, len, [c, t, v, adj.shape()[1]])?;
    dispatch_elements(
        ctx,
        &GRAPH_AGGREGATE,
        &Overrides::new().size("ROWS", rows as u32),
        len,
        params,
        &[x.binding(), adj.binding(), y.binding()],
    )?;
    ctx.add_flops(crate::ops::graph_conv::graph_aggregate_flops(out));
    Ok(y)
}

/// CTR-GC relations: `m[n, k*R + r, 0, u*V + v] = tanh(p[n, k*R + r, 0, u] - p[n, S*R + k*R + r, 0, v])`.
///
/// proj: (N, 2*S*R, 1, V), the time-mean conv1 outputs of every subset then conv2's.
/// Out: (N, S*R, 1, V*V). Kernel `kernels/shared/ctr_relation.wgsl`.
pub fn ctr_relation(ctx: &Context, out: [usize; 4], proj: &GpuTensor) -> Result<GpuTensor> {
    const OP: &str = "ctr_relation";
    let len = out.iter().product();
    let [len, half, v] = u32s(OP, [len, out[1], proj.shape()[3]])?;
    let params = RelationParams {
        len,
        half,
        v,
        ..Default::default()
    };
    super::map_elements(
        ctx,
        (OP, &CTR_RELATION),
        &Overrides::new(),
        proj,
        &out,
        params,
    )
}

/// CTR-GC aggregation summed over subsets, with BatchNorm shift, residual and activation:
/// `y[n,c,t,u] = act(shift[c] + res[n,c,t,u] + sum_{k,v} (adj[n,k*C+c,0,u*V+v] + pa[k,u,v]) x3[n,k*C+c,t,v])`.
///
/// x3: (N, S*C, T, V); adj: (N, S*C, 1, V*V); pa: (S, V, V); shift: (C); residual and y:
/// (N, C, T, V). Kernels: `kernels/shared/ctr_aggregate.wgsl` (4 frames per invocation) or, in the
/// tiled family for V <= 32, `kernels/tiled/ctr_aggregate.wgsl` (the channel's adjacency and 32
/// frames shared through workgroup memory).
#[allow(clippy::too_many_arguments)]
pub fn ctr_aggregate(
    ctx: &Context,
    out: [usize; 4],
    x3: &GpuTensor,
    adj: &GpuTensor,
    pa: &GpuTensor,
    shift: &GpuTensor,
    residual: Option<&GpuTensor>,
    act: Activation,
) -> Result<GpuTensor> {
    const OP: &str = "ctr_aggregate";
    let [n, c, t, v] = out;
    let s = pa.shape()[0];
    let (pa, shift) = (
        &super::weight_f32(ctx, pa)?,
        &super::weight_f32(ctx, shift)?,
    );
    let adj = &super::weight_f32(ctx, adj)?;
    let y = GpuTensor::uninit_as(ctx, OP, &out, x3.precision())?;
    let unused = ctx.unused_binding();
    let bindings = [
        x3.binding(),
        adj.raw_binding(),
        pa.raw_binding(),
        shift.raw_binding(),
        residual.map_or(unused, |r| r.binding()),
        y.binding(),
    ];
    let constants = Overrides::new()
        .flag("HAS_RESIDUAL", residual.is_some())
        .flag("RELU", act.is_relu());
    if ctx.kernel_family().fallback() == KernelFamily::Tiled && v <= TILE.max_nodes() {
        let kernel = TILED_CTR_AGGREGATE.name;
        ctx.check_workgroup(kernel, TILE.threads() as u32, TILE.workgroup_bytes())?;
        ctx.check_loop_trips(kernel, tiled_ctr_loop_trips(s, v))?;
        let [c32, t32, v32, subsets] = u32s(OP, [c, t, v, s])?;
        let params = TiledAggregateParams {
            c: c32,
            t: t32,
            v: v32,
            subsets,
        };
        ctx.dispatch(
            &TILED_CTR_AGGREGATE,
            &constants,
            bytemuck::bytes_of(&params),
            &bindings,
            [
                u32_of(OP, "frame tiles", t.div_ceil(TILE.frames))?,
                u32_of(OP, "channels", c)?,
                u32_of(OP, "batch", n)?,
            ],
        )?;
    } else {
        ctx.check_loop_trips(OP, super::nested_loop_trips(&[s as u64, v as u64]))?;
        let len = n * c * t.div_ceil(4) * v;
        dispatch_elements(
            ctx,
            &CTR_AGGREGATE,
            &constants,
            len,
            aggregate_params(OP, len, [c, t, v, s])?,
            &bindings,
        )?;
    }
    ctx.add_flops(crate::ops::graph_conv::ctr_aggregate_flops(out, s));
    Ok(y)
}

/// Loop iterations of one tiled-family ctr_aggregate invocation: per subset, its share of the
/// two staging loops (V*V and frames * V entries over the workgroup) and V multiply-add
/// steps; then the 4 stores.
fn tiled_ctr_loop_trips(subsets: usize, v: usize) -> u64 {
    use super::nested_loop_trips as nest;
    let share = |len: usize| len.div_ceil(TILE.threads()) as u64;
    let per_subset = [share(v * v), share(TILE.frames * v), v as u64];
    let inner: u64 = per_subset.iter().map(|&n| n + 1).sum();
    nest(&[subsets as u64]) + subsets as u64 * inner + nest(&[4])
}

/// The shared aggregation kernels' uniform: `len` invocations over x (C, T, V) of `subsets`.
fn aggregate_params(
    op: &'static str,
    len: usize,
    [c, t, v, s]: [usize; 4],
) -> Result<AggregateParams> {
    let [len, c, t, v, subsets] = u32s(op, [len, c, t, v, s])?;
    Ok(AggregateParams {
        len,
        c,
        t,
        v,
        subsets,
        ..Default::default()
    })
}
