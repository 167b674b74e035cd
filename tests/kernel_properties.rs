//! Property tests: the conv, graph and resampling ops on random shapes, strides, dilations,
//! groups and batch sizes, on every executor, against the f64 reference. The ranges cross the
//! thresholds the executors have: the GPU kernels' 16-wide blocks and 64/256-invocation
//! workgroups (channels and T*V on both sides of 16, 32, 64), the CPU executor's threading
//! threshold (2^18 multiply-adds), its column splits (multiples of 16) and its windows-to-threads
//! path (N from 1 to 4), stride phases (stride 1 to 3, dilation 1 to 3), and conv3d's strided
//! rows. A failure shrinks to a minimal shape, printed with the seed that reproduces it.
//!
//! Cases per property: `MMGCN_PROPTEST_CASES` (default 16, what CI runs; a nightly-style run
//! sets hundreds).

mod common;

use mmgcn::HostTensor;
use mmgcn::backend::{Backend, Reference};
use mmgcn::ops::Activation;
use mmgcn::ops::conv::{Pointwise, Temporal};
use mmgcn::ops::resize::Resize;
use mmgcn::ops::volume::Conv3d;
use mmgcn_reference::ErrorStats;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestRunner};

fn runner() -> TestRunner {
    let cases = std::env::var("MMGCN_PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(16);
    TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    })
}

/// f32 against f64 on reductions of a few hundred terms: 1e-5 relative to the output's scale
/// (the f16 bound on the f16 executor: `common::F16_REL`), the scale at least 1. The inputs
/// make every partial sum O(1), and f32 rounds those partial sums, not the result: an output
/// that cancels to near zero (a few ReLU survivors of an 882-term sum at 0.04, say) carries
/// the same absolute error as one of 1. So the L2 relative error is taken against a norm of
/// at least an all-ones output's, as the max-abs error is against a scale of at least 1.
fn close(what: &str, got: &HostTensor, want: &HostTensor) -> Result<(), TestCaseError> {
    prop_assert_eq!(got.shape(), want.shape(), "{}: shape", what);
    let e = ErrorStats::between(got.data(), want.data());
    let scale = want.data().iter().fold(1f32, |m, v| m.max(v.abs())) as f64;
    let norm = want
        .data()
        .iter()
        .map(|&v| (v as f64).powi(2))
        .sum::<f64>()
        .sqrt();
    let rel = e.rel * norm / norm.max((want.numel() as f64).sqrt());
    let bound = common::rel_bound(1e-5);
    prop_assert!(
        e.non_finite == 0 && e.max_abs <= bound * scale && rel <= bound,
        "{}: {} (L2 relative to a norm of at least sqrt(n): {:.3e})",
        what,
        e,
        rel
    );
    Ok(())
}

fn seeded(seed: u64, shape: &[usize], scale: f32) -> HostTensor {
    common::random(&mut common::rng(seed), shape, scale)
}

/// Runs `op` on the executor with every input uploaded, and downloads the result.
fn on<B: Backend>(
    b: &B,
    inputs: &[&HostTensor],
    op: impl Fn(&B, &[B::Tensor]) -> mmgcn::Result<B::Tensor>,
) -> HostTensor {
    let up: Vec<_> = inputs.iter().map(|t| b.upload(t).unwrap()).collect();
    b.download(&op(b, &up).unwrap()).unwrap()
}

fn temporal_conv_property<B: Backend>(b: &B) {
    let shapes = (
        1usize..=4,
        1usize..=5,
        1usize..=40,
        prop::sample::select(vec![1usize, 3, 26]),
    );
    let conv = (
        1usize..=9,
        1usize..=3,
        1usize..=3,
        0usize..=4,
        1usize..=4,
        any::<u64>(),
    );
    runner()
        .run(
            &(shapes, conv),
            |((n, cin_g, t, v), (k, stride, dil, pad, groups, seed))| {
                let (cin, cout) = (cin_g * groups, groups * (1 + seed as usize % 37));
                let p = Temporal {
                    stride,
                    dilation: dil,
                    padding: pad,
                    groups,
                    act: Activation::Relu,
                };
                let x = seeded(seed, &[n, cin, t, v], 1.0);
                let w = seeded(
                    seed ^ 1,
                    &[cout, cin_g, k],
                    (1.0 / (cin_g * k) as f32).sqrt(),
                );
                let bias = seeded(seed ^ 2, &[cout], 0.5);
                let Ok(want) = Reference
                    .temporal_conv(&x.cast(), &w.cast(), Some(&bias.cast()), None, p)
                    .map(|t| t.cast::<f32>())
                else {
                    // Shapes the ops refuse (taps longer than the padded window) are refused
                    // alike: `errors_and_pool` tests that; here only valid ones are compared.
                    return Ok(());
                };
                let res = seeded(seed ^ 3, want.shape(), 1.0);
                let want_res = Reference
                    .temporal_conv(
                        &x.cast(),
                        &w.cast(),
                        Some(&bias.cast()),
                        Some(&res.cast()),
                        p,
                    )
                    .map(|t| t.cast::<f32>())
                    .unwrap();
                let got = on(b, &[&x, &w, &bias], |b, t| {
                    b.temporal_conv(&t[0], &t[1], Some(&t[2]), None, p)
                });
                let got_res = on(b, &[&x, &w, &bias, &res], |b, t| {
                    b.temporal_conv(&t[0], &t[1], Some(&t[2]), Some(&t[3]), p)
                });
                let what = format!("temporal {n}x{cin}x{t}x{v} -> {cout} {p:?}, seed {seed}");
                close(&what, &got, &want)?;
                close(&format!("{what} + residual"), &got_res, &want_res)
            },
        )
        .unwrap();
}

