//! Measuring a call's candidates on a context: each is run once and checked against the f64
//! reference on that shape (a candidate that disagrees is never chosen), then timed: GPU
//! timestamps where the adapter has them, the wall clock otherwise; a warm-up, then the
//! median of several runs.

use std::time::Instant;

use mmgcn_reference::HostTensor;

use super::super::Gpu;
use super::call::TunedCall;
use super::candidates::{Candidate, default_candidate};
use crate::ErrorStats;
use crate::backend::{Backend, BackendImpl, Reference};
use crate::device::Precision;
use crate::error::Result;
use crate::gpu_tensor::GpuTensor;
use crate::parity::Bound;

/// How a measurement is timed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Timer {
    /// GPU timestamps at each dispatch's start and end (`TIMESTAMP_QUERY`).
    Timestamps,
    /// The host's clock around a submit and a wait, per run.
    WallClock,
}

impl Timer {
    /// GPU timestamps where the adapter has them, except on CPU adapters: there they time
    /// the dispatch alone, not what its workgroups cost around it, and choices by them made
    /// TFGCN slower on lavapipe (0.97x the rule's forward, T = 48) where the wall clock's made
    /// it faster (1.09x).
    pub fn default_on(ctx: &crate::device::Context) -> Self {
        if ctx.has_timestamps() && ctx.adapter().device_type != wgpu::DeviceType::Cpu {
            Self::Timestamps
        } else {
            Self::WallClock
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Timestamps => "GPU timestamps",
            Self::WallClock => "wall clock",
        }
    }
}

/// How many runs, and which timer (None: [`Timer::default_on`]).
#[derive(Clone, Copy, Debug)]
pub struct TuneOptions {
    pub warmup: usize,
    pub runs: usize,
    pub timer: Option<Timer>,
}

impl Default for TuneOptions {
    fn default() -> Self {
        Self {
            warmup: 1,
            runs: 5,
            timer: None,
        }
    }
}

/// What became of one candidate.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// Right on the check, and its median time.
    Timed { seconds: f64, rel: f64 },
    /// Beyond the bound against the reference: never chosen.
    Wrong { rel: f64, max_abs: f64, bound: f64 },
    /// It could not run (beyond a limit, a device error): never chosen.
    Failed(String),
}

/// One candidate and its outcome.
#[derive(Clone, Debug, PartialEq)]
pub struct Trial {
    pub candidate: Candidate,
    pub outcome: Outcome,
}

/// One call measured: every candidate's outcome, the rule's default and the winner (the
/// fastest right candidate; None when none was right).
#[derive(Clone, Debug)]
pub struct Measured {
    pub call: TunedCall,
    pub default: Candidate,
    pub trials: Vec<Trial>,
    pub winner: Option<Candidate>,
    pub timer: Timer,
}

impl Measured {
    /// The median seconds of `c`, when it was timed.
    pub fn seconds_of(&self, c: Candidate) -> Option<f64> {
        self.trials.iter().find_map(|t| match t.outcome {
            Outcome::Timed { seconds, .. } if t.candidate == c => Some(seconds),
            _ => None,
        })
    }

    /// The default's time over the winner's.
    pub fn speedup(&self) -> Option<f64> {
        Some(self.seconds_of(self.default)? / self.seconds_of(self.winner?)?)
    }
}

/// The bound a candidate's output is held to against the f64 reference on one op: f32
/// sums of up to tens of thousands of terms round to ~1e-6 relative (the two-level sums),
/// so 1e-4 leaves room and still refuses any kernel that drops or repeats a term (~1e-2 and
/// up); f16 storage rounds x and y to 2^-11 each, ~1e-3 together, held to 4e-3.
pub fn check_bound(precision: Precision) -> Bound {
    Bound::Relative {
        rel: match precision {
            Precision::F32 => 1e-4,
            Precision::F16 => 4e-3,
        },
    }
}

/// A call's seeded inputs, and the f64 reference on its checked samples
/// ([`TunedCall::checked_samples`]): what every candidate is held to. The same for every
/// family and precision, so it can be computed once (and for many calls at once).
#[derive(Clone, Debug)]
pub struct Reference64 {
    host: Vec<HostTensor>,
    samples: Vec<usize>,
    want: HostTensor<f64>,
}

/// The reference for `call`.
pub fn reference_of(call: &TunedCall) -> Result<Reference64> {
    let host = call.inputs(0x7u64 ^ call.depth() as u64);
    let samples = call.checked_samples();
    let (narrow, narrow_host) = call.narrowed(&host, &samples);
    let want = narrow.run(&Reference, &narrow.upload(&Reference, &narrow_host)?)?;
    Ok(Reference64 {
        host,
        samples,
        want,
    })
}

