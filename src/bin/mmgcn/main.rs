//! The `mmgcn` command line.

mod bench;
mod check;
mod eval;
mod forward;
mod info;
mod kernels;
mod progress;
mod robustness;
mod scenes;
mod segment;
mod segmented;
mod timeline;
mod tune;

use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use mmgcn::backend::CpuKernels;
pub use mmgcn::backend::{Executor, Opened};
use mmgcn::device::{
    AdapterChoice, Context, DeviceOptions, KernelChoice, KernelFamily, LimitCeiling, Precision,
};
pub use mmgcn::with_backend;

#[derive(Parser)]
#[command(
    name = "mmgcn",
    version,
    about = "WGSL kernels for PGCN / TFGCN / MMGCN action segmentation, through wgpu"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// No progress bars (they are drawn on stderr only where it is a terminal).
    #[arg(long, short, global = true)]
    quiet: bool,
}

#[derive(Subcommand)]
enum Command {
    /// List the adapters, say which one is chosen and why, with its features and limits; with
    /// --weights, load and validate a checkpoint instead (no forward is run).
    Info(InfoArgs),
    /// Run every kernel on the chosen device against the CPU reference on seeded inputs at
    /// the models' sizes; print errors and throughput. Exits 1 if any kernel is off.
    Check(check::CheckArgs),
    /// Run a checkpoint on a safetensors input (`motion` (N, C, T, V, 1)) and write `logits`
    /// (N, classes, T); prints the device, the time taken and the device memory held. With
    /// --debug, compare every layer with the CPU reference instead.
    Forward(forward::ForwardArgs),
    /// Time whole models on the chosen device with seeded full-width weights and inputs (no
    /// file needed), every cell first checked against the f64 reference; optionally PyTorch
    /// beside it. Exits 1 if any cell is off or failed.
    Bench(bench::BenchArgs),
    /// Score predicted label sequences against the truth: accuracy, macro / weighted F1,
    /// segmental F1@{10,25,50} and edit, in the standard (MS-TCN) or the authors' definition.
    Eval(eval::EvalArgs),
    /// Segment sequences (the authors' JSON, npz, npy or safetensors): per-frame labels as segments,
    /// JSON, a timeline plot, and metrics when the input has ground truth. With no arguments,
    /// the built-in demo sequence.
    Segment(segment::SegmentArgs),
    /// The paper's robustness experiment: remove a fraction of the nodes of every frame at
    /// random (seeded) and report accuracy and F1@50 per fraction, as a table and a plot.
    Robustness(robustness::RobustnessArgs),
    /// Generate labelled synthetic scenes (seeded): training windows as the authors' npz and
    /// whole sequences as the authors' JSON, for `training/` and for evaluation.
    Scenes(scenes::ScenesArgs),
    /// With --compile: create every pipeline the models use on a wgpu adapter (both kernel
    /// families, f32 and f16, at the models' shapes), each named on stderr before the driver
    /// compiles it, for a driver's statistics to be read against (benches/gpu/isa.sh).
    Kernels(kernels::KernelsArgs),
    /// Measure the tunable kernels' tile candidates at the models' shapes on a wgpu adapter,
    /// each checked against the f64 reference first (one that disagrees is never chosen);
    /// keep the fastest in the tuning cache, and time each model with the rule's tiles
    /// against the tuned ones.
    Tune(tune::TuneArgs),
}

/// Where to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DeviceKind {
    /// A hardware GPU when there is one (discrete > integrated > other), else the native CPU
    /// executor.
    Auto,
    /// A hardware adapter, or an error.
    Gpu,
    /// The CPU fallback adapter (Mesa's lavapipe).
    Fallback,
    /// The native CPU executor: f32, SIMD GEMMs, all cores (no wgpu).
    Cpu,
    /// The Rust reference executor: f64 loops, one thread, the validator (no wgpu).
    Reference,
}