fn pointwise_conv_property<B: Backend>(b: &B) {
    let shapes = (
        1usize..=4,
        1usize..=70,
        1usize..=70,
        1usize..=40,
        prop::sample::select(vec![1usize, 3, 26]),
    );
    runner()
        .run(
            &(shapes, 1usize..=3, any::<u64>()),
            |((n, cin, cout, t, v), t_stride, seed)| {
                let p = Pointwise {
                    t_stride,
                    act: Activation::Relu,
                };
                let x = seeded(seed, &[n, cin, t, v], 1.0);
                let w = seeded(seed ^ 1, &[cout, cin], (1.0 / cin as f32).sqrt());
                let bias = seeded(seed ^ 2, &[cout], 0.5);
                let want = Reference
                    .pointwise_conv(&x.cast(), &w.cast(), Some(&bias.cast()), None, p)
                    .map(|t| t.cast::<f32>())
                    .unwrap();
                let got = on(b, &[&x, &w, &bias], |b, t| {
                    b.pointwise_conv(&t[0], &t[1], Some(&t[2]), None, p)
                });
                close(
                    &format!("pointwise {n}x{cin}x{t}x{v} -> {cout} {p:?}, seed {seed}"),
                    &got,
                    &want,
                )
            },
        )
        .unwrap();
}

/// x, w, bias and the residual when there is one.
fn inputs_with<'a>(
    x: &'a HostTensor,
    w: &'a HostTensor,
    bias: &'a HostTensor,
    res: Option<&'a HostTensor>,
) -> Vec<&'a HostTensor> {
    let mut inputs = vec![x, w, bias];
    inputs.extend(res);
    inputs
}

/// Convs with a deep reduction (Cin x K from 200 to 1,200): the CPU executor's AVX-512 GEMM
/// sums depth in blocks of 256 (the first block stores bias + residual, the last applies the
/// ReLU), its tiles are 8 output channels x 48 positions, and its column blocks 384 wide, so
/// depth, channels and T * V fall on both sides of each; K > 1 reads the taps in place.
fn deep_conv_property<B: Backend>(b: &B) {
    let shapes = (
        1usize..=2,
        200usize..=600,
        1usize..=40,
        1usize..=24,
        prop::sample::select(vec![1usize, 26]),
    );
    let conv = (
        prop::sample::select(vec![1usize, 2, 3]),
        1usize..=2,
        1usize..=2,
        any::<bool>(),
        any::<bool>(),
        any::<u64>(),
    );
    runner()
        .run(
            &(shapes, conv),
            |((n, cin, cout, t, v), (k, stride, groups, residual, relu, seed))| {
                let (cin_g, cout) = (cin / groups, cout * groups);
                let cin = cin_g * groups;
                let p = Temporal {
                    stride,
                    dilation: 1,
                    padding: k / 2,
                    groups,
                    act: if relu { Activation::Relu } else { Activation::None },
                };
                let x = seeded(seed, &[n, cin, t, v], 1.0);
                let w = seeded(seed ^ 1, &[cout, cin_g, k], (1.0 / (cin_g * k) as f32).sqrt());
                let bias = seeded(seed ^ 2, &[cout], 0.5);
                let to = Reference.temporal_conv(&x.cast(), &w.cast(), Some(&bias.cast()), None, p).map(|t| t.cast::<f32>())
                    .unwrap()
                    .shape()
                    .to_vec();
                let res = residual.then(|| seeded(seed ^ 3, &to, 1.0));
                let want = Reference.temporal_conv(&x.cast(), &w.cast(), Some(&bias.cast()), res.as_ref().map(|r| r.cast()).as_ref(), p).map(|t| t.cast::<f32>())
                    .unwrap();
                let got = on(b, &inputs_with(&x, &w, &bias, res.as_ref()), |b, u| {
                    b.temporal_conv(&u[0], &u[1], Some(&u[2]), u.get(3), p)
                });
                let what = format!(
                    "deep temporal {n}x{cin}x{t}x{v} -> {cout} {p:?}, residual {residual}, seed {seed}"
                );
                close(&what, &got, &want)?;
                if k == 1 && groups == 1 {
                    // The same product as a 1x1 conv (rows read packed, not in place).
                    let p = Pointwise {
                        t_stride: stride,
                        act: p.act,
                    };
                    let w = w.clone().reshape(vec![cout, cin]).unwrap();
                    let want = Reference.pointwise_conv(&x.cast(), &w.cast(), Some(&bias.cast()), res.as_ref().map(|r| r.cast()).as_ref(), p).map(|t| t.cast::<f32>())
                        .unwrap();
                    let got = on(b, &inputs_with(&x, &w, &bias, res.as_ref()), |b, u| {
                        b.pointwise_conv(&u[0], &u[1], Some(&u[2]), u.get(3), p)
                    });
                    close(&format!("deep pointwise {what}"), &got, &want)?;
                }
                Ok(())
            },
        )
        .unwrap();
}

