//! The image encoder's kernels (conv3d, max_pool3d) and the LayerNorm against the CPU
//! reference on the test adapter: seeded random inputs, odd shapes, N > 1, outputs poisoned.
//!
//! Tolerances: conv3d sums Cin*KD*KH*KW products (at most 40*147 = 5,880 here) with weights
//! scaled by 1/sqrt(fan in), so 1e-5 of the output's range holds (~sqrt(5,880) roundings of
//! 6e-8) and any indexing error is O(1). Max pooling moves values: exact. LayerNorm reduces
//! up to 3,300 values twice; 1e-5 relative.

mod common;

use common::{assert_close, random, rng};
use mmgcn::HostTensor;
use mmgcn::backend::{Backend, Reference, Window3d};
use mmgcn::ops::Activation;
use mmgcn::ops::volume::Conv3d;

fn abs_tol(want: &HostTensor, rel: f64) -> f64 {
    let max = want.data().iter().fold(0f32, |m, v| m.max(v.abs())) as f64;
    rel * max.max(1.0)
}

fn conv3d_matches_reference<B: Backend>(g: &B) {
    let mut r = rng(51);
    // (N, Cin, D, H, W, Cout, kernel, stride, padding): the encoder's four kernels at odd sizes.
    let cases = [
        (2, 3, 3, 17, 23, 10, [3, 7, 7], [1, 3, 3], [1, 3, 3]),
        (1, 6, 2, 5, 6, 20, [3, 3, 3], [1, 1, 1], [1, 1, 1]),
        (1, 4, 3, 9, 8, 17, [5, 5, 5], [1, 1, 1], [2, 2, 2]),
        (2, 5, 2, 7, 5, 33, [1, 1, 1], [1, 1, 1], [0, 0, 0]),
        // Frames large enough that most invocations take the kernel's unmasked path.
        (1, 5, 3, 40, 40, 12, [3, 3, 3], [1, 1, 1], [1, 1, 1]),
        (1, 3, 2, 100, 130, 10, [3, 7, 7], [1, 3, 3], [1, 3, 3]),
        // Frames narrower than the kernel: most taps of a row fall in the padding.
        (2, 2, 3, 4, 2, 5, [3, 7, 7], [1, 3, 3], [1, 3, 3]),
        // Stride 2 along odd widths, no padding: rows split into phases of unequal length.
        (1, 4, 2, 9, 11, 6, [1, 3, 3], [1, 2, 2], [0, 0, 0]),
        // The encoder's conv3 shape in miniature: 40 input channels of 3x7x7 taps are seven
        // blocks of the CPU direct kernel's input channels (6 fill its 128 KiB of weights),
        // 65 outputs three 32-channel blocks, 25 output positions a row three 12-wide tiles.
        (1, 40, 3, 9, 75, 65, [3, 7, 7], [1, 3, 3], [1, 3, 3]),
        // Stride 2 in depth, and a depth of one frame with 3-deep taps.
        (2, 3, 5, 6, 7, 9, [3, 3, 3], [2, 1, 1], [1, 1, 1]),
        (1, 3, 1, 6, 7, 9, [3, 3, 3], [1, 2, 1], [1, 1, 1]),
        // Padding wider than the taps: the first and last depth rows see only zeros, so they
        // are the bias (the CPU direct kernel writes such tiles without summing).
        (2, 4, 2, 5, 6, 7, [1, 3, 3], [1, 1, 1], [1, 1, 1]),
    ];
    for &(n, cin, d, h, w, cout, k, stride, padding) in &cases {
        let x = random(&mut r, &[n, cin, d, h, w], 1.0);
        let fan = (cin * k.iter().product::<usize>()) as f32;
        let wt = random(&mut r, &[cout, cin, k[0], k[1], k[2]], fan.sqrt().recip());
        let b = random(&mut r, &[cout], 0.5);
        for (bias, act) in [(true, Activation::Relu), (false, Activation::None)] {
            let p = Conv3d {
                stride,
                padding,
                act,
            };
            let got = {
                let (xg, wg, bg) = (
                    g.upload(&x).unwrap(),
                    g.upload(&wt).unwrap(),
                    g.upload(&b).unwrap(),
                );
                g.download(&g.conv3d(&xg, &wg, bias.then_some(&bg), p).unwrap())
                    .unwrap()
            };
            let want = Reference
                .conv3d(&x.cast(), &wt.cast(), bias.then_some(&b.cast()), p)
                .map(|t| t.cast::<f32>())
                .unwrap();
            assert_close(
                &format!(
                    "conv3d {n}x{cin}x{d}x{h}x{w} -> {cout}, k {k:?} s {stride:?} p {padding:?}, bias {bias}"
                ),
                &got,
                &want,
                abs_tol(&want, 1e-5),
                1e-5,
            );
        }
    }
}

