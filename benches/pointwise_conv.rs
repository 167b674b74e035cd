//! Pointwise (1x1) convolution at the models' sizes, on the chosen adapter (MMGCN_ADAPTER:
//! auto by default) and on the CPU reference, reported in GFLOP/s (criterion's "elem/s" is
//! FLOP/s here: 2 per multiply-add). GPU timings cover record + submit + wait with inputs
//! already on the device; a summary line per case prints GFLOP/s directly.

use std::sync::Arc;
use std::time::Instant;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use mmgcn::HostTensor;
use mmgcn::backend::{Backend, Gpu, Reference};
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

fn bench(c: &mut Criterion) {
    let choice = AdapterChoice::from_env().unwrap_or(AdapterChoice::Auto);
    let gpu = match Context::new(&choice) {
        Ok(ctx) => Some(Gpu::new(Arc::new(ctx))),
        Err(e) => {
            eprintln!("no adapter ({e}); benchmarking the reference only");
            None
        }
    };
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
        if let Some(g) = &gpu {
            let (xg, wg, bg) = (
                g.upload(&x).unwrap(),
                g.upload(&w).unwrap(),
                g.upload(&b).unwrap(),
            );
            let ctx = g.context();
            let run = || {
                let y = g.pointwise_conv(&xg, &wg, Some(&bg), None, p).unwrap();
                ctx.wait().unwrap();
                y
            };
            run(); // compile the pipeline, fill the pool
            let reps = 5;
            let started = Instant::now();
            for _ in 0..reps {
                run();
            }
            let secs = started.elapsed().as_secs_f64() / reps as f64;
            eprintln!(
                "gpu {}: {cin}->{cout} over {t}x26: {:.2} GFLOP/s ({:.2} ms)",
                ctx.adapter().name,
                flops / secs / 1e9,
                secs * 1e3
            );
            group.bench_function(format!("gpu {cin}->{cout} T*V={t}*26"), |bch| bch.iter(run));
        }
        // The reference is direct f64 loops: time the smaller cases only.
        if cin * cout * t <= 256 * 512 * 30 {
            let started = Instant::now();
            Reference.pointwise_conv(&x, &w, Some(&b), None, p).unwrap();
            let secs = started.elapsed().as_secs_f64();
            eprintln!(
                "reference: {cin}->{cout} over {t}x26: {:.2} GFLOP/s ({:.1} ms)",
                flops / secs / 1e9,
                secs * 1e3
            );
            group.bench_function(format!("reference {cin}->{cout} T*V={t}*26"), |bch| {
                bch.iter(|| Reference.pointwise_conv(&x, &w, Some(&b), None, p).unwrap())
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
