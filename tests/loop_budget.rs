//! llvmpipe's loop budget (`Context::loop_budget`): lavapipe gives each shader invocation one
//! counter of 65,535 loop iterations shared by all its loops and, once it runs out, ends
//! every loop early without a word. That made MMGCN's full-width `conv3`, whose SIMD lanes run
//! both of conv3d's paths (2 x 192 channels x 197 trips > 65,535), sum only part of its input.
//!
//! These tests pin the driver fact the ops plan around, then check each op across its
//! threshold: the ops that split their reductions (conv3d over input channels, pgcn_attention
//! over Ce*T) must match the reference at real and at emulated (capped) budgets, and every
//! other kernel with size-dependent loops must refuse, never truncate, work beyond it.
//! Tolerances as in volume_parity / graph_parity: sums of O(1e3) products, 1e-5 relative.

mod common;

use std::sync::Arc;

use common::{assert_close, random, rng};
use mmgcn::HostTensor;
use mmgcn::backend::{Backend, BackendImpl, Gpu, Reference, Window3d};
use mmgcn::device::{AdapterChoice, Context, DeviceOptions, FALLBACK_LOOP_BUDGET, KernelChoice};
use mmgcn::ops::Activation;
use mmgcn::ops::conv::{NodeConv, Pointwise, Temporal};
use mmgcn::ops::pool::MaxPool;
use mmgcn::ops::volume::Conv3d;
use wgpu::util::DeviceExt;

/// A context of its own (capping its budget must not reach the other tests' shared one).
fn own_gpu() -> Option<Gpu> {
    own_gpu_with(KernelChoice::from_env().unwrap().unwrap_or_default())
}

/// [`own_gpu`] running one kernel family.
fn own_gpu_with(kernels: KernelChoice) -> Option<Gpu> {
    common::gpu()?;
    let choice = AdapterChoice::from_env().unwrap_or(AdapterChoice::Fallback);
    let options = DeviceOptions {
        kernels,
        ..DeviceOptions::default()
    };
    let ctx =
        Context::with_options(&choice, options).expect("the test adapter opened once already");
    ctx.set_poison_outputs(true);
    Some(Gpu::new(Arc::new(ctx)))
}

const COUNT_LOOPS: &str = r#"
struct P { outer: u32, inner: u32, _a: u32, _b: u32 }
@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read_write> out: array<u32>;
@compute @workgroup_size(1)
fn main() {
    var n = 0u;
    for (var i = 0u; i < p.outer; i++) {
        for (var j = 0u; j < p.inner; j++) { n += 1u; }
    }
    out[0] = n;
}
"#;

/// How many inner iterations `outer x inner` nested loops complete in one invocation.
fn completed_iterations(ctx: &Context, outer: u32, inner: u32) -> u32 {
    let d = ctx.device();
    let module = d.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("count_loops"),
        source: wgpu::ShaderSource::Wgsl(COUNT_LOOPS.into()),
    });
    let pipeline = d.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: None,
        layout: None,
        module: &module,
        entry_point: Some("main"),
        compilation_options: Default::default(),
        cache: None,
    });
    let params = d.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: None,
        contents: bytemuck::cast_slice(&[outer, inner, 0, 0]),
        usage: wgpu::BufferUsages::UNIFORM,
    });
    let storage = |usage| {
        d.create_buffer(&wgpu::BufferDescriptor {
            label: None,
            size: 4,
            usage,
            mapped_at_creation: false,
        })
    };
    let out = storage(wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC);
    let read = storage(wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST);
    let group = d.create_bind_group(&wgpu::BindGroupDescriptor {
        label: None,
        layout: &pipeline.get_bind_group_layout(0),
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: params.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: out.as_entire_binding(),
            },
        ],
    });
    let mut enc = d.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &group, &[]);
        pass.dispatch_workgroups(1, 1, 1);
    }
    enc.copy_buffer_to_buffer(&out, 0, &read, 0, 4);
    ctx.queue().submit([enc.finish()]);
    read.slice(..)
        .map_async(wgpu::MapMode::Read, |r| r.unwrap());
    d.poll(wgpu::PollType::wait_indefinitely()).unwrap();
    let view = read.slice(..).get_mapped_range().unwrap();
    u32::from_le_bytes([view[0], view[1], view[2], view[3]])
}

