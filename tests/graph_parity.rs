//! The graph-convolution, pooling and channel-window kernels against the CPU reference on the
//! test adapter: seeded random inputs, odd shapes, N > 1, outputs poisoned with NaN.
//!
//! Tolerances: the attention reduction sums Ce*T (up to 16*61 = 976) products in f32 before a
//! sigmoid whose slope is at most 1/4, and the aggregations sum S*V = 78 terms, so 1e-5
//! relative (~150 roundings) holds with margin and still catches any indexing error (O(1)).
//! Max pooling, narrowing and concatenation move values and must be exact; adaptive pooling
//! averages at most 60 values (1e-6).

mod common;

use common::{assert_close, random, rng};
use mmgcn::HostTensor;
use mmgcn::Result;
use mmgcn::backend::{Backend, Reference};
use mmgcn::ops::Activation;
use mmgcn::ops::conv::NodeConv;
use mmgcn::ops::pool::MaxPool;
use mmgcn::ops::resize::Resize;
use rand::Rng;

const REL: f64 = 1e-5;

fn abs_tol(want: &HostTensor, rel: f64) -> f64 {
    let max = want.data().iter().fold(0f32, |m, v| m.max(v.abs())) as f64;
    rel * max.max(1.0)
}

/// Uploads `inputs` to `b`, runs `f` and downloads its result.
fn run<B: Backend>(
    b: &B,
    inputs: &[&HostTensor],
    f: impl Fn(&B, &[B::Tensor]) -> Result<B::Tensor>,
) -> HostTensor {
    let ts: Vec<B::Tensor> = inputs.iter().map(|h| b.upload(h).unwrap()).collect();
    b.download(&f(b, &ts).unwrap()).unwrap()
}

/// Runs one op expression on the GPU and on the reference and compares them.
macro_rules! compare {
    ($what:expr, $g:expr, $inputs:expr, $rel:expr, |$b:ident, $t:ident| $op:expr) => {{
        let got = run($g, $inputs, |$b, $t| $op);
        let want = run(&Reference, $inputs, |$b, $t| $op);
        let rel: f64 = $rel;
        assert_close(&$what, &got, &want, abs_tol(&want, rel), rel)
    }};
}

fn pgcn_attention_matches_reference<B: Backend>(g: &B) {
    let mut r = rng(31);
    // (N, S, Ce, T, V). Ce*T across the tiled family's 32-row steps (52, 976, 35, 32, 31) and
    // its 2,048-product splits (2,048 one, 2,050 two), V across its 32-node limit (32 tiled,
    // 33 not).
    let cases = [
        (2, 3, 2, 26, 26),
        (3, 3, 16, 61, 26),
        (2, 2, 5, 7, 9),
        (1, 3, 1, 32, 26),
        (1, 2, 1, 31, 32),
        (1, 2, 3, 11, 33),
        (1, 2, 32, 64, 32),
        (2, 2, 41, 50, 20),
    ];
    for &(n, s, ce, t, v) in &cases {
        let proj = random(&mut r, &[n, 2 * s * ce, t, v], 2.0);
        let coef = random(&mut r, &[s], 3.0);
        let adj = random(&mut r, &[s, v, v], 0.5);
        compare!(
            format!("pgcn_attention n{n} s{s} ce{ce} t{t} v{v}"),
            g,
            &[&proj, &coef, &adj],
            REL,
            |b, t| b.pgcn_attention(&t[0], &t[1], &t[2])
        );
    }
}

fn graph_aggregate_matches_reference<B: Backend>(g: &B) {
    let mut r = rng(32);
    // V on both sides of the CPU's 16-lane registers and its 32-node limit; C*T rows past its
    // 256-row tasks and not a multiple of its 4-row blocks; every remainder of the GPU
    // kernel's rows per invocation (8 on the blocked family, 4 on the tiled), and a whole 24.
    let cases = [
        (1, 4, 6, 5, 2),
        (2, 3, 26, 26, 3),
        (3, 17, 13, 26, 3),
        (1, 5, 3, 7, 2),
        (1, 9, 31, 16, 2),
        (2, 4, 5, 17, 1),
        (1, 3, 7, 32, 3),
        (1, 2, 5, 33, 2),
    ];
    for &(n, c, t, v, s) in &cases {
        let x = random(&mut r, &[n, c, t, v], 1.0);
        let adj = random(&mut r, &[n, s, v, v], 1.0);
        compare!(
            format!("graph_aggregate n{n} c{c} t{t} v{v} s{s}"),
            g,
            &[&x, &adj],
            REL,
            |b, t| b.graph_aggregate(&t[0], &t[1])
        );
    }
}

