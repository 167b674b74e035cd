//! The CPU executor's Winograd form of the K x 1 convs (nested F(3, 3); `src/backend/cpu/
//! winograd.rs`) against the reference and against the direct form, across its thresholds:
//! K = 3, 6 and 9; Tout a multiple of 3, one over and two over (a last tile cut short);
//! padding none, half the kernel, and the kernel less one; channels at the 32 the form needs
//! (31 stays direct, bit-equal to the form switched off), unequal widths, widths off the GEMM
//! tile; V of 1, 7 and 26; batches of one (split over both threads), two (whole windows) and
//! three (both); bias, residual and ReLU fused; every output poisoned first.

mod common;

use common::{assert_close, random, rng};
use mmgcn::HostTensor;
use mmgcn::backend::{Backend, BackendImpl, Cpu, CpuKernels, Reference};
use mmgcn::ops::Activation;
use mmgcn::ops::conv::Temporal;
use mmgcn_reference::ErrorStats;

/// The form's bound against the f64-summed reference, relative to the output's scale. Over
/// these cases the direct form is off by at most 2.8e-7 of that scale and the form, which
/// adds the roundings of its transforms (entries up to 4, up to 4 terms a sum), by 4.4e-7
/// (the test prints both). 1e-5 leaves room for other seeds; a B^T entry off by 1% fails it.
const REL: f64 = 1e-5;

struct Case {
    n: usize,
    cin: usize,
    cout: usize,
    t: usize,
    v: usize,
    k: usize,
    padding: usize,
    fused: bool,
}

fn run(cpu: &Cpu, c: &Case, inputs: &[&HostTensor]) -> HostTensor {
    let p = params(c);
    let up: Vec<_> = inputs.iter().map(|t| cpu.upload(t).unwrap()).collect();
    let y = if c.fused {
        cpu.temporal_conv(&up[0], &up[1], Some(&up[2]), Some(&up[3]), p)
    } else {
        cpu.temporal_conv(&up[0], &up[1], None, None, p)
    };
    cpu.download(&y.unwrap()).unwrap()
}

fn params(c: &Case) -> Temporal {
    Temporal {
        padding: c.padding,
        act: if c.fused {
            Activation::Relu
        } else {
            Activation::None
        },
        ..Temporal::default()
    }
}

fn cases() -> Vec<Case> {
    let mut all = Vec::new();
    for (k, padding) in [(9, 4), (9, 0), (9, 8), (3, 1), (6, 2), (3, 0)] {
        for t in [30, 31, 32] {
            all.push(Case {
                n: 1,
                cin: 32,
                cout: 40,
                t,
                v: 7,
                k,
                padding,
                fused: t % 2 == 0,
            });
        }
    }
    for (n, cin, cout, v) in [
        (2, 64, 64, 26),
        (3, 75, 33, 1),
        (1, 128, 64, 26),
        (3, 48, 96, 26),
    ] {
        all.push(Case {
            n,
            cin,
            cout,
            t: 41,
            v,
            k: 9,
            padding: 4,
            fused: true,
        });
    }
    all
}

fn inputs(c: &Case, seed: u64) -> Vec<HostTensor> {
    let mut r = rng(seed);
    let to = c.t + 2 * c.padding + 1 - c.k;
    vec![
        random(&mut r, &[c.n, c.cin, c.t, c.v], 1.0),
        random(
            &mut r,
            &[c.cout, c.cin, c.k],
            ((c.cin * c.k) as f32).sqrt().recip(),
        ),
        random(&mut r, &[c.cout], 0.5),
        random(&mut r, &[c.n, c.cout, to, c.v], 1.0),
    ]
}