/// Measures each of `list` that fits the adapter's limits on `gpu`'s context, each run as
/// given (a test passes a wrong one, to see it refused).
pub fn measure_with(
    gpu: &Gpu,
    call: &TunedCall,
    list: &[Candidate],
    options: TuneOptions,
) -> Result<Measured> {
    measure_against(gpu, call, &reference_of(call)?, list, options)
}

/// [`measure_with`] against a reference computed beforehand ([`reference_of`] of `call`).
pub fn measure_against(
    gpu: &Gpu,
    call: &TunedCall,
    reference: &Reference64,
    list: &[Candidate],
    options: TuneOptions,
) -> Result<Measured> {
    let ctx = gpu.context();
    let gemm = super::super::coop::gemm(ctx);
    let host = &reference.host;
    let want = (reference.samples.as_slice(), &reference.want);
    let timer = options.timer.unwrap_or_else(|| Timer::default_on(ctx));
    let bound = check_bound(gpu.precision());
    let trials = list
        .iter()
        .copied()
        .filter(|c| c.fits_limits(ctx.limits()))
        .map(|candidate| {
            let forced = gpu.with_candidate(candidate);
            let outcome = trial(&forced, call, host, want, &bound, (options, timer))
                .unwrap_or_else(|e| Outcome::Failed(e.to_string()));
            Trial { candidate, outcome }
        })
        .collect::<Vec<_>>();
    let winner = trials
        .iter()
        .filter_map(|t| match t.outcome {
            Outcome::Timed { seconds, .. } => Some((seconds, t.candidate)),
            _ => None,
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, c)| c);
    Ok(Measured {
        call: call.clone(),
        default: default_candidate(gemm, call),
        trials,
        winner,
        timer,
    })
}

/// One candidate: checked, then timed.
fn trial(
    gpu: &Gpu,
    call: &TunedCall,
    host: &[HostTensor],
    (samples, want): (&[usize], &HostTensor<f64>),
    bound: &Bound,
    (options, timer): (TuneOptions, Timer),
) -> Result<Outcome> {
    let inputs = upload(gpu, host)?;
    let got = gpu.download(&call.run(gpu, &inputs)?)?;
    let got = super::call::batch_entries(&got, samples);
    let e = ErrorStats::between(got.data(), want.data());
    if bound.excess(&e).is_some() {
        let rel = match bound {
            Bound::Relative { rel } => *rel,
            Bound::Golden { torch, ratio } => torch * ratio,
        };
        return Ok(Outcome::Wrong {
            rel: e.rel,
            max_abs: e.max_abs,
            bound: rel,
        });
    }
    for _ in 0..options.warmup {
        call.run(gpu, &inputs)?;
    }
    let runs = options.runs.max(1);
    let mut times = match timer {
        Timer::Timestamps => timestamped(gpu, call, &inputs, runs)?,
        Timer::WallClock => wall_clock(gpu, call, &inputs, runs)?,
    };
    times.sort_by(f64::total_cmp);
    Ok(Outcome::Timed {
        seconds: times[times.len() / 2],
        rel: e.rel,
    })
}

/// x (and the residual) in the context's precision, w and the bias in f32, as a model
/// keeps them.
fn upload(gpu: &Gpu, host: &[HostTensor]) -> Result<Vec<GpuTensor>> {
    host.iter()
        .enumerate()
        .map(|(i, t)| match i {
            1 | 2 => gpu.upload_f32(t),
            _ => gpu.upload(t),
        })
        .collect()
}

/// Each run's GPU time: the sum of its dispatches' timestamps.
fn timestamped(gpu: &Gpu, call: &TunedCall, inputs: &[GpuTensor], runs: usize) -> Result<Vec<f64>> {
    let ctx = gpu.context();
    // Room for a split reduction's several dispatches a run.
    ctx.start_timestamps(64 * runs as u32)?;
    for _ in 0..runs {
        call.run(gpu, inputs)?;
    }
    let each = ctx.finish_timestamps()?;
    let per_run = (each.len() / runs).max(1);
    Ok(each.chunks(per_run).map(|c| c.iter().sum()).collect())
}

/// Each run's wall time from its recording to the end of its wait.
fn wall_clock(gpu: &Gpu, call: &TunedCall, inputs: &[GpuTensor], runs: usize) -> Result<Vec<f64>> {
    let ctx = gpu.context();
    ctx.wait()?;
    (0..runs)
        .map(|_| {
            let t0 = Instant::now();
            call.run(gpu, inputs)?;
            ctx.wait()?;
            Ok(t0.elapsed().as_secs_f64())
        })
        .collect()
}