fn ctr_relation_matches_reference<B: Backend>(g: &B) {
    let mut r = rng(33);
    for &(n, s, rel, v) in &[(2, 3, 8, 26), (3, 3, 2, 26), (1, 2, 5, 9)] {
        // Differences up to +-12 reach tanh's saturation on both sides.
        let proj = random(&mut r, &[n, 2 * s * rel, 1, v], 6.0);
        compare!(
            format!("ctr_relation n{n} s{s} r{rel} v{v}"),
            g,
            &[&proj],
            1e-6,
            |b, t| b.ctr_relation(&t[0], s)
        );
    }
}

fn ctr_aggregate_matches_reference<B: Backend>(g: &B) {
    let mut r = rng(34);
    // T not a multiple of the 4 frames an invocation (and the CPU's AVX-512 block) computes:
    // 23, 6, 1; V on both sides of the CPU's 16-lane registers and of its 32-node limit.
    let cases = [
        (2, 8, 23, 26, 3),
        (3, 19, 6, 26, 3),
        (2, 4, 1, 7, 2),
        (1, 3, 9, 16, 3),
        (1, 3, 5, 17, 1),
        (1, 2, 4, 32, 2),
        (1, 2, 3, 33, 3),
        (2, 2, 5, 1, 3),
        // The tiled family's 32-frame tiles: T one past two tiles, exactly one, under one.
        (1, 3, 65, 26, 3),
        (2, 2, 32, 26, 3),
        (1, 2, 31, 25, 2),
    ];
    for &(n, c, t, v, s) in &cases {
        let x3 = random(&mut r, &[n, s * c, t, v], 1.0);
        let adj = random(&mut r, &[n, s * c, 1, v * v], 0.5);
        let pa = random(&mut r, &[s, v, v], 0.5);
        let shift = random(&mut r, &[c], 0.5);
        let res = random(&mut r, &[n, c, t, v], 1.0);
        for (residual, act) in [(true, Activation::Relu), (false, Activation::None)] {
            compare!(
                format!("ctr_aggregate n{n} c{c} t{t} v{v} s{s} residual {residual} {act:?}"),
                g,
                &[&x3, &adj, &pa, &shift, &res],
                REL,
                |b, t| b.ctr_aggregate(&t[0], &t[1], &t[2], &t[3], residual.then_some(&t[4]), act)
            );
        }
    }
}

fn max_pool_temporal_matches_reference<B: Backend>(g: &B) {
    let mut r = rng(35);
    for &(n, c, t, v, stride) in &[(2, 5, 23, 26, 1), (3, 4, 23, 26, 2), (2, 3, 2, 1, 2)] {
        // Negative values everywhere near the padding: a zero-padded pool would win there.
        let x = HostTensor::from_fn([n, c, t, v], |_| r.random_range(-3.0f32..0.5));
        let scale = random(&mut r, &[c], 1.5);
        let shift = random(&mut r, &[c], 0.5);
        let p = MaxPool {
            kernel: 3,
            stride,
            padding: 1,
        };
        for affine in [false, true] {
            compare!(
                format!("max_pool n{n} c{c} t{t} v{v} stride {stride} affine {affine}"),
                g,
                &[&x, &scale, &shift],
                if affine { 1e-7 } else { 0.0 },
                |b, t| b.max_pool_temporal(&t[0], affine.then_some((&t[1], &t[2])), p)
            );
        }
    }
}

fn adaptive_avg_pool_matches_reference<B: Backend>(g: &B) {
    let mut r = rng(36);
    // Means over T, overlapping bins (23 -> 5, 26 -> 20), outputs larger than inputs (6 -> 13).
    for &(n, c, t, v, ot, ov) in &[
        (2, 5, 23, 26, 1, 26),
        (3, 4, 23, 26, 5, 20),
        (2, 3, 6, 3, 13, 1),
        (1, 2, 60, 26, 6, 26),
    ] {
        let x = random(&mut r, &[n, c, t, v], 2.0);
        compare!(
            format!("adaptive_avg_pool ({t}, {v}) -> ({ot}, {ov})"),
            g,
            &[&x],
            1e-6,
            |b, t| b.adaptive_avg_pool(&t[0], ot, ov)
        );
    }
}