#[test]
fn the_winograd_form_matches_the_reference_across_its_thresholds() {
    let cpu = Cpu::with_threads(2).unwrap();
    if cpu.cpu_kernels_level() == CpuKernels::Portable {
        eprintln!("no AVX2 + FMA here: the form does not run");
        return;
    }
    cpu.set_poison_outputs(true);
    let direct = Cpu::with_threads(2).unwrap().with_winograd(false);
    let (mut worst, mut worst_direct): (f64, f64) = (0.0, 0.0);
    for (i, c) in cases().iter().enumerate() {
        let host = inputs(c, 90 + i as u64);
        let refs: Vec<&HostTensor> = host.iter().collect();
        let what = format!(
            "N {} Cin {} Cout {} T {} V {} K {} pad {}{}",
            c.n,
            c.cin,
            c.cout,
            c.t,
            c.v,
            c.k,
            c.padding,
            if c.fused { " +bias+res+relu" } else { "" }
        );
        let before = Cpu::winograd_convs();
        let got = run(&cpu, c, &refs);
        assert!(
            Cpu::winograd_convs() > before,
            "{what}: the form did not run"
        );
        let p = params(c);
        let want = if c.fused {
            Reference
                .temporal_conv(
                    &host[0].cast(),
                    &host[1].cast(),
                    Some(&host[2].cast()),
                    Some(&host[3].cast()),
                    p,
                )
                .map(|t| t.cast::<f32>())
        } else {
            Reference
                .temporal_conv(&host[0].cast(), &host[1].cast(), None, None, p)
                .map(|t| t.cast::<f32>())
        }
        .unwrap();
        let e = assert_close(&what, &got, &want, REL * scale(&want), REL);
        worst = worst.max(e.rel);
        let plain = run(&direct, c, &refs);
        worst_direct = worst_direct.max(ErrorStats::between(plain.data(), want.data()).rel);
        assert_ne!(
            got.data(),
            plain.data(),
            "{what}: the same bits as the direct form"
        );
    }
    eprintln!(
        "largest relative error here: the Winograd form {worst:.2e}, the direct form \
         {worst_direct:.2e}"
    );
}

fn scale(t: &HostTensor) -> f64 {
    t.data().iter().fold(0f32, |m, v| m.max(v.abs())) as f64
}

/// Below its thresholds (31 channels, a stride, a dilation, Tout under two tiles, K not a
/// multiple of 3) a conv runs direct: the same bits as with the form switched off.
#[test]
fn convs_off_the_forms_sizes_run_direct() {
    let on = Cpu::with_threads(2).unwrap();
    let off = Cpu::with_threads(2).unwrap().with_winograd(false);
    let mut r = rng(7);
    let shapes: [(usize, usize, usize, Temporal); 5] = [
        (
            31,
            9,
            30,
            Temporal {
                padding: 4,
                ..Temporal::default()
            },
        ),
        (
            32,
            9,
            30,
            Temporal {
                padding: 4,
                stride: 2,
                ..Temporal::default()
            },
        ),
        (
            32,
            9,
            30,
            Temporal {
                padding: 8,
                dilation: 2,
                ..Temporal::default()
            },
        ),
        (32, 9, 13, Temporal::default()),
        (
            32,
            5,
            30,
            Temporal {
                padding: 2,
                ..Temporal::default()
            },
        ),
    ];
    for (cin, k, t, p) in shapes {
        let x = random(&mut r, &[1, cin, t, 26], 1.0);
        let w = random(&mut r, &[40, cin, k], 0.05);
        let go = |cpu: &Cpu| {
            let y = cpu
                .temporal_conv(
                    &cpu.upload(&x).unwrap(),
                    &cpu.upload(&w).unwrap(),
                    None,
                    None,
                    p,
                )
                .unwrap();
            cpu.download(&y).unwrap()
        };
        assert_eq!(
            go(&on).data(),
            go(&off).data(),
            "Cin {cin} K {k} T {t} {p:?}"
        );
    }
}

/// The form at the AVX2 level equals the AVX-512 one to the bit (one transform code, GEMMs
/// that sum alike).
#[test]
fn the_winograd_form_is_the_same_at_avx2_and_avx512() {
    let wide = Cpu::with_threads(2)
        .unwrap()
        .with_cpu_kernels(CpuKernels::Widest);
    let avx2 = Cpu::with_threads(2)
        .unwrap()
        .with_cpu_kernels(CpuKernels::Avx2);
    if wide.cpu_kernels_level() != CpuKernels::Avx512
        || avx2.cpu_kernels_level() != CpuKernels::Avx2
    {
        eprintln!("this CPU lacks one of the two levels");
        return;
    }
    for (i, c) in cases().iter().enumerate().step_by(4) {
        let host = inputs(c, 300 + i as u64);
        let refs: Vec<&HostTensor> = host.iter().collect();
        assert_eq!(
            run(&wide, c, &refs).data(),
            run(&avx2, c, &refs).data(),
            "case {i}"
        );
    }
}
