//! The CPU executor's convolutions at the models' shapes, at each SIMD level asked for
//! (`--levels`, default `native,portable`: its hand-written kernels against its GEMM path;
//! `native,avx2,portable` adds the AVX2 ones; `native,native:direct` times the Winograd form
//! of the K x 1 convs against their direct GEMM), side by side and
//! interleaved (this machine's speed drifts by tens of percent over seconds, so each round runs
//! both once, and the best and median of the rounds are reported with their ratio). The K x 1
//! convs run the same GEMM path on both (a direct K x 1 kernel lost to it, see
//! `src/backend/cpu/direct3d.rs`): their ratio is how far apart two runs of one code land.
//!
//! ```text
//! cargo bench --bench cpu_kernels -- [--rounds 15] [--only NAME] [--threads N] [--levels L[:direct],L]
//! ```
//!
//! Every case is first run at every level and checked against the f64 reference (relative
//! error 1e-5; a case off it stops the bench with exit 1 before any time is printed). The
//! image encoder's conv3 at 480x640 takes the reference about two minutes; `--only` picks
//! cases by name.

use std::time::Instant;

use mmgcn::HostTensor;
use mmgcn::backend::{Backend, BackendImpl, Cpu, CpuKernels, CpuTensor, Reference};
use mmgcn::ops::Activation;
use mmgcn::ops::conv::{Pointwise, Temporal};
use mmgcn::ops::volume::Conv3d;
use mmgcn_reference::ErrorStats;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One timed op: its inputs and how to run it on any executor.
struct Case {
    name: &'static str,
    x: Vec<usize>,
    w: Vec<usize>,
    op: Op,
}

#[derive(Clone, Copy)]
enum Op {
    Pointwise(Pointwise),
    Temporal(Temporal),
    Conv3d(Conv3d),
}

fn temporal(k: usize, dilation: usize, stride: usize) -> Op {
    Op::Temporal(Temporal {
        stride,
        dilation,
        padding: (k - 1) * dilation / 2,
        groups: 1,
        act: Activation::Relu,
    })
}

fn conv3d(k: [usize; 3], stride: [usize; 3]) -> Op {
    Op::Conv3d(Conv3d {
        stride,
        padding: k.map(|k| k / 2),
        act: Activation::Relu,
    })
}

fn case(name: &'static str, x: &[usize], w: &[usize], op: Op) -> Case {
    Case {
        name,
        x: x.to_vec(),
        w: w.to_vec(),
        op,
    }
}

fn cases() -> Vec<Case> {
    let v = 26;
    let pw = Op::Pointwise(Pointwise {
        t_stride: 1,
        act: Activation::Relu,
    });
    let t9 = temporal(9, 1, 1);
    let c333 = conv3d([3, 3, 3], [1, 1, 1]);
    let c377 = conv3d([3, 7, 7], [1, 3, 3]);
    vec![
        case("tfgcn_1x1_1024ch_T30", &[1, 1024, 30, v], &[1024, 1024], pw),
        case("tfgcn_1x1_768ch_T30", &[1, 768, 30, v], &[768, 768], pw),
        case("tfgcn_1x1_512ch_T120", &[1, 512, 120, v], &[512, 512], pw),
        case("tfgcn_1x1_64to192_T120", &[1, 64, 120, v], &[192, 64], pw),
        case("narrow_9x1_16ch_T120", &[1, 16, 120, v], &[16, 16, 9], t9),
        case("narrow_9x1_32ch_T120", &[1, 32, 120, v], &[32, 32, 9], t9),
        case("pgcn_9x1_64ch_T120", &[1, 64, 120, v], &[64, 64, 9], t9),
        case("pgcn_9x1_128ch_T60", &[1, 128, 60, v], &[128, 128, 9], t9),
        case("pgcn_9x1_256ch_T30", &[1, 256, 30, v], &[256, 256, 9], t9),
        case(
            "pgcn_9x1_128ch_stride2_T120",
            &[1, 128, 120, v],
            &[128, 128, 9],
            temporal(9, 1, 2),
        ),
        case(
            "tfgcn_5x1_dil3_16ch_T120",
            &[1, 16, 120, v],
            &[16, 16, 5],
            temporal(5, 3, 1),
        ),
        case(
            "mmgcn_inception_3x3x3_128to192",
            &[1, 128, 4, 14, 18],
            &[192, 128, 3, 3, 3],
            c333,
        ),
        case(
            "mmgcn_inception_5x5x5_32to96",
            &[1, 32, 4, 14, 18],
            &[96, 32, 5, 5, 5],
            conv3d([5, 5, 5], [1, 1, 1]),
        ),
        case(
            "mmgcn_conv1_480x640",
            &[1, 3, 4, 480, 640],
            &[64, 3, 3, 7, 7],
            c377,
        ),
        case(
            "mmgcn_conv3_80x107",
            &[1, 192, 4, 80, 107],
            &[192, 192, 3, 7, 7],
            c377,
        ),
    ]
}

/// Seeded values in [-0.5, 0.5) times `scale`.
fn filled(shape: &[usize], seed: u64, scale: f32) -> HostTensor {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    HostTensor::from_fn(shape.to_vec(), |_| r.random_range(-0.5f32..0.5) * scale)
}

/// The op of `case` on `b` (inputs uploaded by the caller), its output tensor.
fn run<B: Backend>(
    b: &B,
    case: &Case,
    x: &B::Tensor,
    w: &B::Tensor,
    bias: &B::Tensor,
) -> B::Tensor {
    match case.op {
        Op::Pointwise(p) => b.pointwise_conv(x, w, Some(bias), None, p),
        Op::Temporal(p) => b.temporal_conv(x, w, Some(bias), None, p),
        Op::Conv3d(p) => b.conv3d(x, w, Some(bias), p),
    }
    .unwrap_or_else(|e| panic!("{}: {e}", case.name))
}

