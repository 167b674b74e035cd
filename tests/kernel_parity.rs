//! Every kernel against the CPU reference on the test adapter (lavapipe in CI): seeded random
//! inputs, shapes that are not multiples of the 4x4 blocks or 8x8 workgroups, N > 1, strides
//! and dilations > 1, outputs poisoned with NaN before the kernel runs.
//!
//! Tolerances: f32 carries 2^-24 ~ 6e-8 relative per rounding; a K-term dot product in f32
//! differs from the f64 reference by ~sqrt(K) roundings typically and K in the worst case.
//! The largest K here is 13*9 = 117, so 1e-5 relative (~150 roundings) is tight enough to
//! catch any indexing error (which shows as O(1) relative) and loose enough for the order of
//! summation. Elementwise kernels get 2 to 4 ulps.

mod common;

use common::{assert_close, random, rng};
#[cfg_attr(not(feature = "gpu"), allow(unused_imports))]
use mmgcn::backend::{Backend, BackendImpl, Reference};
use mmgcn::ops::Activation;
use mmgcn::ops::conv::{Pointwise, Temporal};
use mmgcn::ops::elementwise::Unary;
use mmgcn::ops::encoding::Sinusoidal;
use mmgcn::ops::normalization::{data_bn_affine, fold_batch_norm};
use mmgcn::ops::resize::Resize;
use mmgcn::{BatchNorm, HostTensor};
use mmgcn_reference as reference;
use rand::Rng;

const CONV_REL: f64 = 1e-5;

fn conv_abs_tol<E: mmgcn_reference::Element>(want: &HostTensor<E>) -> f64 {
    let max = want
        .data()
        .iter()
        .fold(0f64, |m, v| m.max(v.to_f64().abs()));
    CONV_REL * max.max(1.0)
}

fn random_bn(rng: &mut rand_chacha::ChaCha8Rng, c: usize) -> BatchNorm {
    BatchNorm {
        weight: (0..c).map(|_| rng.random_range(0.5..1.5)).collect(),
        bias: (0..c).map(|_| rng.random_range(-0.3..0.3)).collect(),
        running_mean: (0..c).map(|_| rng.random_range(-0.5..0.5)).collect(),
        running_var: (0..c).map(|_| rng.random_range(0.2..3.0)).collect(),
        eps: 1e-5,
    }
}

fn pointwise_conv_matches_reference<B: Backend>(g: &B) {
    let mut r = rng(11);
    // (N, Cin, T, V, Cout, t_stride): odd sizes; Cout and T*V not multiples of 4 or 32.
    for &(n, cin, t, v, cout, stride) in &[
        (2, 37, 19, 26, 45, 1),
        (3, 5, 23, 26, 7, 2),
        (1, 64, 30, 26, 66, 1),
        (2, 3, 9, 1, 13, 2),
        // The tiled family's tile choice: 32 x 32 up to 32 output channels, 64 x 64 past it.
        (1, 17, 5, 26, 32, 1),
        (1, 17, 5, 26, 33, 1),
        // Its vec4 variant (Cin and T*V multiples of 4, stride 1) at both tiles and with 4
        // columns; aligned channels with an odd plane or a stride take the scalar kernel.
        (1, 12, 10, 26, 20, 1),
        (2, 20, 2, 2, 33, 1),
        (2, 8, 7, 26, 40, 1),
        (2, 16, 6, 26, 70, 2),
        // The tiled GEMM's two-level sum: off up to 8 steps (128 channels at the 64 x 64
        // tile's steps of 16, 64 at the 32 x 32 tile's steps of 8), on past it, scalar and
        // vec4, and over several blocks.
        (1, 128, 3, 26, 33, 1),
        (1, 129, 3, 26, 33, 1),
        (2, 132, 2, 26, 40, 1),
        (1, 64, 2, 26, 24, 1),
        (1, 68, 2, 26, 24, 1),
        (1, 72, 3, 26, 20, 1),
        (1, 300, 2, 26, 20, 2),
    ] {
        let x = random(&mut r, &[n, cin, t, v], 1.0);
        let w = random(&mut r, &[cout, cin], (1.0 / cin as f32).sqrt());
        let b = random(&mut r, &[cout], 0.5);
        let res = random(&mut r, &[n, cout, t.div_ceil(stride), v], 1.0);
        for (bias, residual, act) in [
            (false, false, Activation::None),
            (true, false, Activation::Relu),
            (true, true, Activation::Relu),
            (false, true, Activation::None),
        ] {
            let p = Pointwise {
                t_stride: stride,
                act,
            };
            let (xg, wg) = (g.upload(&x).unwrap(), g.upload(&w).unwrap());
            let bg = bias.then(|| g.upload(&b).unwrap());
            let rg = residual.then(|| g.upload(&res).unwrap());
            let got = g
                .download(
                    &g.pointwise_conv(&xg, &wg, bg.as_ref(), rg.as_ref(), p)
                        .unwrap(),
                )
                .unwrap();
            let want = Reference
                .pointwise_conv(
                    &x.cast(),
                    &w.cast(),
                    bias.then_some(&b.cast()),
                    residual.then_some(&res.cast()),
                    p,
                )
                .map(|t| t.cast::<f32>())
                .unwrap();
            let what = format!(
                "pointwise {n}x{cin}x{t}x{v} -> {cout}, stride {stride}, bias {bias}, residual {residual}, {act:?}"
            );
            assert_close(&what, &got, &want, conv_abs_tol(&want), CONV_REL);
        }
    }
}

