//! `mmgcn check`: every kernel family at the models' sizes on the chosen device, against the
//! CPU reference, with timings. The quickest way to see that a new adapter computes right.

use std::process::ExitCode;
use std::time::Instant;

use mmgcn::backend::{Backend, Reference};
use mmgcn::device::Precision;
use mmgcn::ops::Activation;
use mmgcn::ops::conv::{Pointwise, Temporal};
use mmgcn::ops::encoding::Sinusoidal;
use mmgcn::ops::pool::MaxPool;
use mmgcn::ops::volume::Conv3d;
use mmgcn::{ErrorStats, HostTensor};

use crate::{DeviceArgs, Opened, with_backend};

/// A deterministic pseudo-random tensor in [-scale, scale).
fn seeded(shape: &[usize], seed: u64, scale: f32) -> HostTensor {
    HostTensor::seeded_uniform(shape.to_vec(), seed, scale)
}

struct Case {
    name: &'static str,
    /// FLOPs of one run (0 when not meaningful).
    flops: f64,
    /// Max-abs tolerance relative to max |reference| (at least 1), and relative tolerance.
    tol: f64,
    inputs: Vec<HostTensor>,
    op: Op,
}

/// What a case runs on its inputs.
#[derive(Clone, Copy)]
enum Op {
    Conv(Conv),
    Affine,
    Encode(Sinusoidal),
    Graph(GraphOp),
}

impl Case {
    fn run(&self, r: &dyn Runner) -> mmgcn::Result<HostTensor> {
        let i = &self.inputs;
        match self.op {
            Op::Conv(kind) => r.conv(&i[0], &i[1], &i[2], kind),
            Op::Affine => r.affine(&i[0], &i[1], &i[2], &i[3]),
            Op::Encode(p) => r.encode(&i[0], p),
            Op::Graph(op) => r.graph(i, op),
        }
    }
}

/// The two conv kernels the check table runs.
#[derive(Clone, Copy)]
enum Conv {
    Pointwise(Pointwise),
    Temporal(Temporal),
    Volume(Conv3d),
}

/// Object-safe face of a backend for the check table: upload, run, download in one go.
trait Runner {
    fn conv(
        &self,
        x: &HostTensor,
        w: &HostTensor,
        b: &HostTensor,
        kind: Conv,
    ) -> mmgcn::Result<HostTensor>;
    fn affine(
        &self,
        x: &HostTensor,
        m: &HostTensor,
        s: &HostTensor,
        b: &HostTensor,
    ) -> mmgcn::Result<HostTensor>;
    fn encode(&self, x: &HostTensor, p: Sinusoidal) -> mmgcn::Result<HostTensor>;
    fn graph(&self, i: &[HostTensor], op: GraphOp) -> mmgcn::Result<HostTensor>;
}

/// The graph-convolution and pooling kernels the check table runs.
#[derive(Clone, Copy)]
enum GraphOp {
    Attention,
    Aggregate,
    CtrRelation,
    CtrAggregate,
    MaxPool,
    AvgPool(usize, usize),
}

impl<B: Backend> Runner for B {
    fn conv(
        &self,
        x: &HostTensor,
        w: &HostTensor,
        b: &HostTensor,
        kind: Conv,
    ) -> mmgcn::Result<HostTensor> {
        let (x, w, b) = (self.upload(x)?, self.upload(w)?, self.upload(b)?);
        let y = match kind {
            Conv::Pointwise(p) => self.pointwise_conv(&x, &w, Some(&b), None, p)?,
            Conv::Temporal(p) => self.temporal_conv(&x, &w, Some(&b), None, p)?,
            Conv::Volume(p) => self.conv3d(&x, &w, Some(&b), p)?,
        };
        self.download(&y)
    }
    fn affine(
        &self,
        x: &HostTensor,
        m: &HostTensor,
        s: &HostTensor,
        b: &HostTensor,
    ) -> mmgcn::Result<HostTensor> {
        let y = self.channel_affine(
            &self.upload(x)?,
            &self.upload(m)?,
            &self.upload(s)?,
            &self.upload(b)?,
            Activation::None,
        )?;
        self.download(&y)
    }
    fn encode(&self, x: &HostTensor, p: Sinusoidal) -> mmgcn::Result<HostTensor> {
        // f32 whatever the executor stores, as the models upload them (the argument needs it).
        let scales = self.upload_f32(&p.scales(x.shape()[1]))?;
        let y = self.sinusoidal_encoding(&self.upload_f32(x)?, &scales, p)?;
        self.download(&y)
    }
    fn graph(&self, i: &[HostTensor], op: GraphOp) -> mmgcn::Result<HostTensor> {
        let t = i
            .iter()
            .map(|h| self.upload(h))
            .collect::<mmgcn::Result<Vec<_>>>()?;
        let y = match op {
            GraphOp::Attention => self.pgcn_attention(&t[0], &t[1], &t[2])?,
            GraphOp::Aggregate => self.graph_aggregate(&t[0], &t[1])?,
            GraphOp::CtrRelation => self.ctr_relation(&t[0], 3)?,
            GraphOp::CtrAggregate => {
                self.ctr_aggregate(&t[0], &t[1], &t[2], &t[3], Some(&t[4]), Activation::Relu)?
            }
            GraphOp::MaxPool => self.max_pool_temporal(
                &t[0],
                Some((&t[1], &t[2])),
                MaxPool {
                    kernel: 3,
                    stride: 2,
                    padding: 1,
                },
            )?,
            GraphOp::AvgPool(ot, ov) => self.adaptive_avg_pool(&t[0], ot, ov)?,
        };
        self.download(&y)
    }
}