fn conv3d_property<B: Backend>(b: &B) {
    let shapes = (
        1usize..=2,
        1usize..=6,
        1usize..=3,
        1usize..=20,
        1usize..=40,
        1usize..=70,
    );
    // Output widths cross the direct kernel's 12-position tiles, Cout its 32-channel blocks;
    // unpadded convs read the input rows in place.
    let conv = (
        prop::sample::select(vec![1usize, 3]),
        prop::sample::select(vec![1usize, 3, 7]),
        (1usize..=2, 1usize..=3),
        any::<bool>(),
        any::<u64>(),
    );
    runner()
        .run(&(shapes, conv), |((n, cin, d, h, w, cout), (kd, khw, (sd, s), padded, seed))| {
            let pad = |k: usize| if padded { k / 2 } else { 0 };
            if d + 2 * pad(kd) < kd || h + 2 * pad(khw) < khw || w + 2 * pad(khw) < khw {
                return Ok(());
            }
            let p = Conv3d {
                stride: [sd, s, s],
                padding: [pad(kd), pad(khw), pad(khw)],
                act: Activation::Relu,
            };
            let x = seeded(seed, &[n, cin, d, h, w], 1.0);
            let wt = seeded(seed ^ 1, &[cout, cin, kd, khw, khw], (1.0 / (cin * kd * khw * khw) as f32).sqrt());
            let bias = seeded(seed ^ 2, &[cout], 0.5);
            let want = Reference.conv3d(&x.cast(), &wt.cast(), Some(&bias.cast()), p).map(|t| t.cast::<f32>()).unwrap();
            let got = on(b, &[&x, &wt, &bias], |b, t| b.conv3d(&t[0], &t[1], Some(&t[2]), p));
            close(&format!("conv3d {n}x{cin}x{d}x{h}x{w} -> {cout} k {kd}x{khw}x{khw} {p:?}, seed {seed}"), &got, &want)
        })
        .unwrap();
}

fn graph_aggregate_property<B: Backend>(b: &B) {
    let shapes = (
        1usize..=4,
        1usize..=3,
        1usize..=40,
        1usize..=40,
        prop::sample::select(vec![1usize, 5, 26]),
    );
    runner()
        .run(&(shapes, any::<u64>()), |((n, s, c, t, v), seed)| {
            let x = seeded(seed, &[n, c, t, v], 1.0);
            let adj = seeded(seed ^ 1, &[n, s, v, v], 0.3);
            let want = Reference
                .graph_aggregate(&x.cast(), &adj.cast())
                .map(|t| t.cast::<f32>())
                .unwrap();
            let got = on(b, &[&x, &adj], |b, t| b.graph_aggregate(&t[0], &t[1]));
            close(
                &format!("graph_aggregate {n}x{c}x{t}x{v}, {s} subsets, seed {seed}"),
                &got,
                &want,
            )
        })
        .unwrap();
}

fn resampling_property<B: Backend>(b: &B) {
    let shapes = (
        1usize..=3,
        1usize..=20,
        1usize..=40,
        1usize..=26,
        1usize..=50,
        1usize..=26,
    );
    runner()
        .run(&(shapes, any::<u64>()), |((n, c, t, v, to, vo), seed)| {
            let x = seeded(seed, &[n, c, t, v], 1.0);
            let what = format!("{n}x{c}x{t}x{v} -> {to}x{vo}, seed {seed}");
            for mode in [Resize::Nearest, Resize::BilinearAlignCorners] {
                let want = Reference
                    .resize(&x.cast(), to, vo, mode)
                    .map(|t| t.cast::<f32>())
                    .unwrap();
                let got = on(b, &[&x], |b, t| b.resize(&t[0], to, vo, mode));
                close(&format!("resize {mode:?} {what}"), &got, &want)?;
            }
            let want = Reference
                .adaptive_avg_pool(&x.cast(), to.min(t), vo.min(v))
                .map(|t| t.cast::<f32>())
                .unwrap();
            let got = on(b, &[&x], |b, u| {
                b.adaptive_avg_pool(&u[0], to.min(t), vo.min(v))
            });
            close(&format!("adaptive_avg_pool {what}"), &got, &want)
        })
        .unwrap();
}

per_executor!(
    temporal_conv_property,
    pointwise_conv_property,
    deep_conv_property,
    conv3d_property,
    graph_aggregate_property,
    resampling_property,
);