fn temporal_conv_matches_reference<B: Backend>(g: &B) {
    let mut r = rng(12);
    // (N, Cin, T, V, Cout, K, stride, dilation, padding, groups)
    let cases = [
        (2, 13, 23, 26, 22, 9, 2, 1, 4, 1), // the encoders' 9x1, strided, odd T
        (2, 12, 21, 26, 12, 5, 1, 3, 6, 1), // a dilated 5x1 branch
        (2, 10, 17, 1, 10, 3, 1, 1, 1, 10), // depthwise 3x1
        (3, 6, 11, 5, 9, 3, 2, 2, 2, 3),    // groups of 3 outputs: blocks straddle groups
        (1, 8, 8, 26, 16, 3, 1, 1, 0, 2),   // no padding, groups of 8 (the shared path)
        (2, 64, 19, 26, 64, 3, 1, 2, 2, 2), // groups of 32: 16 x 16 blocks inside one group
        (1, 7, 40, 26, 35, 9, 2, 1, 4, 1),  // blocked path, Cout and T*V not multiples of 16
        (2, 9, 31, 7, 11, 4, 3, 2, 5, 1),   // stride 3, dilated: taps over 3 phases
        (1, 5, 20, 3, 6, 2, 4, 1, 1, 1),    // stride above the taps' reach: unused phases
        (1, 20, 30, 26, 70, 9, 1, 1, 4, 1), // past one 64-row GPU tile, depth 180 = 11.25 steps
    ];
    for &(n, cin, t, v, cout, k, stride, dilation, padding, groups) in &cases {
        let x = random(&mut r, &[n, cin, t, v], 1.0);
        let w = random(
            &mut r,
            &[cout, cin / groups, k],
            (1.0 / (cin / groups * k) as f32).sqrt(),
        );
        let b = random(&mut r, &[cout], 0.5);
        let p = Temporal {
            stride,
            dilation,
            padding,
            groups,
            act: Activation::Relu,
        };
        let want = Reference
            .temporal_conv(&x.cast(), &w.cast(), Some(&b.cast()), None, p)
            .map(|t| t.cast::<f32>())
            .unwrap();
        let res = random(&mut r, want.shape(), 1.0);
        let want_res = Reference
            .temporal_conv(&x.cast(), &w.cast(), Some(&b.cast()), Some(&res.cast()), p)
            .map(|t| t.cast::<f32>())
            .unwrap();
        let (xg, wg, bg, rg) = (
            g.upload(&x).unwrap(),
            g.upload(&w).unwrap(),
            g.upload(&b).unwrap(),
            g.upload(&res).unwrap(),
        );
        let got = g
            .download(&g.temporal_conv(&xg, &wg, Some(&bg), None, p).unwrap())
            .unwrap();
        let got_res = g
            .download(&g.temporal_conv(&xg, &wg, Some(&bg), Some(&rg), p).unwrap())
            .unwrap();
        let what = format!(
            "temporal {n}x{cin}x{t}x{v} -> {cout}, k {k} s {stride} d {dilation} p {padding} g {groups}"
        );
        assert_close(&what, &got, &want, conv_abs_tol(&want), CONV_REL);
        assert_close(
            &format!("{what} + residual"),
            &got_res,
            &want_res,
            conv_abs_tol(&want_res),
            CONV_REL,
        );
    }
}

