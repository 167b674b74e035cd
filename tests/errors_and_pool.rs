//! Bad input gets an error naming the op, what it expected and what it found, on both
//! executors; a repeated forward allocates nothing new.

mod common;

use common::{gpu, random, rng};
use mmgcn::backend::{Backend, BackendImpl, Reference};
use mmgcn::device::{AdapterChoice, Context};
use mmgcn::ops::Activation;
use mmgcn::ops::conv::{Pointwise, Temporal};
use mmgcn::ops::encoding::Sinusoidal;
use mmgcn::{Error, HostTensor};

fn message<T: std::fmt::Debug>(r: mmgcn::Result<T>) -> String {
    r.expect_err("expected an error").to_string()
}

/// The same checks through any backend, so GPU and CPU refuse alike.
fn check_shape_errors<B: Backend>(b: &B) {
    let mut r = rng(21);
    let x = b.upload(&random(&mut r, &[2, 5, 7, 26], 1.0)).unwrap();
    let w_bad = b.upload(&random(&mut r, &[8, 6], 1.0)).unwrap();
    let m = message(b.pointwise_conv(&x, &w_bad, None, None, Pointwise::default()));
    assert!(
        m.starts_with("pointwise_conv:") && m.contains("(Cout, 5)") && m.contains("[8, 6]"),
        "{m}"
    );

    let w = b.upload(&random(&mut r, &[8, 5], 1.0)).unwrap();
    let res_bad = b.upload(&random(&mut r, &[2, 8, 7, 25], 1.0)).unwrap();
    let m = message(b.pointwise_conv(&x, &w, None, Some(&res_bad), Pointwise::default()));
    assert!(
        m.contains("residual of shape [2, 8, 7, 26]") && m.contains("[2, 8, 7, 25]"),
        "{m}"
    );

    let bias_bad = b.upload(&random(&mut r, &[7], 1.0)).unwrap();
    let m = message(b.pointwise_conv(&x, &w, Some(&bias_bad), None, Pointwise::default()));
    assert!(m.contains("bias of shape [8]") && m.contains("[7]"), "{m}");

    let m = message(b.pointwise_conv(
        &x,
        &w,
        None,
        None,
        Pointwise {
            t_stride: 0,
            ..Default::default()
        },
    ));
    assert!(m.contains("t_stride"), "{m}");

    let wt = b.upload(&random(&mut r, &[6, 5, 9], 1.0)).unwrap();
    let m = message(b.temporal_conv(
        &x,
        &wt,
        None,
        None,
        Temporal {
            groups: 2,
            ..Default::default()
        },
    ));
    assert!(
        m.contains("temporal_conv") && m.contains("groups 2 does not divide the 5 input channels"),
        "{m}"
    );
    let m = message(b.temporal_conv(&x, &wt, None, None, Temporal::default()));
    assert!(
        m.contains("at least 9 frames") && m.contains("T = 7"),
        "{m}"
    );

    let rank3 = b.upload(&random(&mut r, &[2, 5, 7], 1.0)).unwrap();
    let m = message(b.pointwise_conv(&rank3, &w, None, None, Pointwise::default()));
    assert!(m.contains("(N, C, T, V)") && m.contains("[2, 5, 7]"), "{m}");

    let other = b.upload(&random(&mut r, &[2, 5, 7, 25], 1.0)).unwrap();
    let m = message(b.add(&x, &other, Activation::None));
    assert!(
        m.starts_with("add:") && m.contains("[2, 5, 7, 26]") && m.contains("[2, 5, 7, 25]"),
        "{m}"
    );
    let m = message(b.concat_channels(&[&x, &other]));
    assert!(m.starts_with("concat_channels:"), "{m}");
    let m = message(b.concat_channels(&[]));
    assert!(m.contains("at least one input"), "{m}");

    let scales = b.upload(&Sinusoidal::default().scales(5)).unwrap();
    let m = message(b.sinusoidal_encoding(&x, &scales, Sinusoidal::default()));
    assert!(m.contains("out_dim 384") && m.contains("2 * 5"), "{m}");

    let m = message(b.upload(&HostTensor::<f32>::zeros([2, 0, 3])));
    assert!(
        m.contains("no zero-sized dimension") && m.contains("[2, 0, 3]"),
        "{m}"
    );
}

per_executor!(reference; check_shape_errors);