fn cases() -> Vec<Case> {
    let mut cases = conv_cases();
    cases.extend(graph_and_elementwise_cases());
    cases
}

/// A conv case: x, w and bias seeded (seed, seed + 1, seed + 2) with w scaled to keep the
/// outputs near 1; FLOPs 2 x outputs x Cin x taps.
fn conv_case(name: &'static str, x: &[usize], w: &[usize], seed: u64, kind: Conv) -> Case {
    let fan: usize = w[1..].iter().product();
    let outputs = match kind {
        Conv::Volume(_) => 0,
        _ => w[0] * x[2] * x[3],
    };
    Case {
        name,
        flops: 2.0 * (outputs * fan) as f64,
        tol: 1e-5,
        inputs: vec![
            seeded(x, seed, 1.0),
            seeded(w, seed + 1, (1.0 / fan as f32).sqrt()),
            seeded(&[w[0]], seed + 2, 0.1),
        ],
        op: Op::Conv(kind),
    }
}

/// Pointwise, temporal and 3-D convolutions at the models' hot shapes.
fn conv_cases() -> Vec<Case> {
    let pointwise = Conv::Pointwise(Pointwise {
        t_stride: 1,
        act: Activation::Relu,
    });
    let temporal = |dilation, padding, act| {
        Conv::Temporal(Temporal {
            dilation,
            padding,
            act,
            ..Default::default()
        })
    };
    let pw = "pointwise_conv 64->64, T*V = 120*26";
    let mut conv3d = conv_case(
        // The image encoder's conv3 at 480x640 (Cin 192, 3x7x7 stride (1,3,3)), one frame,
        // at a quarter of its width (48 -> 48) to keep the reference quick.
        "conv3d 3x7x7 s(1,3,3) 48->48, 1 x 80x107 frame",
        &[1, 48, 1, 80, 107],
        &[48, 48, 3, 7, 7],
        29,
        Conv::Volume(Conv3d {
            stride: [1, 3, 3],
            padding: [1, 3, 3],
            act: Activation::Relu,
        }),
    );
    conv3d.flops = 2.0 * (48 * 48 * 147 * 27 * 36) as f64;
    vec![
        conv_case(pw, &[1, 64, 120, 26], &[64, 64], 1, pointwise),
        conv_case(
            "pointwise_conv 256->512, T*V = 30*26",
            &[1, 256, 30, 26],
            &[512, 256],
            1,
            pointwise,
        ),
        conv_case(
            "temporal_conv 9x1 64->64, T*V = 120*26",
            &[1, 64, 120, 26],
            &[64, 64, 9],
            4,
            temporal(1, 4, Activation::Relu),
        ),
        conv_case(
            "temporal_conv 5x1 dilation 9, 16->16, T*V = 120*26",
            &[1, 16, 120, 26],
            &[16, 16, 5],
            7,
            temporal(9, 18, Activation::None),
        ),
        conv3d,
    ]
}

/// A case of seeded inputs, each (shape, seed, scale).
fn case(name: &'static str, flops: f64, tol: f64, inputs: &[(&[usize], u64, f32)], op: Op) -> Case {
    Case {
        name,
        flops,
        tol,
        inputs: inputs
            .iter()
            .map(|&(shape, seed, scale)| seeded(shape, seed, scale))
            .collect(),
        op,
    }
}