fn folded_batch_norm_on_gpu_matches_conv_then_batch_norm<B: Backend>(g: &B) {
    let mut r = rng(13);
    let (n, cin, t, v, cout) = (2, 11, 15, 26, 19);
    let x = random(&mut r, &[n, cin, t, v], 1.0);
    let w = random(&mut r, &[cout, cin, 9], 0.1);
    let b = random(&mut r, &[cout], 0.1);
    let bn = random_bn(&mut r, cout);
    let p = reference::Conv2dParams {
        stride: (2, 1),
        padding: (4, 0),
        ..Default::default()
    };
    let w4 = w.clone().reshape([cout, cin, 9, 1]).unwrap();
    let conv = reference::conv2d(&x.cast(), &w4.cast(), Some(&b.cast()), p);
    let want = reference::batch_norm(&conv, &bn);
    let (wf, bf) = fold_batch_norm(&w.cast(), Some(&b.cast()), &bn).unwrap();
    let tp = Temporal {
        stride: 2,
        padding: 4,
        ..Default::default()
    };
    let got = g
        .download(
            &g.temporal_conv(
                &g.upload(&x).unwrap(),
                &g.upload(&wf).unwrap(),
                Some(&g.upload(&bf).unwrap()),
                None,
                tp,
            )
            .unwrap(),
        )
        .unwrap();
    assert_close(
        "conv 9x1 with folded BN",
        &got,
        &want,
        conv_abs_tol(&want),
        CONV_REL,
    );
}

fn channel_affine_and_data_bn_match_reference<B: Backend>(g: &B) {
    let mut r = rng(14);
    // Motion in millimetres, as the fixtures store it: data_bn brings it to unit scale.
    let (n, t, v) = (2, 37, 26);
    let motion = HostTensor::from_fn([n, 3, t, v, 1], |_| r.random_range(-900.0..900.0));
    let bn = BatchNorm {
        weight: (0..78).map(|_| r.random_range(0.5..1.5)).collect(),
        bias: (0..78).map(|_| r.random_range(-0.1..0.1)).collect(),
        running_mean: (0..78).map(|_| r.random_range(-200.0..200.0)).collect(),
        running_var: (0..78).map(|_| r.random_range(100.0..6e4)).collect(),
        eps: 1e-5,
    };
    let want = reference::data_batch_norm(&motion.cast(), &bn);
    let [centre, scale, shift] = data_bn_affine(&bn, 3, v).unwrap();
    let x = motion.clone().reshape([n, 3, t, v]).unwrap();
    let affine = |x: &HostTensor, params: [&HostTensor<f64>; 3], act| {
        let [m, s, b] = params.map(|p| g.upload_f32(p).unwrap());
        let y = g.channel_affine(&g.upload_f32(x).unwrap(), &m, &s, &b, act);
        g.download(&y.unwrap()).unwrap()
    };
    let got = affine(&x, [&centre, &scale, &shift], Activation::None);
    // The centre first, then one fma with the f32-rounded scale and shift: outputs reach ~40,
    // where an f32 ulp is 3.8e-6; 1e-5 allows the roundings of the difference, the scale and
    // the fma (about 3 ulps of the output, not of the millimetres it came from).
    assert_close(
        "data_bn as a (C, V) centred affine",
        &got,
        &want,
        1e-5,
        1e-6,
    );

    // Coordinates far from zero near their mean (pixels near 320): the centred form keeps
    // the cancellation exact, where x * scale + (shift - mean * scale) rounds 5.3 before it
    // cancels to ~0.1 (3e-7 of error, 2e-6 relative). Held to 2e-7 relative: 10x tighter.
    // The means are f32 values, as a checkpoint stores them.
    let (t, v) = (41, 20);
    let bn = BatchNorm {
        weight: vec![1.0; 2 * v],
        bias: vec![0.0; 2 * v],
        running_mean: (0..2 * v)
            .map(|_| r.random_range(300.0f32..340.0) as f64)
            .collect(),
        running_var: vec![3600.0; 2 * v],
        eps: 1e-5,
    };
    let pixels = HostTensor::from_fn([1, 2, t, v, 1], |i| {
        bn.running_mean[(i % v) * 2 + i / (t * v)] as f32 + r.random_range(-8.0f32..8.0)
    });
    let want = reference::data_batch_norm(&pixels.cast(), &bn);
    let [centre, scale, shift] = data_bn_affine(&bn, 2, v).unwrap();
    let x = pixels.reshape([1, 2, t, v]).unwrap();
    let got = affine(&x, [&centre, &scale, &shift], Activation::None);
    assert_close("data_bn of pixels near their mean", &got, &want, 1e-7, 2e-7);

    let x = random(&mut r, &[3, 7, 5, 9], 2.0);
    let [m, s, b] = [0.5f32, 1.5, 1.0].map(|scale| random(&mut r, &[7], scale).cast::<f64>());
    let want = Reference
        .channel_affine(&x.cast(), &m, &s, &b, Activation::Relu)
        .unwrap();
    let got = affine(&x, [&m, &s, &b], Activation::Relu);
    assert_close("per-channel affine + relu", &got, &want, 1e-6, 1e-6);
}