#[test]
fn the_adapter_keeps_its_loop_budget_and_cuts_loops_beyond_llvmpipes_counter() {
    let Some(g) = common::gpu() else { return };
    let ctx = g.context();
    let Some(budget) = ctx.loop_budget() else {
        eprintln!("{}: no loop budget (a hardware adapter)", ctx.adapter());
        return;
    };
    assert_eq!(budget, FALLBACK_LOOP_BUDGET);
    // Nested loops whose trips (inner + 1 per outer iteration, + 1 to end the outer loop)
    // fill the budget complete in full: the ops' count and margin are safe.
    let inner = 99;
    let outer = ((budget - 1) / (inner as u64 + 2)) as u32;
    assert_eq!(completed_iterations(ctx, outer, inner), outer * inner);
    // And past llvmpipe's 65,535 loops stop short, silently: this is what the ops plan for.
    // (If a newer Mesa lifts the counter, this fails: the budget can then be revisited.)
    let done = completed_iterations(ctx, 1000, 100);
    assert!(
        done < 100_000 && done > 60_000,
        "1000 x 100 nested iterations: {done} completed"
    );
}

/// conv3d against the reference; cin/cout/frames/kernel from the case.
fn check_conv3d<B: Backend>(
    g: &B,
    what: &str,
    x: [usize; 5],
    cout: usize,
    k: usize,
    stride: [usize; 3],
) {
    let mut r = rng(x.iter().sum::<usize>() as u64 + cout as u64);
    let xt = random(&mut r, &x, 1.0);
    // The encoder's kernels: 3x7x7, 3x3x3, 5x5x5.
    let kd = if k == 7 { 3 } else { k };
    let fan = (x[1] * kd * k * k) as f32;
    let wt = random(&mut r, &[cout, x[1], kd, k, k], fan.sqrt().recip());
    let b = random(&mut r, &[cout], 0.5);
    let ks = wt.shape()[2..].to_vec();
    let p = Conv3d {
        stride,
        padding: [ks[0] / 2, ks[1] / 2, ks[2] / 2],
        act: Activation::Relu,
    };
    let got = g
        .download(
            &g.conv3d(
                &g.upload(&xt).unwrap(),
                &g.upload(&wt).unwrap(),
                Some(&g.upload(&b).unwrap()),
                p,
            )
            .unwrap(),
        )
        .unwrap();
    let want = Reference
        .conv3d(&xt.cast(), &wt.cast(), Some(&b.cast()), p)
        .map(|t| t.cast::<f32>())
        .unwrap();
    let max = want.data().iter().fold(0f32, |m, v| m.max(v.abs())) as f64;
    assert_close(what, &got, &want, 1e-5 * max.max(1.0), 1e-5);
}