/// The elementwise, encoding, graph and pooling ops at the models' shapes.
fn graph_and_elementwise_cases() -> Vec<Case> {
    vec![
        case(
            "channel_affine (data_bn), 3 x 26 params, T = 120",
            0.0,
            1e-6,
            &[
                (&[1, 3, 120, 26], 10, 900.0),
                (&[3, 26], 14, 900.0),
                (&[3, 26], 11, 0.01),
                (&[3, 26], 12, 1.0),
            ],
            Op::Affine,
        ),
        case(
            "sinusoidal_encoding 3 -> 384, T*V = 120*26",
            0.0,
            2e-6,
            &[(&[1, 3, 120, 26], 13, 4.0)],
            Op::Encode(Sinusoidal::default()),
        ),
        case(
            "pgcn_attention 3 subsets, Ce = 16, T*V = 120*26",
            2.0 * (3 * 26 * 26 * 16 * 120) as f64,
            1e-5,
            &[
                (&[1, 96, 120, 26], 14, 2.0),
                (&[3], 15, 2.0),
                (&[3, 26, 26], 16, 0.5),
            ],
            Op::Graph(GraphOp::Attention),
        ),
        case(
            "graph_aggregate 3 subsets, C = 64, T*V = 120*26",
            2.0 * (3 * 64 * 120 * 26 * 26) as f64,
            1e-5,
            &[(&[1, 64, 120, 26], 17, 1.0), (&[1, 3, 26, 26], 18, 1.0)],
            Op::Graph(GraphOp::Aggregate),
        ),
        case(
            "ctr_relation 3 subsets, R = 32, V = 26",
            0.0,
            1e-6,
            &[(&[1, 192, 1, 26], 19, 3.0)],
            Op::Graph(GraphOp::CtrRelation),
        ),
        case(
            "ctr_aggregate 3 subsets, C = 64, T*V = 120*26",
            2.0 * (3 * 64 * 120 * 26 * 26) as f64,
            1e-5,
            &[
                (&[1, 192, 120, 26], 20, 1.0),
                (&[1, 192, 1, 676], 21, 0.5),
                (&[3, 26, 26], 22, 0.5),
                (&[64], 23, 0.5),
                (&[1, 64, 120, 26], 24, 1.0),
            ],
            Op::Graph(GraphOp::CtrAggregate),
        ),
        case(
            "max_pool_temporal 3x1 stride 2 + BN, C = 32, T = 120",
            0.0,
            1e-6,
            &[
                (&[1, 32, 120, 26], 25, 2.0),
                (&[32], 26, 1.5),
                (&[32], 27, 0.5),
            ],
            Op::Graph(GraphOp::MaxPool),
        ),
        case(
            "adaptive_avg_pool (30, 26) -> (5, 26), C = 512",
            0.0,
            1e-6,
            &[(&[1, 512, 30, 26], 28, 2.0)],
            Op::Graph(GraphOp::AvgPool(5, 26)),
        ),
    ]
}

#[derive(clap::Args)]
pub struct CheckArgs {
    #[command(flatten)]
    device: DeviceArgs,
    /// Scale every kernel's tolerance by this (below 1 is stricter; 0 accepts only exact
    /// results, which f32 kernels against the f64 reference do not give).
    #[arg(long, value_name = "F", default_value_t = 1.0, value_parser = non_negative)]
    tolerance_scale: f64,
}

fn non_negative(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v >= 0.0 && v.is_finite() => Ok(v),
        _ => Err(format!("expected a finite number >= 0, found {s:?}")),
    }
}

/// A kernel's relative tolerance on an executor that stores f16: what is left once the inputs
/// are ones f16 holds exactly is the rounding of what the kernel stores (at most 4.9e-4 of the
/// largest output per store, and a reduction split over dispatches stores a partial sum per
/// dispatch): four such roundings.
const F16_KERNEL_REL: f64 = 2e-3;

pub fn run(args: &CheckArgs) -> mmgcn::Result<ExitCode> {
    let (opened, said) = args.device.open()?;
    let runner: &dyn Runner = with_backend!(&opened, b => b);
    match &opened {
        Opened::Reference(_) => println!("device: {said} (results are the reference itself)"),
        Opened::Gpu(g) => {
            let ctx = g.context();
            println!("device: {said}");
            crate::print_kernels(ctx);
        }
        Opened::Cpu(_) => println!("device: {said}"),
    }
    let f16 = opened.precision() == Precision::F16;
    let mut failed = 0;
    for mut case in cases() {
        if f16 {
            case.inputs = case
                .inputs
                .iter()
                .map(|x| HostTensor::new(x.shape().to_vec(), Precision::F16.round(x.data())))
                .collect();
            case.tol = case.tol.max(F16_KERNEL_REL);
        }
        let want = case.run(&Reference)?;
        let started = Instant::now();
        let got = case.run(runner)?; // first run: compiles the pipeline
        let cold = started.elapsed();
        let reps = 3;
        let started = Instant::now();
        for _ in 0..reps {
            case.run(runner)?;
        }
        let warm = started.elapsed().as_secs_f64() / reps as f64;
        let e = ErrorStats::between(got.data(), want.data());
        let tol = case.tol * args.tolerance_scale;
        let ok = e.max_abs <= tol * e.ref_max_abs.max(1.0) && e.rel <= tol && e.non_finite == 0;
        failed += usize::from(!ok);
        let rate = if case.flops > 0.0 {
            format!(
                ", {:.2} GFLOP/s incl. upload and readback",
                case.flops / warm / 1e9
            )
        } else {
            String::new()
        };
        println!(
            "{} {:<52} max abs {:.2e}, rel {:.2e}; {:.1} ms (first {:.1} ms){rate}",
            if ok { "ok  " } else { "FAIL" },
            case.name,
            e.max_abs,
            e.rel,
            warm * 1e3,
            cold.as_secs_f64() * 1e3
        );
    }
    if failed > 0 {
        println!("{failed} kernel(s) outside tolerance");
        return Ok(ExitCode::FAILURE);
    }
    println!("all kernels within tolerance of the reference");
    Ok(ExitCode::SUCCESS)
}
