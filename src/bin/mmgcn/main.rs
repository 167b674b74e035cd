//! The `mmgcn` command line.

mod check;
mod eval;
mod forward;
mod info;
mod robustness;
mod scenes;
mod segment;

use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use mmgcn::device::AdapterChoice;

#[derive(Parser)]
#[command(
    name = "mmgcn",
    version,
    about = "WGSL kernels for PGCN / TFGCN / MMGCN action segmentation, through wgpu"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the adapters, say which one is chosen and why, with its features and limits; with
    /// --weights, load and validate a checkpoint instead (no forward is run).
    Info(InfoArgs),
    /// Run every kernel on the chosen device against the CPU reference on seeded inputs at
    /// the models' sizes; print errors and throughput. Exits 1 if any kernel is off.
    Check(DeviceArgs),
    /// Run a checkpoint on a safetensors input (`motion` (N, 3, T, 26, 1)) and write `logits`
    /// (N, classes, T); prints the device, the time taken and the device memory held. With
    /// --debug, compare every layer with the CPU reference instead.
    Forward(forward::ForwardArgs),
    /// Score predicted label sequences against the truth: accuracy, macro / weighted F1,
    /// segmental F1@{10,25,50} and edit, in the standard (MS-TCN) or the authors' definition.
    Eval(eval::EvalArgs),
    /// Segment sequences (the authors' JSON, npz or safetensors): per-frame labels as segments,
    /// JSON, a timeline plot, and metrics when the input has ground truth. With no arguments,
    /// the built-in demo sequence.
    Segment(segment::SegmentArgs),
    /// The paper's robustness experiment: remove a fraction of the nodes of every frame at
    /// random (seeded) and report accuracy and F1@50 per fraction, as a table and a plot.
    Robustness(robustness::RobustnessArgs),
    /// Generate labelled synthetic scenes (seeded): training windows as the authors' npz and
    /// whole sequences as the authors' JSON, for `training/` and for evaluation.
    Scenes(scenes::ScenesArgs),
}

/// Where to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DeviceKind {
    /// The best adapter (discrete > integrated > other > CPU fallback).
    Auto,
    /// A hardware adapter, or an error.
    Gpu,
    /// The CPU fallback adapter (Mesa's lavapipe).
    Fallback,
    /// The Rust reference executor: no wgpu at all.
    Cpu,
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
}

#[derive(clap::Args)]
pub struct DeviceArgs {
    /// auto: best adapter; gpu: a hardware adapter or an error; fallback: the CPU fallback
    /// adapter (lavapipe); cpu: the Rust reference executor (no wgpu).
    #[arg(long, value_enum, default_value_t = DeviceKind::Auto)]
    device: DeviceKind,
    /// Pick the adapter whose name contains this (case-insensitive); overrides --device
    /// auto|gpu|fallback. Also read from MMGCN_ADAPTER.
    #[arg(long, env = "MMGCN_ADAPTER")]
    adapter: Option<String>,
}

impl DeviceArgs {
    /// The adapter to open, or `None` for the CPU reference executor.
    pub fn choice(&self) -> Option<AdapterChoice> {
        if self.device == DeviceKind::Cpu {
            return None;
        }
        if let Some(name) = self.adapter.as_deref().filter(|n| !n.trim().is_empty()) {
            return Some(AdapterChoice::parse(name));
        }
        Some(match self.device {
            DeviceKind::Auto | DeviceKind::Cpu => AdapterChoice::Auto,
            DeviceKind::Gpu => AdapterChoice::Hardware,
            DeviceKind::Fallback => AdapterChoice::Fallback,
        })
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info(args) => match &args.weights {
            Some(path) => info::weights(path),
            None => info::run(&args.device),
        },
        Command::Check(args) => check::run(&args),
        Command::Forward(args) => forward::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Segment(args) => segment::run(&args),
        Command::Robustness(args) => robustness::run(&args),
        Command::Scenes(args) => scenes::run(&args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