/// Every conv3d of the full-width image encoder at 480 x 640 with its 4 frames, at its own
/// input size and channel count (output channels cut to 16: they do not change an
/// invocation's loops). `conv3` is the layer lavapipe computed wrong: before the split, lanes of
/// interior frames ran 2 x 192 x 197 = 75,648 trips and lost part of the sum (max abs 0.71 at
/// |ref| 1.37 on this case, rel 0.27).
/// On every executor: the native CPU executor builds conv3d's columns in blocks of
/// 4M / (Cin*KD*KH*KW) output positions, so conv3 (28,224 rows) crosses many block edges.
fn conv3d_at_every_full_width_image_encoder_shape<B: Backend>(g: &B) {
    let s = [1, 3, 3];
    let one = [1, 1, 1];
    let cases: &[(&str, [usize; 5], usize, [usize; 3])] = &[
        (
            "conv1 3 -> 64, 3x7x7 on 4x480x640",
            [1, 3, 4, 480, 640],
            7,
            s,
        ),
        (
            "conv3 192 -> 192, 3x7x7 on 4x80x107",
            [1, 192, 4, 80, 107],
            7,
            s,
        ),
        (
            "inception3a 96 -> 128, 3^3 on 4x14x18",
            [1, 96, 4, 14, 18],
            3,
            one,
        ),
        (
            "inception3a 16 -> 32, 5^3 on 4x14x18",
            [1, 16, 4, 14, 18],
            5,
            one,
        ),
        (
            "inception3b 128 -> 192, 3^3 on 4x14x18",
            [1, 128, 4, 14, 18],
            3,
            one,
        ),
        (
            "inception3b 32 -> 96, 5^3 on 4x14x18",
            [1, 32, 4, 14, 18],
            5,
            one,
        ),
        (
            "inception4a-4e 96..160, 3^3 on 4x7x9",
            [1, 160, 4, 7, 9],
            3,
            one,
        ),
        (
            "inception4a-4e 16..32, 5^3 on 4x7x9",
            [1, 32, 4, 7, 9],
            5,
            one,
        ),
        (
            "inception5b 192 -> 384, 3^3 on 4x4x5",
            [1, 192, 4, 4, 5],
            3,
            one,
        ),
        (
            "inception5b 48 -> 128, 5^3 on 4x4x5",
            [1, 48, 4, 4, 5],
            5,
            one,
        ),
    ];
    for &(what, x, k, stride) in cases {
        check_conv3d(g, what, x, 16, k, stride);
    }
}

/// Capped budgets split conv3d into 2, 3 and 7 channel chunks (bias in the first, ReLU in
/// the last, both paths taken); a budget below one channel is refused by name.
#[test]
fn conv3d_splits_its_channels_under_a_capped_budget() {
    let Some(g) = own_gpu() else { return };
    // 3x3x3: 2 x 53 trips per channel + 160 for the stores.
    for (cap, what) in [
        (160 + 106 * 12, "2 chunks"),
        (160 + 106 * 9, "3 chunks"),
        (160 + 106 * 4, "7 chunks"),
    ] {
        g.context().cap_loop_budget(cap);
        check_conv3d(&g, what, [2, 25, 4, 19, 23], 21, 3, [1, 1, 1]);
    }
    assert_conv3d_refused_below_one_channel(&g, 100, "conv3d");
}

/// A budget below one input channel's trips: a 3x3x3 conv3d is refused, naming `kernel`.
fn assert_conv3d_refused_below_one_channel(g: &Gpu, cap: u64, kernel: &str) {
    g.context().cap_loop_budget(cap);
    let x = g
        .upload(&HostTensor::<f32>::zeros([1, 2, 3, 9, 9]))
        .unwrap();
    let w = g
        .upload(&HostTensor::<f32>::zeros([4, 2, 3, 3, 3]))
        .unwrap();
    let e = g
        .conv3d(&x, &w, None, Conv3d::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains(kernel) && e.contains("loop iterations"), "{e}");
}

