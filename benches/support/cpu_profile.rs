//! The CPU executor's per-op profile of a forward, with each conv and graph op's rate against
//! this machine's measured FMA peak (shared by the benches that print it).

use std::time::Instant;

use mmgcn::HostTensor;
use mmgcn::backend::{BackendImpl, Cpu, CpuKernels};
use mmgcn::model::Model;

/// FLOP/s of `threads` threads each running independent FMA chains at the vector width of
/// `level` (AVX-512: 16 lanes, AVX2: 8), measured here: the peak the ops' rates are put
/// against. Twelve chains cover the FMA latency (4 cycles) on two ports.
pub fn fma_peak(level: CpuKernels, threads: usize) -> f64 {
    const STEPS: u64 = 20_000_000;
    let lanes: u64 = if level == CpuKernels::Avx512 { 16 } else { 8 };
    let t0 = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(move || std::hint::black_box(fma_chains(level, STEPS)));
        }
    });
    (threads.max(1) as u64 * STEPS * 12 * lanes * 2) as f64 / t0.elapsed().as_secs_f64()
}

fn fma_chains(level: CpuKernels, steps: u64) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        if level == CpuKernels::Avx512 && std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked above).
            return unsafe { chains_avx512(steps) };
        }
        if std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2's FMA (checked above).
            return unsafe { chains_avx2(steps) };
        }
    }
    let _ = (level, steps);
    0.0
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn chains_avx512(steps: u64) -> f32 {
    use std::arch::x86_64::*;
    let (a, b) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(1e-7));
    let mut acc = [_mm512_set1_ps(1.0); 12];
    for _ in 0..steps {
        for x in acc.iter_mut() {
            *x = _mm512_fmadd_ps(*x, a, b);
        }
    }
    acc.iter().map(|&x| _mm512_reduce_add_ps(x)).sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn chains_avx2(steps: u64) -> f32 {
    use std::arch::x86_64::*;
    let (a, b) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
    let mut acc = [_mm256_set1_ps(1.0); 12];
    for _ in 0..steps {
        for x in acc.iter_mut() {
            *x = _mm256_fmadd_ps(*x, a, b);
        }
    }
    let mut lanes = [0f32; 8];
    let sum = acc
        .iter()
        .fold(_mm256_setzero_ps(), |s, &x| _mm256_add_ps(s, x));
    // SAFETY: `lanes` holds the 8 floats the store writes.
    unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), sum) };
    lanes.iter().sum()
}

/// Prints where `runs` forwards of `model` on `cpu` spend their time, op by op (each op
/// timed on its own; ops of one name summed), and each counted op's GFLOP/s and share of
/// `peak` FLOP/s. Returns the profiled seconds per forward.
pub fn print_cpu_profile(
    cpu: &Cpu,
    model: &Model<Cpu>,
    (x, image): (&HostTensor, Option<&HostTensor>),
    runs: usize,
    peak: f64,
) -> f64 {
    let runs = runs.max(1);
    model.run(cpu, x, image).expect("forward");
    cpu.set_profiling(true).expect("profiling");
    for _ in 0..runs {
        model.run(cpu, x, image).expect("forward");
    }
    let mut ops = cpu.profile();
    cpu.set_profiling(false).expect("profiling");
    ops.sort_by(|a, b| b.1.seconds.total_cmp(&a.1.seconds));
    let total: f64 = ops.iter().map(|(_, t)| t.seconds).sum::<f64>() / runs as f64;
    println!(
        "  profile, per forward ({runs} forwards, each op on its own), {total:.4} s in all; \
         FMA peak measured here {:.0} GFLOP/s:",
        peak / 1e9
    );
    println!(
        "  {:<20} {:>6} {:>9} {:>6} {:>8} {:>9} {:>7}",
        "op", "calls", "s", "share", "GFLOP", "GFLOP/s", "% peak"
    );
    for (name, t) in ops {
        let s = t.seconds / runs as f64;
        let calls = t.dispatches / runs as u64;
        let gflop = t.flops as f64 / runs as f64 / 1e9;
        let rate = if t.flops > 0 {
            format!(
                "{:>9.1} {:>6.1}%",
                gflop / s,
                100.0 * gflop * 1e9 / s / peak
            )
        } else {
            format!("{:>9} {:>7}", "-", "-")
        };
        println!(
            "  {name:<20} {calls:>6} {s:>9.5} {:>5.1}% {gflop:>8.3} {rate}",
            100.0 * s / total
        );
    }
    total
}
