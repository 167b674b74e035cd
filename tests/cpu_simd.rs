//! The CPU executor's AVX-512 kernels cannot go untested by accident: on a CPU with AVX-512F
//! each op that has such a kernel must choose it (`Cpu::avx512_ops` counts the choices) and
//! agree with the reference; under `CI=true` the portable path may not be forced. On a CPU
//! without AVX-512 the test checks that the executor says so and runs the portable path.
//! Alone in its binary, so that no other test moves the process-wide counter meanwhile.

mod common;

use common::{assert_close, in_ci, random, rng};
use mmgcn::HostTensor;
use mmgcn::backend::{Backend, BackendImpl, Cpu, CpuKernels, Reference};
use mmgcn::ops::Activation;
use mmgcn::ops::conv::{Pointwise, Temporal};
use mmgcn::ops::volume::Conv3d;

fn has_avx512f() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[test]
fn each_op_with_an_avx512_kernel_runs_it_where_the_cpu_has_avx512() {
    let cpu = Cpu::new().with_cpu_kernels(CpuKernels::Widest);
    if in_ci() {
        let forced = ["MMGCN_SIMD", "MMGCN_CPU_KERNELS"].iter().any(|v| {
            std::env::var(v).is_ok_and(|s| !matches!(s.trim(), "widest" | "native" | "auto" | ""))
        });
        assert!(
            !forced,
            "CI=true with a SIMD level forced: the widest kernels would go untested"
        );
    }
    if !has_avx512f() {
        assert!(
            !cpu.runs_avx512(),
            "no AVX-512F here, yet the executor says it runs it"
        );
        skip_without("AVX-512F", "MMGCN_REQUIRE_AVX512", "the AVX-512 kernels");
        return;
    }
    assert!(cpu.runs_avx512());
    let mut r = rng(512);
    let x = random(&mut r, &[2, 48, 30, 26], 1.0);
    let check = |what: &str, got: HostTensor, want: HostTensor, before: u64| {
        assert!(
            Cpu::avx512_ops() > before,
            "{what} did not choose its AVX-512 kernel"
        );
        assert_close(what, &got, &want, 1e-5, 1e-4);
    };

    let w = random(&mut r, &[40, 48], 0.15);
    let before = Cpu::avx512_ops();
    let p = Pointwise {
        act: Activation::Relu,
        ..Pointwise::default()
    };
    let got = run(
        &cpu,
        |b, t| b.pointwise_conv(&t[0], &t[1], None, None, p),
        &[&x, &w],
    );
    let want = Reference
        .pointwise_conv(&x.cast(), &w.cast(), None, None, p)
        .map(|t| t.cast::<f32>())
        .unwrap();
    check("pointwise_conv", got, want, before);

    let w = random(&mut r, &[32, 48, 9], 0.05);
    let p = Temporal {
        padding: 4,
        ..Temporal::default()
    };
    let before = Cpu::avx512_ops();
    let got = run(
        &cpu,
        |b, t| b.temporal_conv(&t[0], &t[1], None, None, p),
        &[&x, &w],
    );
    let want = Reference
        .temporal_conv(&x.cast(), &w.cast(), None, None, p)
        .map(|t| t.cast::<f32>())
        .unwrap();
    check("temporal_conv", got, want, before);

    let adj = random(&mut r, &[2, 3, 26, 26], 0.2);
    let before = Cpu::avx512_ops();
    let got = run(&cpu, |b, t| b.graph_aggregate(&t[0], &t[1]), &[&x, &adj]);
    let want = Reference
        .graph_aggregate(&x.cast(), &adj.cast())
        .map(|t| t.cast::<f32>())
        .unwrap();
    check("graph_aggregate", got, want, before);

    let v = random(&mut r, &[1, 8, 5, 11, 13], 1.0);
    let w = random(&mut r, &[16, 8, 3, 3, 3], 0.1);
    let p = Conv3d {
        padding: [1, 1, 1],
        ..Conv3d::default()
    };
    let before = Cpu::avx512_ops();
    let got = run(&cpu, |b, t| b.conv3d(&t[0], &t[1], None, p), &[&v, &w]);
    let want = Reference
        .conv3d(&v.cast(), &w.cast(), None, p)
        .map(|t| t.cast::<f32>())
        .unwrap();
    check("conv3d", got, want, before);
}

fn run(
    cpu: &Cpu,
    f: impl Fn(&Cpu, &[<Cpu as BackendImpl>::Tensor]) -> mmgcn::Result<<Cpu as BackendImpl>::Tensor>,
    inputs: &[&HostTensor],
) -> HostTensor {
    let up: Vec<_> = inputs.iter().map(|t| cpu.upload(t).unwrap()).collect();
    cpu.download(&f(cpu, &up).unwrap()).unwrap()
}