/// Multiply-adds x 2 of the case's output.
fn flops(case: &Case, out: &[usize]) -> f64 {
    let per_output: usize = case.w[1..].iter().product();
    2.0 * (out.iter().product::<usize>() * per_output) as f64
}

/// The command line: rounds, a case filter, and the executors (one per `--levels` entry).
struct Args {
    rounds: usize,
    only: Option<String>,
    levels: Vec<String>,
    executors: Vec<Cpu>,
}

fn parse_args() -> Args {
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1).cloned())
    };
    let rounds: usize = value("--rounds").map_or(15, |v| v.parse().expect("--rounds N"));
    let cpu = match value("--threads") {
        Some(t) => Cpu::with_threads(t.parse().expect("--threads N")).expect("threads"),
        None => Cpu::new(),
    };
    let levels: Vec<String> = value("--levels")
        .unwrap_or_else(|| "widest,portable".into())
        .split(',')
        .map(str::to_string)
        .collect();
    // A level with `:direct` runs its K x 1 convs without the Winograd form.
    let executors = levels
        .iter()
        .map(|l| {
            let (level, form) = l.split_once(':').unwrap_or((l, ""));
            let level =
                CpuKernels::parse(level).expect("--levels: widest, avx512, avx2 or portable");
            let winograd = match form {
                "" => true,
                "direct" => false,
                other => panic!("--levels: `:{other}` is not `:direct`"),
            };
            cpu.clone().with_cpu_kernels(level).with_winograd(winograd)
        })
        .collect();
    Args {
        rounds,
        only: value("--only"),
        levels,
        executors,
    }
}

/// The table's header: best / median per level, then each level's median over the last's.
fn print_header(levels: &[String]) {
    let last = levels.last().expect("a level");
    let heads: Vec<String> = levels
        .iter()
        .map(|l| format!("{l} best / median"))
        .collect();
    let ratio_heads: Vec<String> = levels[..levels.len() - 1]
        .iter()
        .map(|l| format!("{l} / {last} (median)"))
        .collect();
    println!(
        "| case | GFLOP | {} | {} |",
        heads.join(" | "),
        ratio_heads.join(" | ")
    );
    println!(
        "|---|---|{}",
        "---|".repeat(heads.len() + ratio_heads.len())
    );
}

/// The case's reference output; exits (nothing timed) unless every executor agrees with it.
fn check_case(
    case: &Case,
    executors: &[Cpu],
    inputs: &[[CpuTensor; 3]],
    host: &[HostTensor; 3],
) -> HostTensor {
    let up: Vec<_> = host.iter().map(|t| Reference.upload(t).unwrap()).collect();
    let want = Reference
        .download(&run(&Reference, case, &up[0], &up[1], &up[2]))
        .unwrap();
    for (b, [xb, wb, bb]) in executors.iter().zip(inputs) {
        let got = b.download(&run(b, case, xb, wb, bb)).unwrap();
        let e = ErrorStats::between(got.data(), want.data());
        if !(e.rel <= 1e-5 && e.non_finite == 0) {
            eprintln!(
                "{} on {}: WRONG against the reference: {e}; not timed",
                case.name,
                b.describe()
            );
            std::process::exit(1);
        }
    }
    want
}

/// Each executor's (best, median) seconds over `rounds` interleaved runs.
fn time_case(
    case: &Case,
    executors: &[Cpu],
    inputs: &[[CpuTensor; 3]],
    rounds: usize,
) -> Vec<(f64, f64)> {
    let mut times = vec![Vec::new(); executors.len()];
    for _ in 0..rounds {
        for (i, (b, [xb, wb, bb])) in executors.iter().zip(inputs).enumerate() {
            let t0 = Instant::now();
            let y = run(b, case, xb, wb, bb);
            times[i].push(t0.elapsed().as_secs_f64());
            drop(y);
        }
    }
    times
        .iter_mut()
        .map(|v| {
            v.sort_by(f64::total_cmp);
            (v[0], v[v.len() / 2])
        })
        .collect()
}

fn main() {
    let args = parse_args();
    let names: Vec<String> = args.executors.iter().map(|e| e.describe()).collect();
    println!("executors: {}", names.join(" / "));
    print_header(&args.levels);
    for case in cases() {
        if args
            .only
            .as_ref()
            .is_some_and(|o| !case.name.contains(o.as_str()))
        {
            continue;
        }
        let fan: usize = case.w[1..].iter().product();
        let host = [
            filled(&case.x, 1, 2.0),
            filled(&case.w, 2, 2.0 / (fan as f32).sqrt()),
            filled(&[case.w[0]], 3, 1.0),
        ];
        let inputs: Vec<[CpuTensor; 3]> = args
            .executors
            .iter()
            .map(|b| host.clone().map(|t| b.upload(&t).unwrap()))
            .collect();
        let want = check_case(&case, &args.executors, &inputs, &host);
        let times = time_case(&case, &args.executors, &inputs, args.rounds);
        let gf = flops(&case, want.shape()) / 1e9;
        let cells: Vec<String> = times
            .iter()
            .map(|(b, m)| format!("{:.2} / {:.2} ms ({:.0} GFLOP/s)", b * 1e3, m * 1e3, gf / m))
            .collect();
        let last = times.last().expect("a level").1;
        let ratios: Vec<String> = times[..times.len() - 1]
            .iter()
            .map(|(_, m)| format!("{:.2}x", m / last))
            .collect();
        println!(
            "| {} | {gf:.2} | {} | {} |",
            case.name,
            cells.join(" | "),
            ratios.join(" | ")
        );
    }
}