fn sinusoidal_encoding_matches_reference<B: Backend>(g: &B) {
    let mut r = rng(15);
    // data_bn output scale (|x| up to ~4): arguments up to 400 rad at beta = 100.
    for (shape, p) in [
        ([2usize, 3, 29, 26], Sinusoidal::default()),
        (
            [1, 3, 7, 5],
            Sinusoidal {
                out_dim: 90,
                alpha: 1000.0,
                beta: 100.0,
            },
        ),
        (
            [2, 2, 5, 3],
            Sinusoidal {
                out_dim: 12,
                alpha: 10.0,
                beta: 3.0,
            },
        ),
    ] {
        let x = random(&mut r, &shape, 4.0);
        let scales = p.scales(shape[1]);
        let want = Reference
            .sinusoidal_encoding(&x.cast(), &scales.cast(), p)
            .map(|t| t.cast::<f32>())
            .unwrap();
        // Both f32 whatever the executor stores, as the models upload them: the argument
        // x * scale needs f32 (in f16 one ulp of 400 rad is 0.25 rad).
        let (xs, ss) = (g.upload_f32(&x).unwrap(), g.upload_f32(&scales).unwrap());
        let got = g
            .download(&g.sinusoidal_encoding(&xs, &ss, p).unwrap())
            .unwrap();
        // With the compensated argument the error is sin / cos's own: a few 1e-7. A plain
        // f32 product would show ~4e-5 here (400 rad * 1e-7).
        assert_close(
            &format!("sinusoidal {shape:?} out_dim {}", p.out_dim),
            &got,
            &want,
            2e-6,
            2e-6,
        );
    }
}

fn unary_add_and_concat_match_reference<B: Backend>(g: &B) {
    let mut r = rng(16);
    let mut x = random(&mut r, &[3, 5, 7, 11], 30.0);
    // Include tiny values (tanh's polynomial branch) and exact zeros.
    for (i, v) in x.data_mut().iter_mut().enumerate().take(200) {
        *v = if i % 7 == 0 { 0.0 } else { *v * 1e-3 };
    }
    let xg = g.upload(&x).unwrap();
    for op in [Unary::Relu, Unary::Sigmoid, Unary::Tanh] {
        let got = g.download(&g.unary(&xg, op).unwrap()).unwrap();
        let want = Reference
            .unary(&x.cast(), op)
            .map(|t| t.cast::<f32>())
            .unwrap();
        let e = assert_close(&format!("{op:?}"), &got, &want, 4e-7, 4e-7);
        assert_eq!(e.non_finite, 0);
    }
    let y = random(&mut r, &[3, 5, 7, 11], 30.0);
    let got = g
        .download(
            &g.add(&xg, &g.upload(&y).unwrap(), Activation::Relu)
                .unwrap(),
        )
        .unwrap();
    assert_close(
        "add + relu",
        &got,
        &Reference
            .add(&x.cast(), &y.cast(), Activation::Relu)
            .map(|t| t.cast::<f32>())
            .unwrap(),
        4e-6,
        1e-7,
    );

    let parts = [
        random(&mut r, &[2, 3, 5, 26], 1.0),
        random(&mut r, &[2, 1, 5, 26], 1.0),
        random(&mut r, &[2, 6, 5, 26], 1.0),
    ];
    let gparts: Vec<_> = parts.iter().map(|p| g.upload(p).unwrap()).collect();
    let got = g
        .download(
            &g.concat_channels(&gparts.iter().collect::<Vec<_>>())
                .unwrap(),
        )
        .unwrap();
    let wide: Vec<HostTensor<f64>> = parts.iter().map(HostTensor::cast).collect();
    let want = Reference
        .concat_channels(&wide.iter().collect::<Vec<_>>())
        .unwrap();
    assert_eq!(got.shape(), &[2, 10, 5, 26]);
    assert_close("concat", &got, &want, 0.0, 0.0);
}