#[derive(clap::Args)]
pub struct InfoArgs {
    #[command(flatten)]
    device: DeviceArgs,
    /// A safetensors checkpoint under the authors' state-dict names: print the model it holds,
    /// its widths, parameter count and dtypes, or every problem (missing, misshapen, unused
    /// names) and exit 1.
    #[arg(long, value_name = "FILE")]
    weights: Option<std::path::PathBuf>,
    #[command(flatten)]
    graph: GraphArg,
}

/// The layout of a checkpoint that carries none (`--graph`).
#[derive(clap::Args)]
pub struct GraphArg {
    /// The checkpoint's layout when it carries none (the authors' own, converted): a built-in
    /// name (bimacs, ikea, humanoid) or a layout JSON file (docs/layouts.md). Checkpoints exported by
    /// `training/export.py` carry theirs; without either, bimacs.
    #[arg(long = "graph", value_name = "NAME|FILE")]
    pub graph: Option<String>,
}

impl GraphArg {
    pub fn layout(&self) -> mmgcn::Result<Option<mmgcn::layout::Layout>> {
        self.graph
            .as_deref()
            .map(mmgcn::layout::Layout::parse)
            .transpose()
    }
}

#[derive(clap::Args)]
pub struct DeviceArgs {
    /// auto: with a hardware GPU, the faster of it and the native CPU executor on the loaded
    /// model (measured once, then cached), else the native CPU executor; gpu: a hardware
    /// adapter or an error; fallback: the CPU fallback adapter (lavapipe); cpu: the native CPU executor;
    /// reference: the f64 reference executor.
    #[arg(long, value_enum, default_value_t = DeviceKind::Auto)]
    device: DeviceKind,
    /// Pick the adapter whose name contains this (case-insensitive); overrides --device
    /// auto|gpu|fallback. Also read from MMGCN_ADAPTER.
    #[arg(long, env = "MMGCN_ADAPTER")]
    adapter: Option<String>,
    /// Threads of the native CPU executor, 1 to 1024 (default: every core, or
    /// RAYON_NUM_THREADS).
    #[arg(long, value_name = "N", value_parser = parse_threads)]
    threads: Option<usize>,
    /// The WGSL kernel family a wgpu adapter runs: auto (blocked on CPU adapters such as
    /// lavapipe, tiled on every other), tiled (workgroup-memory tiles, for SIMT GPUs) or
    /// blocked (register blocks, no workgroup memory). `gpu` and `cpu`, the old names of
    /// tiled and blocked, are still read for one release. Also read from MMGCN_KERNELS.
    #[arg(long, value_enum, env = "MMGCN_KERNELS", default_value_t = KernelsArg::Auto)]
    kernels: KernelsArg,
    /// How a wgpu adapter stores weights and activations: f32, or f16 (half the memory
    /// traffic, f32 arithmetic; needs the adapter's SHADER_F16 feature, and an error says so
    /// where it is missing). Also read from MMGCN_PRECISION.
    #[arg(long, value_enum, env = "MMGCN_PRECISION", default_value_t = PrecisionArg::F32)]
    precision: PrecisionArg,
    /// The limits a wgpu adapter's device is opened with: adapter (its own) or h100 (no
    /// higher than an NVIDIA H100's: 48 KiB workgroup memory, 1024 invocations), so that a
    /// kernel beyond them fails here as it would there. Also read from MMGCN_LIMITS.
    #[arg(long, value_enum, env = "MMGCN_LIMITS", default_value_t = LimitsArg::Adapter)]
    limits: LimitsArg,
    /// The native CPU executor's hand-written SIMD kernels: native (the widest this CPU
    /// has), avx512, avx2 (AVX2 + FMA) or portable (none: GEMMs and plain loops); a level
    /// the CPU lacks comes down to the widest it has. Also read from MMGCN_CPU_KERNELS.
    #[arg(long, value_enum, env = "MMGCN_CPU_KERNELS", value_name = "LEVEL")]
    cpu_kernels: Option<CpuKernelsArg>,
}

