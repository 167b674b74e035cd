//! Pointwise (1x1) convolution at the models' sizes, on the chosen adapter (MMGCN_ADAPTER:
//! auto by default), on the native CPU executor and on the CPU reference, reported in GFLOP/s
//! (criterion's "elem/s" is FLOP/s here: 2 per multiply-add). Every executor's output at
//! every case is checked against the reference before it is timed (exit 1 when off). GPU
//! timings cover record + submit + wait with inputs already on the device; a summary line per
//! case prints GFLOP/s directly.

use std::sync::Arc;
use std::time::Instant;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use mmgcn::HostTensor;
use mmgcn::backend::{Backend, Cpu, Gpu, Reference};
use mmgcn::device::{AdapterChoice, Context};
use mmgcn::ops::Activation;
use mmgcn::ops::conv::{Pointwise, pointwise_flops};

/// (Cin, Cout, T): V = 26 throughout. The decoders' bottlenecks run 256 -> 512 at T/4.
const CASES: [(usize, usize, usize); 3] = [(64, 64, 120), (256, 512, 30), (256, 512, 120)];

fn filled(shape: &[usize], salt: usize) -> HostTensor {
    HostTensor::from_fn(shape.to_vec(), |i| {
        ((i * 7919 + salt) % 1000) as f32 / 1000.0 - 0.5
    })
}

/// Stops the bench (exit 1) unless `got` matches the reference: a fast wrong answer is not a
/// timing. Sums of Cin products of unit-scale values: 1e-5 relative.
fn check(what: &str, got: &HostTensor, want: &HostTensor) {
    let e = mmgcn_reference::ErrorStats::between(got.data(), want.data());
    if !(e.rel <= 1e-5 && e.non_finite == 0) {
        eprintln!("{what}: WRONG against the reference: {e}; not timed");
        std::process::exit(1);
    }
    eprintln!("{what}: vs reference {e}");
}

/// Checks `b` at one case against `want`, then times it under criterion and once by hand.
#[allow(clippy::too_many_arguments)]
fn bench_on<B: Backend>(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    b: &B,
    name: &str,
    (x, w, bias): (&HostTensor, &HostTensor, &HostTensor),
    p: Pointwise,
    want: &HostTensor,
    flops: f64,
    wait: &dyn Fn(),
) {
    let (xg, wg, bg) = (
        b.upload(x).unwrap(),
        b.upload(w).unwrap(),
        b.upload(bias).unwrap(),
    );
    let run = || {
        let y = b.pointwise_conv(&xg, &wg, Some(&bg), None, p).unwrap();
        wait();
        y
    };
    let label = format!(
        "{name} {}->{} T*V={}*26",
        x.shape()[1],
        w.shape()[0],
        x.shape()[2]
    );
    check(&label, &b.download(&run()).unwrap(), want);
    let reps = 5;
    let started = Instant::now();
    for _ in 0..reps {
        run();
    }
    let secs = started.elapsed().as_secs_f64() / reps as f64;
    eprintln!(
        "{label}: {:.2} GFLOP/s ({:.2} ms)",
        flops / secs / 1e9,
        secs * 1e3
    );
    group.bench_function(label, |bch| bch.iter(run));
}

fn bench(c: &mut Criterion) {
    let choice = AdapterChoice::from_env().unwrap_or(AdapterChoice::Auto);
    let gpu = match Context::new(&choice) {
        Ok(ctx) => Some(Gpu::new(Arc::new(ctx))),
        Err(e) => {
            eprintln!("no adapter ({e}); benchmarking the CPU executors only");
            None
        }
    };
    let cpu = Cpu::new();
    let mut group = c.benchmark_group("pointwise_conv");
    group.sample_size(10);
    for (cin, cout, t) in CASES {
        let x = filled(&[1, cin, t, 26], 1);
        let w = filled(&[cout, cin], 2);
        let b = filled(&[cout], 3);
        let p = Pointwise {
            t_stride: 1,
            act: Activation::Relu,
        };
        let flops = pointwise_flops([1, cout, t, 26], cin);
        group.throughput(Throughput::Elements(flops as u64));
        // Every case is checked against the reference once, the largest too (a few seconds).
        let started = Instant::now();
        let want = Reference
            .pointwise_conv(&x.cast(), &w.cast(), Some(&b.cast()), None, p)
            .map(|t| t.cast::<f32>())
            .unwrap();
        let ref_secs = started.elapsed().as_secs_f64();
        eprintln!(
            "reference: {cin}->{cout} over {t}x26: {:.2} GFLOP/s ({:.1} ms)",
            flops / ref_secs / 1e9,
            ref_secs * 1e3
        );
        if let Some(g) = &gpu {
            let ctx = g.context();
            let wait = || ctx.wait().unwrap();
            let name = format!("gpu {}", ctx.adapter().name);
            bench_on(&mut group, g, &name, (&x, &w, &b), p, &want, flops, &wait);
        }
        bench_on(
            &mut group,
            &cpu,
            "cpu",
            (&x, &w, &b),
            p,
            &want,
            flops,
            &|| (),
        );
        // The reference is direct f64 loops: criterion times the smaller cases only.
        if cin * cout * t <= 256 * 512 * 30 {
            group.bench_function(format!("reference {cin}->{cout} T*V={t}*26"), |bch| {
                bch.iter(|| {
                    Reference
                        .pointwise_conv(&x.cast(), &w.cast(), Some(&b.cast()), None, p)
                        .map(|t| t.cast::<f32>())
                        .unwrap()
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