fn narrow_and_concat_are_exact<B: Backend>(g: &B) {
    let mut r = rng(37);
    let a = random(&mut r, &[3, 7, 5, 26], 1.0);
    let b = random(&mut r, &[3, 2, 5, 26], 1.0);
    for (start, len) in [(0, 7), (2, 3), (6, 1)] {
        compare!(format!("narrow {start}+{len}"), g, &[&a], 0.0, |be, t| be
            .narrow_channels(&t[0], start, len));
    }
    // One sample: the wgpu executor narrows by a view where the window's offset is bindable
    // (a plane of 4 x 16 values is 256 bytes in f32, 128 in f16), by a copy where it is not
    // (planes of 5 x 3); views of views, and a view taken into a concatenation.
    let one = random(&mut r, &[1, 9, 4, 16], 1.0);
    let odd = random(&mut r, &[1, 9, 5, 3], 1.0);
    for x in [&one, &odd] {
        for (start, len) in [(0, 9), (1, 3), (4, 4), (8, 1)] {
            compare!(
                format!("narrow {start}+{len} of {:?}", x.shape()),
                g,
                &[x],
                0.0,
                |be, t| be.narrow_channels(&t[0], start, len)
            );
        }
        compare!(
            format!("narrow of a narrow of {:?}", x.shape()),
            g,
            &[x],
            0.0,
            |be, t| {
                let inner = be.narrow_channels(&t[0], 2, 6)?;
                let part = be.narrow_channels(&inner, 2, 3)?;
                be.concat_channels(&[&part, &inner, &part])
            }
        );
    }
    compare!("concat of narrowed", g, &[&a, &b], 0.0, |be, t| {
        let mid = be.narrow_channels(&t[0], 1, 4)?;
        be.concat_channels(&[&t[1], &mid, &t[0]])
    });
    // The GPU's concat binds 6 inputs a dispatch: 1, 6, 7 and 13 inputs (a window after the
    // first), of 1 to 5 channels, over (N, C, T, V) and (N, C, D, H, W).
    for (count, shape) in [
        (1, vec![2, 0, 3, 5]),
        (6, vec![3, 0, 4, 26]),
        (7, vec![1, 0, 2, 3, 5]),
        (13, vec![2, 0, 3, 7]),
    ] {
        let parts: Vec<HostTensor> = (0..count)
            .map(|i| {
                let mut s = shape.clone();
                s[1] = 1 + (i * 3) % 5;
                random(&mut r, &s, 1.0)
            })
            .collect();
        let refs: Vec<&HostTensor> = parts.iter().collect();
        compare!(format!("concat of {count}"), g, &refs, 0.0, |be, t| {
            be.concat_channels(&t.iter().collect::<Vec<_>>())
        });
        // The multi-scale block's tail: + residual, ReLU (fused on the GPU, composed on the
        // others); one rounding of a sum, so 1e-6.
        let mut total = shape.clone();
        total[1] = parts.iter().map(|p| p.shape()[1]).sum();
        let residual = random(&mut r, &total, 1.0);
        let mut with_residual = refs.clone();
        with_residual.push(&residual);
        for act in [Activation::Relu, Activation::None] {
            compare!(
                format!("concat of {count} + residual, {act:?}"),
                g,
                &with_residual,
                1e-6,
                |be, t| {
                    let (res, xs) = t.split_last().unwrap();
                    be.concat_residual(&xs.iter().collect::<Vec<_>>(), Some(res), act)
                }
            );
        }
        compare!(
            format!("concat of {count}, ReLU"),
            g,
            &refs,
            0.0,
            |be, t| { be.concat_residual(&t.iter().collect::<Vec<_>>(), None, Activation::Relu) }
        );
    }
    // A residual of another shape is named.
    let (x, res) = (g.upload(&a).unwrap(), g.upload(&b).unwrap());
    let e = g
        .concat_residual(&[&x, &x], Some(&res), Activation::Relu)
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("concat_residual:") && e.contains("residual"),
        "{e}"
    );
}