/// `--cpu-kernels`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CpuKernelsArg {
    /// The widest level this CPU has ("native" and "auto": the old spellings).
    #[value(alias = "native", alias = "auto")]
    Widest,
    #[value(alias = "avx-512")]
    Avx512,
    Avx2,
    Portable,
}

impl From<CpuKernelsArg> for CpuKernels {
    fn from(k: CpuKernelsArg) -> Self {
        match k {
            CpuKernelsArg::Widest => CpuKernels::Widest,
            CpuKernelsArg::Avx512 => CpuKernels::Avx512,
            CpuKernelsArg::Avx2 => CpuKernels::Avx2,
            CpuKernelsArg::Portable => CpuKernels::Portable,
        }
    }
}

/// `--precision`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PrecisionArg {
    F32,
    F16,
}

impl From<PrecisionArg> for Precision {
    fn from(p: PrecisionArg) -> Self {
        match p {
            PrecisionArg::F32 => Precision::F32,
            PrecisionArg::F16 => Precision::F16,
        }
    }
}

/// `--limits`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LimitsArg {
    Adapter,
    H100,
}

impl From<LimitsArg> for LimitCeiling {
    fn from(l: LimitsArg) -> Self {
        match l {
            LimitsArg::Adapter => LimitCeiling::Adapter,
            LimitsArg::H100 => LimitCeiling::H100,
        }
    }
}

/// `--kernels`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum KernelsArg {
    Auto,
    #[value(alias = "gpu")]
    Tiled,
    #[value(alias = "cpu")]
    Blocked,
    /// Cooperative matrices (tensor cores) for the convs, checked before first use.
    Coop,
    /// The coop family's kernels with their cooperative operations emulated (any adapter
    /// with f16).
    CoopEmulated,
}

impl From<KernelsArg> for KernelChoice {
    fn from(k: KernelsArg) -> Self {
        match k {
            KernelsArg::Auto => KernelChoice::Auto,
            KernelsArg::Tiled => KernelChoice::Tiled,
            KernelsArg::Blocked => KernelChoice::Blocked,
            KernelsArg::Coop => KernelChoice::Coop,
            KernelsArg::CoopEmulated => KernelChoice::CoopEmulated,
        }
    }
}

/// The `kernels:` and `precision:` lines `info` and `forward` print for a wgpu context.
pub fn print_kernels(ctx: &Context) {
    // The coop family's self-check runs here if nothing has run it yet.
    match mmgcn::backend::coop::coop_check(ctx) {
        Err(why) => println!(
            "kernels: {} is off (self-check failed: {why}); tiled runs instead",
            ctx.kernel_family()
        ),
        Ok(()) if ctx.kernel_family() == KernelFamily::Coop => {
            println!("kernels: coop (self-check passed)")
        }
        Ok(()) => println!("kernels: {}", ctx.kernel_family()),
    }
    println!("precision: {}", ctx.precision());
}

impl DeviceArgs {
    pub fn executor(&self) -> Executor {
        match self.device {
            DeviceKind::Cpu => return Executor::Cpu(self.threads),
            DeviceKind::Reference => return Executor::Reference,
            _ => {}
        }
        if let Some(name) = self.adapter.as_deref().filter(|n| !n.trim().is_empty()) {
            return Executor::Adapter(AdapterChoice::parse(name));
        }
        match self.device {
            DeviceKind::Gpu => Executor::Adapter(AdapterChoice::Hardware),
            DeviceKind::Fallback => Executor::Adapter(AdapterChoice::Fallback),
            _ => Executor::Auto(self.threads),
        }
    }

    /// The wgpu adapter asked for (`--device gpu|fallback|auto` or `--adapter`), for the
    /// commands that run WGSL only.
    pub fn adapter_choice(&self) -> mmgcn::Result<AdapterChoice> {
        match self.executor() {
            Executor::Adapter(choice) => Ok(choice),
            Executor::Auto(_) => Ok(AdapterChoice::Auto),
            _ => Err(mmgcn::Error::Invalid {
                what: "--device".into(),
                message: "expected a wgpu adapter (gpu, fallback, auto or --adapter NAME): \
                          this runs WGSL kernels"
                    .into(),
            }),
        }
    }