/// The AVX2 level's kernels (the packed conv GEMM of the K x 1 convs, the graph aggregation,
/// the direct conv3d) sum every element in the AVX-512 kernels' order: the two agree to the
/// bit, and with the reference, on shapes off both kernels' tiles (GEMM rows not a multiple
/// of 8 or 4, columns not of 48 or 16, depth over one KC block, a stride, groups, ReLU fused;
/// 1x1 convs, which take the `gemm` crate at the AVX2 level, against the reference only;
/// node counts below, at and between the 8-lane vectors; conv3d rows not a multiple of 6 or
/// 12 positions, channels not of 16 or 32; PGCN's attention at node counts across its row
/// passes and column halves). Without AVX2 the level says what runs instead.
#[test]
fn the_avx2_kernels_equal_the_avx512_ones_to_the_bit() {
    let avx2 = Cpu::with_threads(2)
        .unwrap()
        .with_cpu_kernels(CpuKernels::Avx2);
    if CpuKernels::Avx2.effective() != CpuKernels::Avx2 {
        assert_ne!(avx2.cpu_kernels_level(), CpuKernels::Avx2);
        skip_without("AVX2 + FMA", "MMGCN_REQUIRE_AVX2", "the AVX2 kernels");
        return;
    }
    assert_eq!(avx2.cpu_kernels_level(), CpuKernels::Avx2);
    assert!(avx2.describe().contains("AVX2"), "{}", avx2.describe());
    let wide = Cpu::with_threads(2)
        .unwrap()
        .with_cpu_kernels(CpuKernels::Widest);
    let mut r = rng(2);
    for (n, cin, cout, t) in [(1, 300, 13, 7), (3, 48, 37, 29), (2, 20, 6, 1)] {
        let x = random(&mut r, &[n, cin, t, 26], 1.0);
        let w = random(&mut r, &[cout, cin], (cin as f32).sqrt().recip());
        let bias = random(&mut r, &[cout], 0.5);
        let res = random(&mut r, &[n, cout, t, 26], 1.0);
        let p = Pointwise {
            act: Activation::Relu,
            ..Pointwise::default()
        };
        let f = |b: &Cpu, t: &[<Cpu as BackendImpl>::Tensor]| {
            b.pointwise_conv(&t[0], &t[1], Some(&t[2]), Some(&t[3]), p)
        };
        let got = run(&avx2, f, &[&x, &w, &bias, &res]);
        let want = Reference
            .pointwise_conv(
                &x.cast(),
                &w.cast(),
                Some(&bias.cast()),
                Some(&res.cast()),
                p,
            )
            .map(|t| t.cast::<f32>())
            .unwrap();
        assert_close(
            &format!("avx2 pointwise {cin}->{cout}"),
            &got,
            &want,
            1e-5,
            1e-4,
        );
    }
    for (stride, groups) in [(1, 1), (2, 1), (1, 2)] {
        let x = random(&mut r, &[2, 36, 41, 26], 1.0);
        let w = random(&mut r, &[28, 36 / groups, 9], 0.06);
        let p = Temporal {
            stride,
            padding: 4,
            groups,
            act: Activation::Relu,
            ..Temporal::default()
        };
        let f = |b: &Cpu, t: &[<Cpu as BackendImpl>::Tensor]| {
            b.temporal_conv(&t[0], &t[1], None, None, p)
        };
        let got = run(&avx2, f, &[&x, &w]);
        let want = Reference
            .temporal_conv(&x.cast(), &w.cast(), None, None, p)
            .map(|t| t.cast::<f32>())
            .unwrap();
        assert_close(&format!("avx2 temporal {p:?}"), &got, &want, 1e-5, 1e-4);
        if wide.runs_avx512() {
            let other = run(&wide, f, &[&x, &w]);
            assert_eq!(
                got.data(),
                other.data(),
                "temporal {p:?}: AVX2 and AVX-512 differ"
            );
        }
    }
    // The Winograd form's GEMMs at this level (K a multiple of 3, stride 1, 32 channels and
    // more): B packed (3 x 1, one slice) and read in place (9 x 1), depth over one KC block
    // (100 x 3 slices), GEMM rows not a multiple of 6 and 6-row tiles across the packed
    // 8-row ones (38, 70 rows), columns not of 16 (T 23 x 26 nodes), a residual fused.
    for (k, cin, cout, t) in [(3, 40, 38, 23), (9, 33, 70, 31), (9, 100, 44, 12)] {
        let x = random(&mut r, &[2, cin, t, 26], 1.0);
        let w = random(
            &mut r,
            &[cout, cin, k],
            (cin as f32 * k as f32).sqrt().recip(),
        );
        let bias = random(&mut r, &[cout], 0.5);
        let res = random(&mut r, &[2, cout, t, 26], 1.0);
        let p = Temporal {
            padding: k / 2,
            act: Activation::Relu,
            ..Temporal::default()
        };
        let f = |b: &Cpu, t: &[<Cpu as BackendImpl>::Tensor]| {
            b.temporal_conv(&t[0], &t[1], Some(&t[2]), Some(&t[3]), p)
        };
        let got = run(&avx2, f, &[&x, &w, &bias, &res]);
        let want = Reference
            .temporal_conv(
                &x.cast(),
                &w.cast(),
                Some(&bias.cast()),
                Some(&res.cast()),
                p,
            )
            .map(|t| t.cast::<f32>())
            .unwrap();
        let name = format!("avx2 winograd {k} x 1, {cin}->{cout}, T {t}");
        assert_close(&name, &got, &want, 1e-5, 1e-4);
        if wide.runs_avx512() {
            let other = run(&wide, f, &[&x, &w, &bias, &res]);
            assert_eq!(got.data(), other.data(), "{name}: AVX2 and AVX-512 differ");
        }
    }
    for v in [5, 8, 13, 26, 32] {
        let x = random(&mut r, &[2, 24, 19, v], 1.0);
        let adj = random(&mut r, &[2, 3, v, v], 0.3);
        let f = |b: &Cpu, t: &[<Cpu as BackendImpl>::Tensor]| b.graph_aggregate(&t[0], &t[1]);
        let got = run(&avx2, f, &[&x, &adj]);
        let want = Reference
            .graph_aggregate(&x.cast(), &adj.cast())
            .map(|t| t.cast::<f32>())
            .unwrap();
        assert_close(
            &format!("avx2 graph_aggregate V {v}"),
            &got,
            &want,
            1e-5,
            1e-4,
        );
        if wide.runs_avx512() {
            let other = run(&wide, f, &[&x, &adj]);
            assert_eq!(
                got.data(),
                other.data(),
                "graph_aggregate V {v}: AVX2 and AVX-512 differ"
            );
        }
    }
    // PGCN's attention adjacency: V at the kernels' row-pass edges (13, the AVX-512 pass;
    // 16 and 17, one and two 16-column halves; 26; 32) and Ce T of one block and of several
    // blocks of 128 with a remainder.
    for (v, ce, t) in [
        (13, 4, 30),
        (16, 2, 50),
        (17, 8, 41),
        (26, 16, 37),
        (32, 3, 10),
    ] {
        let subsets = 3;
        let proj = random(&mut r, &[2, 2 * subsets * ce, t, v], 1.0);
        let coef = random(&mut r, &[subsets], 2.0);
        let adj = random(&mut r, &[subsets, v, v], 0.5);
        let f = |b: &Cpu, t: &[<Cpu as BackendImpl>::Tensor]| b.pgcn_attention(&t[0], &t[1], &t[2]);
        let got = run(&avx2, f, &[&proj, &coef, &adj]);
        let want = Reference
            .pgcn_attention(&proj.cast(), &coef.cast(), &adj.cast())
            .map(|t| t.cast::<f32>())
            .unwrap();
        assert_close(
            &format!("avx2 pgcn_attention V {v} Ce {ce} T {t}"),
            &got,
            &want,
            1e-5,
            1e-4,
        );
        if wide.runs_avx512() {
            let other = run(&wide, f, &[&proj, &coef, &adj]);
            assert_eq!(
                got.data(),
                other.data(),
                "pgcn_attention V {v}: AVX2 and AVX-512 differ"
            );
        }
    }
    for (cout, stride, size) in [(16, [1, 1, 1], (5, 11, 13)), (40, [1, 2, 3], (4, 17, 29))] {
        let v = random(&mut r, &[1, 8, size.0, size.1, size.2], 1.0);
        let w = random(&mut r, &[cout, 8, 3, 3, 3], 0.1);
        let bias = random(&mut r, &[cout], 0.5);
        let p = Conv3d {
            stride,
            padding: [1, 1, 1],
            act: Activation::Relu,
        };
        let f =
            |b: &Cpu, t: &[<Cpu as BackendImpl>::Tensor]| b.conv3d(&t[0], &t[1], Some(&t[2]), p);
        let got = run(&avx2, f, &[&v, &w, &bias]);
        let want = Reference
            .conv3d(&v.cast(), &w.cast(), Some(&bias.cast()), p)
            .map(|t| t.cast::<f32>())
            .unwrap();
        assert_close(&format!("avx2 conv3d {p:?}"), &got, &want, 1e-5, 1e-4);
        if wide.runs_avx512() {
            let other = run(&wide, f, &[&v, &w, &bias]);
            assert_eq!(
                got.data(),
                other.data(),
                "conv3d {p:?}: AVX2 and AVX-512 differ"
            );
        }
    }
}

/// Says, on stderr, that a test of `kernels` did not run here because this CPU lacks
/// `instructions`; CI=true does not fail it (a runner cannot be given instructions), but
/// `require` set to 1 does, for a runner that must have them.
fn skip_without(instructions: &str, require: &str, kernels: &str) {
    let message = format!(
        "SKIPPED: no {instructions} on this CPU, so {kernels} are not tested here (not a \
         failure, even with CI=true; set {require}=1 to make it one)"
    );
    assert!(std::env::var(require).as_deref() != Ok("1"), "{message}");
    eprintln!("{message}");
}