#[test]
fn tensors_beyond_the_storage_binding_limit_are_refused() {
    let Some(g) = gpu() else { return };
    let limit = g.context().limits().max_storage_buffer_binding_size;
    // An output larger than one binding: 1 x Cout x T x V floats with Cout * T * V * 4 > limit.
    let t = 4096;
    let cout = (limit / (4 * t as u64 * 4)) as usize + 1;
    let x = g
        .upload(&HostTensor::from_fn([1, 1, t, 4], |i| i as f32))
        .unwrap();
    let w = g
        .upload(&HostTensor::from_fn([cout, 1], |i| i as f32))
        .unwrap();
    match g.pointwise_conv(&x, &w, None, None, Pointwise::default()) {
        Err(Error::Limit {
            op,
            needed,
            limit: l,
            ..
        }) => {
            assert_eq!(op, "pointwise_conv");
            assert_eq!(needed, (cout * t * 4 * 4) as u64);
            assert_eq!(l, limit);
        }
        other => panic!("expected a limit error, got {other:?}"),
    }
}

#[test]
fn serial_context_reuses_every_buffer() {
    // A context of its own, so no other test's work is counted.
    let choice = AdapterChoice::from_env().unwrap_or(AdapterChoice::Fallback);
    let ctx = match Context::new(&choice) {
        Ok(c) => std::sync::Arc::new(c),
        Err(e) if common::in_ci() => panic!("CI=true but no adapter: {e}"),
        Err(_) => return,
    };
    let g = mmgcn::backend::Gpu::new(ctx);
    let mut r = rng(23);
    let w1 = g.upload(&random(&mut r, &[24, 13], 0.3)).unwrap();
    let w2 = g.upload(&random(&mut r, &[24, 24, 9], 0.1)).unwrap();
    let input = random(&mut r, &[2, 13, 31, 26], 1.0);
    let run = || {
        let x = g.upload(&input).unwrap();
        let a = g
            .pointwise_conv(
                &x,
                &w1,
                None,
                None,
                Pointwise {
                    t_stride: 1,
                    act: Activation::Relu,
                },
            )
            .unwrap();
        let b = g
            .temporal_conv(
                &a,
                &w2,
                None,
                Some(&a),
                Temporal {
                    padding: 4,
                    act: Activation::Relu,
                    ..Default::default()
                },
            )
            .unwrap();
        let c = g.concat_channels(&[&a, &b]).unwrap();
        g.download(&c).unwrap()
    };
    let first = run();
    let before = g.context().stats();
    for _ in 0..3 {
        assert_eq!(run(), first, "the same forward gives the same bits");
    }
    let after = g.context().stats();
    assert_eq!(
        after.pool.allocations, before.pool.allocations,
        "later forwards allocate no device buffers"
    );
    assert!(after.pool.reuses > before.pool.reuses);
    assert_eq!(after.submits - before.submits, 3, "one submit per forward");
}

/// A one-sample narrow at a bindable offset is a view: no dispatch, no buffer, the parent's
/// buffer kept alive by it; elsewhere a copy of one dispatch.
#[test]
fn one_sample_narrows_are_views_where_the_offset_is_bindable() {
    let Some(g) = common::gpu() else { return };
    let ctx = g.context();
    let align = ctx.storage_offset_alignment() as usize;
    // Channels of `align` bytes: every window start is bindable.
    let plane = align / 4;
    let x = HostTensor::from_fn([1, 6, 1, plane], |i| i as f32);
    let view = {
        let parent = g.upload(&x).unwrap();
        let before = ctx.stats();
        let view = g.narrow_channels(&parent, 2, 3).unwrap();
        let after = ctx.stats();
        assert_eq!(
            after.dispatches, before.dispatches,
            "a view records no dispatch"
        );
        let taken = |s: &mmgcn::device::DeviceStats| s.pool.allocations + s.pool.reuses;
        assert_eq!(taken(&after), taken(&before), "a view takes no buffer");
        view
    };
    // The parent was dropped; the view still reads its channels 2, 3 and 4.
    let got = g.download(&view).unwrap();
    assert_eq!(
        got,
        Reference
            .narrow_channels(&x.cast(), 2, 3)
            .map(|t| t.cast::<f32>())
            .unwrap()
    );
    // Two samples, or a window off the alignment (a channel of 4 bytes fewer), copy.
    let two = g
        .upload(&HostTensor::<f32>::zeros([2, 6, 1, plane]))
        .unwrap();
    let off = g
        .upload(&HostTensor::<f32>::zeros([1, 6, 1, plane - 1]))
        .unwrap();
    for (t, what) in [(&two, "two samples"), (&off, "an unaligned window")] {
        let d0 = ctx.stats().dispatches;
        g.narrow_channels(t, 1, 2).unwrap();
        assert!(ctx.stats().dispatches > d0, "{what}: copied");
    }
}

#[test]
fn unknown_adapter_names_what_exists() {
    let m = match Context::new(&AdapterChoice::Named("no-such-adapter-xyz".into())) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("found an adapter named no-such-adapter-xyz"),
    };
    assert!(m.contains("no-such-adapter-xyz"), "{m}");
    assert!(
        m.contains("adapters found") || m.contains("mesa-vulkan-drivers"),
        "{m}"
    );
}