/// f32 <-> storage precision, both ways, on odd and even lengths (an odd one ends in half a
/// word of f16). The values are ones every storage precision holds, so each way is exact.
fn precision_conversions_round_trip_exactly<B: Backend>(g: &B) {
    let mut r = rng(77);
    for shape in [vec![1usize, 3, 5, 7], vec![2, 4, 6, 1], vec![1]] {
        let x = common::stored(random(&mut r, &shape, 3.0));
        let stored = g.to_storage(&g.upload_f32(&x).unwrap()).unwrap();
        assert_eq!(
            g.download(&stored).unwrap().data(),
            x.data(),
            "{shape:?} to storage"
        );
        let wide = g.to_f32(&g.upload(&x).unwrap()).unwrap();
        assert_eq!(
            g.download(&wide).unwrap().data(),
            x.data(),
            "{shape:?} to f32"
        );
        // And an op takes the converted tensors as its own.
        let sum = g.add(&stored, &g.to_storage(&wide).unwrap(), Activation::None);
        let want = common::stored(reference::add(&x.cast(), &x.cast()).cast());
        assert_eq!(
            g.download(&sum.unwrap()).unwrap().data(),
            want.data(),
            "{shape:?} x + x"
        );
    }
}

/// The blocked family's own conv kernels (register-blocked pointwise and K x 1) storing f16: the
/// `gpu_f16` arm runs the tiled family's, and every other kernel is shared by both.
#[test]
#[cfg(feature = "gpu")]
fn blocked_family_convs_in_f16_match_reference() {
    if let Some(b) = common::gpu_blocked_f16() {
        pointwise_conv_matches_reference(&b);
        temporal_conv_matches_reference(&b);
    }
}

#[test]
#[cfg(feature = "gpu")]
fn elementwise_grid_spans_two_dimensions() {
    // 17M elements need more than 65535 workgroups of 256: the 2D grid must cover them all.
    let Some(g) = common::gpu() else { return };
    let len = 65535 * 256 + 4099;
    let a = HostTensor::from_fn([len], |i| (i % 1013) as f32 - 500.0);
    let b = HostTensor::from_fn([len], |i| (i % 17) as f32);
    let got = g
        .download(
            &g.add(
                &g.upload(&a).unwrap(),
                &g.upload(&b).unwrap(),
                Activation::None,
            )
            .unwrap(),
        )
        .unwrap();
    let want = reference::add(&a.cast(), &b.cast());
    assert_close("add over a 2D grid", &got, &want, 0.0, 0.0);
}

/// PyTorch's nearest resize takes its source index through an f32 scale (`nearest_idx`), which
/// on some sizes is not `floor(dst * in / out)`. The sources below are PyTorch 2.16's
/// `F.interpolate(x, (out, 1))` on x = 0, 1, ..., in - 1 (float32), e.g. 2 -> 82 takes 0 at
/// output 41 where the exact quotient is 1 (PGCN's pyramid pooling meets these at T = 82).
fn nearest_resize_takes_pytorchs_sources<B: Backend>(g: &B) {
    for (input, output, dst, source) in [
        (2, 82, 41, 0),
        (2, 94, 47, 0),
        (6, 74, 37, 2),
        (3, 123, 82, 1),
        (6, 123, 41, 1),
        (3, 5, 3, 1),
    ] {
        let x = HostTensor::from_fn([1, 1, input, 2], |i| (i / 2) as f32);
        let y = g.resize(&g.upload(&x).unwrap(), output, 2, Resize::Nearest);
        let y = g.download(&y.unwrap()).unwrap();
        assert_eq!(
            y.data()[dst * 2],
            source as f32,
            "nearest {input} -> {output}, output {dst}"
        );
        // Every other output: the source PyTorch takes is never more than one frame off the
        // exact quotient, and equal to it away from these points.
        for d in 0..output {
            let exact = (d * input / output) as f32;
            assert!(
                (y.data()[d * 2] - exact).abs() <= 1.0 && y.data()[d * 2 + 1] == y.data()[d * 2]
            );
        }
    }
}

per_executor!(
    coop;
    pointwise_conv_matches_reference,
    nearest_resize_takes_pytorchs_sources,
    temporal_conv_matches_reference,
    folded_batch_norm_on_gpu_matches_conv_then_batch_norm,
    channel_affine_and_data_bn_match_reference,
    sinusoidal_encoding_matches_reference,
    unary_add_and_concat_match_reference,
    precision_conversions_round_trip_exactly,
);