fn bad_shapes_are_refused_by_both_backends<B: Backend>(g: &B) {
    let proj = HostTensor::zeros([2, 12, 5, 26]);
    let adj = HostTensor::zeros([3, 25, 25]);
    let coef = HostTensor::zeros([3]);
    let msg_gpu = {
        let t: Vec<_> = [&proj, &coef, &adj]
            .iter()
            .map(|h| g.upload(h).unwrap())
            .collect();
        g.pgcn_attention(&t[0], &t[1], &t[2])
            .unwrap_err()
            .to_string()
    };
    let msg_cpu = Reference
        .pgcn_attention(&proj, &coef, &adj)
        .unwrap_err()
        .to_string();
    assert_eq!(msg_gpu, msg_cpu);
    assert!(
        msg_gpu.contains("adj of shape [3, 26, 26]") && msg_gpu.contains("[3, 25, 25]"),
        "{msg_gpu}"
    );
    let x = HostTensor::zeros([1, 4, 5, 26]);
    let e = Reference.narrow_channels(&x, 3, 2).unwrap_err().to_string();
    assert!(e.contains("C >= 3 + 2"), "{e}");
    let e = Reference
        .max_pool_temporal(
            &x,
            None,
            MaxPool {
                kernel: 3,
                stride: 1,
                padding: 2,
            },
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("padding 2 at most half the kernel"), "{e}");
}

fn resize_matches_reference<B: Backend>(g: &B) {
    let mut r = rng(38);
    // Up and down, output size 1 (align_corners takes index 0), V kept or collapsed.
    for &(n, c, t, v, ot, ov) in &[
        (2, 5, 6, 26, 23, 26),
        (3, 4, 23, 26, 6, 26),
        (2, 3, 12, 1, 90, 1),
        (1, 2, 7, 26, 1, 1),
        (2, 3, 5, 20, 5, 26),
    ] {
        let x = random(&mut r, &[n, c, t, v], 2.0);
        for mode in [Resize::Nearest, Resize::BilinearAlignCorners] {
            compare!(
                format!("resize {mode:?} ({t}, {v}) -> ({ot}, {ov})"),
                g,
                &[&x],
                if mode == Resize::Nearest { 0.0 } else { 1e-6 },
                |b, t| b.resize(&t[0], ot, ov, mode)
            );
        }
    }
}

fn node_conv_matches_reference<B: Backend>(g: &B) {
    let mut r = rng(39);
    // (N, Cin, T, V, Cout, K, padding, groups, stride): PGCN's (1 x 26), TFGCN's depthwise
    // (3 x 26); dense ones with taps reading padding at both ends, and a stride; grouped ones
    // with V below, at and past the CPU's 8-lane node sums; a dense one whose windows' frames
    // make one product large enough to be split over threads.
    for &(n, cin, t, v, cout, k, pad, groups, stride) in &[
        (2, 33, 6, 26, 9, 1, 0, 1, 1),
        (2, 17, 23, 26, 17, 3, 1, 17, 1),
        (3, 8, 5, 26, 14, 1, 0, 1, 1),
        (1, 6, 4, 7, 4, 3, 1, 2, 1),
        (2, 5, 11, 26, 6, 3, 1, 1, 1),
        (3, 4, 13, 7, 5, 5, 2, 1, 2),
        (2, 6, 9, 8, 4, 3, 1, 2, 2),
        (1, 4, 7, 16, 8, 3, 1, 4, 1),
        (5, 64, 12, 26, 14, 1, 0, 1, 1),
    ] {
        let x = random(&mut r, &[n, cin, t, v], 1.0);
        let w = random(&mut r, &[cout, cin / groups, k, v], 0.3);
        let b = random(&mut r, &[cout], 0.5);
        for (bias, act) in [(true, Activation::Relu), (false, Activation::None)] {
            let p = NodeConv {
                stride,
                padding: pad,
                groups,
                act,
            };
            compare!(
                format!(
                    "node_conv {cin}x{t}x{v} -> {cout}, K {k}, groups {groups}, stride \
                     {stride}, bias {bias}"
                ),
                g,
                &[&x, &w, &b],
                REL,
                |be, t| be.node_conv(&t[0], &t[1], bias.then_some(&t[2]), p)
            );
        }
    }
}

per_executor!(
    pgcn_attention_matches_reference,
    graph_aggregate_matches_reference,
    ctr_relation_matches_reference,
    ctr_aggregate_matches_reference,
    max_pool_temporal_matches_reference,
    adaptive_avg_pool_matches_reference,
    narrow_and_concat_are_exact,
    bad_shapes_are_refused_by_both_backends,
    resize_matches_reference,
    node_conv_matches_reference,
);