/// The tiled family's conv3d splits the same way: 3x3x3 taps make 27 depth indices a channel;
/// for 21 output channels it takes the 32 x 32 tile (8 x 8 invocations, steps of 8), whose
/// invocation runs at most 22 trips a step of 8 of them plus 26 (counting its vec4 variant,
/// which 25 channels do not take: w's rows are not vec4-aligned), so 13, 9 and 4 channels a
/// dispatch fit the caps (2, 3 and 7 chunks); below one channel it is refused by name. 24
/// channels in chunks of 4 take the vec4 variant.
#[test]
fn tiled_family_conv3d_splits_its_channels_under_a_capped_budget() {
    let Some(g) = own_gpu_with(KernelChoice::Tiled) else {
        return;
    };
    let dispatches = |what: &str| {
        let before = g.context().stats().dispatches;
        check_conv3d(&g, what, [2, 25, 4, 19, 23], 21, 3, [1, 1, 1]);
        g.context().stats().dispatches - before
    };
    // The dispatches besides conv3d's own (poisoning the output).
    let others = dispatches("one chunk") - 1;
    for (cap, chunks) in [(1000, 2), (720, 3), (340, 7)] {
        g.context().cap_loop_budget(cap);
        let what = format!("budget {cap}: {chunks} chunks");
        assert_eq!(dispatches(&what), others + chunks, "{what}");
    }
    check_conv3d(
        &g,
        "24 channels, chunks of 4, vec4",
        [1, 24, 3, 9, 11],
        21,
        3,
        [1, 1, 1],
    );
    assert_conv3d_refused_below_one_channel(&g, 50, "tiled/conv3d");
}

fn pgcn_attention_case(g: &Gpu, ce: usize, t: usize, what: &str) {
    let (s, v) = (3, 26);
    let mut r = rng((ce * t) as u64);
    let proj = random(&mut r, &[2, 2 * s * ce, t, v], 1.0);
    let coef = random(&mut r, &[s], 4.0);
    let adj = random(&mut r, &[s, v, v], 1.0);
    let got = g
        .download(
            &g.pgcn_attention(
                &g.upload(&proj).unwrap(),
                &g.upload(&coef).unwrap(),
                &g.upload(&adj).unwrap(),
            )
            .unwrap(),
        )
        .unwrap();
    let want = Reference
        .pgcn_attention(&proj.cast(), &coef.cast(), &adj.cast())
        .map(|t| t.cast::<f32>())
        .unwrap();
    assert_close(what, &got, &want, 1e-5, 1e-5);
}

/// PGCN's attention sums Ce*T products per entry: a long sequence crosses the real budget
/// (16 x 4,200 = 67,200 terms), a capped one splits a short sequence into 5 ranges.
#[test]
fn pgcn_attention_splits_long_sums() {
    let Some(g) = common::gpu() else { return };
    pgcn_attention_case(
        &g,
        16,
        4200,
        "pgcn_attention Ce 16, T 4200 (over llvmpipe's counter)",
    );
    let Some(capped) = own_gpu() else { return };
    capped.context().cap_loop_budget(400);
    pgcn_attention_case(&capped, 16, 121, "pgcn_attention Ce 16, T 121, budget 400");
}

/// The tiled family's pgcn_attention splits Ce*T over workgroups of at most 2,048 products (39
/// loop trips a step of 32 at V = 26, plus 6: 2,502 for a full chunk), in one dispatch and a
/// finishing one: 67,200 terms at the real budget, and 1,936 under a cap of 400 (chunks shrink
/// to 320), each match the reference; a short sum is one dispatch.
#[test]
fn tiled_family_pgcn_attention_splits_long_sums() {
    let Some(g) = own_gpu_with(KernelChoice::Tiled) else {
        return;
    };
    let dispatches = |ce, t, what: &str| {
        let before = g.context().stats().dispatches;
        pgcn_attention_case(&g, ce, t, what);
        g.context().stats().dispatches - before
    };
    // The dispatches besides the op's own (poisoning the output).
    let others = dispatches(2, 10, "one split") - 1;
    // Several splits: poisoning the partial sums, the splits' dispatch, the finishing one.
    let long = dispatches(16, 4200, "tiled family, Ce 16, T 4200");
    assert_eq!(long, others + 3, "Ce 16, T 4200");
    g.context().cap_loop_budget(400);
    let capped = dispatches(16, 121, "tiled family, Ce 16, T 121, budget 400");
    assert_eq!(capped, others + 3, "Ce 16, T 121, budget 400");
    // Below one step of 32 products, refused by name.
    g.context().cap_loop_budget(40);
    let x = g.upload(&HostTensor::<f32>::zeros([1, 6, 4, 26])).unwrap();
    let coef = g.upload(&HostTensor::<f32>::zeros([3])).unwrap();
    let adj = g.upload(&HostTensor::<f32>::zeros([3, 26, 26])).unwrap();
    let e = g.pgcn_attention(&x, &coef, &adj).unwrap_err().to_string();
    assert!(
        e.contains("tiled/pgcn_attention") && e.contains("loop iterations"),
        "{e}"
    );
}