    /// `--limits`.
    pub fn limit_ceiling(&self) -> LimitCeiling {
        self.limits.into()
    }

    /// Opens the executor, with a line saying which and why.
    pub fn open(&self) -> mmgcn::Result<(Opened, String)> {
        self.executor()
            .open_configured(self.options(), self.cpu_kernels.map(Into::into))
    }

    /// [`DeviceArgs::open`] for a model: `--device auto` on a hardware GPU times a small
    /// forward of it there and on the CPU executor and takes the faster.
    pub fn open_for(
        &self,
        file: &mmgcn::io::safetensors::WeightFile,
        layout: &mmgcn::layout::Layout,
    ) -> mmgcn::Result<(Opened, String)> {
        mmgcn::auto::open_for_model(
            &self.executor(),
            self.options(),
            self.cpu_kernels.map(Into::into),
            (file, layout),
        )
    }

    fn options(&self) -> DeviceOptions {
        DeviceOptions {
            kernels: self.kernels.into(),
            precision: self.precision.into(),
            limits: self.limits.into(),
        }
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return usage_error(e),
    };
    progress::set_quiet(cli.quiet);
    let result = match cli.command {
        Command::Info(args) => match &args.weights {
            Some(path) => info::weights(path, &args.graph),
            None => info::run(&args.device),
        },
        Command::Check(args) => check::run(&args),
        Command::Forward(args) => forward::run(&args),
        Command::Bench(args) => bench::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Segment(args) => segment::run(&args),
        Command::Robustness(args) => robustness::run(&args),
        Command::Scenes(args) => scenes::run(&args),
        Command::Kernels(args) => kernels::run(&args),
        Command::Tune(args) => tune::run(&args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

/// `--threads`: a count the native CPU executor takes (1 ..= `Cpu::MAX_THREADS`).
fn parse_threads(s: &str) -> Result<usize, String> {
    let n: usize = s
        .trim()
        .parse()
        .map_err(|_| format!("expected a thread count, found {s:?}"))?;
    let max = mmgcn::backend::Cpu::MAX_THREADS;
    match mmgcn::backend::Cpu::check_threads(n, "--threads") {
        Ok(()) => Ok(n),
        Err(_) => Err(format!("expected 1 to {max} threads, found {n}")),
    }
}

/// A command line clap refused: help and the version as clap prints them (exit 0); anything
/// else as the one line on stderr that exit code 2 promises (clap's own rendering takes 3-6:
/// the error, a blank, the usage, a hint).
fn usage_error(e: clap::Error) -> ExitCode {
    use clap::error::ErrorKind;
    if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
        let _ = e.print();
        return ExitCode::SUCCESS;
    }
    if e.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand {
        let _ = e.print();
        return ExitCode::from(2);
    }
    let text = e.render().to_string();
    let said: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with("Usage:") && !l.starts_with("For more"))
        .map(|l| l.trim_start_matches("error: "))
        .collect();
    let mut line = String::new();
    for part in said {
        if !line.is_empty() {
            line.push_str(if line.ends_with(':') { " " } else { "; " });
        }
        line.push_str(part);
    }
    eprintln!("error: {line} (see --help)");
    ExitCode::from(2)
}

/// A count of at least 1 (`--repeat`, `--runs`).
pub fn parse_positive(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!("expected a count of at least 1, found {s:?}")),
    }
}

/// A frame rate: finite and above 0 (frames per second).
pub fn parse_fps(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(f) if f.is_finite() && f > 0.0 => Ok(f),
        _ => Err(format!(
            "expected a frame rate above 0 (frames per second), found {s:?}"
        )),
    }
}