/// Weights replaced between calls (dropped and made again, and two alive in turn) give each
/// call its own weights' result: nothing an executor keeps per weight tensor (the CPU's packed
/// copies) outlives or mixes up the tensor it came from.
fn conv3d_follows_replaced_weights<B: Backend>(g: &B) {
    let mut r = rng(52);
    let p = Conv3d {
        stride: [1, 2, 2],
        padding: [1, 1, 1],
        act: Activation::None,
    };
    let x = random(&mut r, &[1, 5, 3, 9, 11], 1.0);
    let xg = g.upload(&x).unwrap();
    let run = |w: &HostTensor, wg: &B::Tensor| {
        let got = g.download(&g.conv3d(&xg, wg, None, p).unwrap()).unwrap();
        let want = Reference
            .conv3d(&x.cast(), &w.cast(), None, p)
            .map(|t| t.cast::<f32>())
            .unwrap();
        assert_close(
            "conv3d, replaced weights",
            &got,
            &want,
            abs_tol(&want, 1e-5),
            1e-5,
        );
    };
    let kept: Vec<HostTensor> = (0..2)
        .map(|_| random(&mut r, &[7, 5, 3, 3, 3], 0.2))
        .collect();
    let kept_g: Vec<_> = kept.iter().map(|w| g.upload(w).unwrap()).collect();
    for round in 0..6 {
        let w = random(&mut r, &[7, 5, 3, 3, 3], 0.2);
        let wg = g.upload(&w).unwrap();
        run(&w, &wg);
        drop(wg);
        run(&kept[round % 2], &kept_g[round % 2]);
    }
}

fn max_pool3d_is_exact<B: Backend>(g: &B) {
    let windows = [
        Window3d {
            kernel: [1, 3, 3],
            stride: [1, 2, 2],
            padding: [0, 1, 1],
        },
        Window3d {
            kernel: [3, 3, 3],
            stride: [1, 1, 1],
            padding: [1, 1, 1],
        },
    ];
    for (shape, win) in [
        ([2, 5, 3, 17, 22], windows[0]),
        ([1, 4, 2, 6, 5], windows[1]),
        ([2, 3, 1, 1, 2], windows[0]),
        // Even extents (a last window cut by the padding) and one narrower than a window.
        ([1, 3, 2, 8, 10], windows[0]),
        ([1, 2, 3, 2, 2], windows[1]),
        ([1, 2, 2, 3, 1], windows[1]),
    ] {
        // All negative, so a padded cell winning (0 or -inf) would show.
        let x = HostTensor::from_fn(shape.to_vec(), {
            let mut r2 = rng(shape.iter().sum::<usize>() as u64);
            let base = random(&mut r2, &shape, 1.0);
            move |i| base.data()[i] - 2.0
        });
        let got = g
            .download(&g.max_pool3d(&g.upload(&x).unwrap(), win).unwrap())
            .unwrap();
        let want = Reference
            .max_pool3d(&x.cast(), win)
            .map(|t| t.cast::<f32>())
            .unwrap();
        assert_close(
            &format!("max_pool3d {shape:?} {win:?}"),
            &got,
            &want,
            0.0,
            0.0,
        );
    }
}

fn layer_norm_matches_reference<B: Backend>(g: &B) {
    let mut r = rng(53);
    for shape in [vec![2, 37, 29, 1], vec![3, 300, 11, 1], vec![1, 5, 3]] {
        // A large mean: a one-pass variance would cancel in f32.
        let base = random(&mut r, &shape, 2.0);
        let x = common::stored(HostTensor::from_fn(shape.clone(), |i| {
            base.data()[i] + 40.0
        }));
        let got = g
            .download(&g.layer_norm(&g.upload(&x).unwrap(), 1e-5).unwrap())
            .unwrap();
        let want = Reference
            .layer_norm(&x.cast(), 1e-5)
            .map(|t| t.cast::<f32>())
            .unwrap();
        assert_close(&format!("layer_norm {shape:?}"), &got, &want, 2e-5, 1e-5);
    }
}

#[test]
fn bad_volume_shapes_are_refused() {
    let x = HostTensor::<f32>::zeros([1, 3, 2, 4, 4]);
    let w = HostTensor::<f32>::zeros([8, 2, 3, 3, 3]);
    let e = Reference
        .conv3d(&x.cast(), &w.cast(), None, Conv3d::default())
        .map(|t| t.cast::<f32>())
        .unwrap_err()
        .to_string();
    assert!(e.contains("3 input channels"), "{e}");
    let w = HostTensor::<f32>::zeros([8, 3, 1, 7, 7]);
    let e = Reference
        .conv3d(&x.cast(), &w.cast(), None, Conv3d::default())
        .map(|t| t.cast::<f32>())
        .unwrap_err()
        .to_string();
    assert!(e.contains("at least 7 along H"), "{e}");
    let e = Reference
        .max_pool3d(
            &x.cast(),
            Window3d {
                kernel: [1, 2, 2],
                stride: [1, 1, 1],
                padding: [0, 2, 2],
            },
        )
        .map(|t| t.cast::<f32>())
        .unwrap_err()
        .to_string();
    assert!(e.contains("at most half"), "{e}");
    let e = Reference
        .conv3d(
            &HostTensor::<f64>::zeros([3, 4, 4]),
            &w.cast(),
            None,
            Conv3d::default(),
        )
        .map(|t| t.cast::<f32>())
        .unwrap_err()
        .to_string();
    assert!(e.contains("(N, C, D, H, W)"), "{e}");
}

per_executor!(
    coop;
    conv3d_matches_reference,
    conv3d_follows_replaced_weights,
    max_pool3d_is_exact,
    layer_norm_matches_reference,
);