/// The kernels that do not split refuse work beyond the budget, naming the op; at their
/// threshold's other side they still agree with the reference.
#[test]
fn other_kernels_refuse_rather_than_truncate() {
    let Some(g) = own_gpu() else { return };
    let ctx = g.context();
    let up = |shape: &[usize]| g.upload(&HostTensor::<f32>::zeros(shape.to_vec())).unwrap();
    ctx.cap_loop_budget(30);
    let x = up(&[1, 64, 9, 26]);
    let refusals: Vec<(&str, mmgcn::Result<_>)> = vec![
        (
            "pointwise_conv",
            g.pointwise_conv(&x, &up(&[8, 64]), None, None, Pointwise::default()),
        ),
        (
            "blocked/temporal_conv",
            g.temporal_conv(
                &x,
                &up(&[16, 64, 9]),
                None,
                None,
                Temporal {
                    padding: 4,
                    ..Temporal::default()
                },
            ),
        ),
        (
            "node_conv",
            g.node_conv(&x, &up(&[4, 64, 1, 26]), None, NodeConv::default()),
        ),
        ("adaptive_avg_pool", g.adaptive_avg_pool(&x, 1, 1)),
        ("layer_norm", g.layer_norm(&up(&[1, 64 * 9 * 26]), 1e-5)),
        (
            "max_pool_temporal",
            g.max_pool_temporal(
                &x,
                None,
                MaxPool {
                    kernel: 31,
                    stride: 1,
                    padding: 15,
                },
            ),
        ),
        (
            "max_pool3d",
            g.max_pool3d(
                &up(&[1, 2, 5, 9, 9]),
                Window3d {
                    kernel: [5, 5, 5],
                    stride: [1, 1, 1],
                    padding: [2, 2, 2],
                },
            ),
        ),
        (
            "graph_aggregate",
            g.graph_aggregate(&x, &up(&[1, 3, 26, 26])),
        ),
        (
            "ctr_aggregate",
            g.ctr_aggregate(
                &up(&[1, 3 * 4, 9, 26]),
                &up(&[1, 3 * 4, 1, 26 * 26]),
                &up(&[3, 26, 26]),
                &up(&[4]),
                None,
                Activation::None,
            ),
        ),
    ];
    for (op, result) in refusals {
        let e = result.map(|_| ()).expect_err(op).to_string();
        assert!(e.contains(op) && e.contains("loop iterations"), "{op}: {e}");
    }
    // A time mean over 60,000 frames fits the real budget in one loop; 70,000 does not.
    ctx.cap_loop_budget(u64::MAX);
    let mut r = rng(9);
    let long = random(&mut r, &[1, 3, 60_000, 1], 1.0);
    let got = g
        .download(
            &g.adaptive_avg_pool(&g.upload(&long).unwrap(), 1, 1)
                .unwrap(),
        )
        .unwrap();
    assert_close(
        "time mean of 60,000 frames",
        &got,
        &Reference
            .adaptive_avg_pool(&long.cast(), 1, 1)
            .map(|t| t.cast::<f32>())
            .unwrap(),
        1e-6,
        1e-5,
    );
    let e = g
        .adaptive_avg_pool(&up(&[1, 3, 70_000, 1]), 1, 1)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("adaptive_avg_pool") && e.contains("loop iterations"),
        "{e}"
    );
}

per_executor!(conv3d_at_every_full_width_image_encoder_shape);
