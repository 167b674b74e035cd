//! `mmgcn info`: adapters, the chosen one and why, its features and limits; or, with
//! `--weights`, what a checkpoint holds and whether it loads.

use std::path::Path;
use std::process::ExitCode;

use mmgcn::backend::{Reference, tune};
use mmgcn::device::{ChoiceSource, Context, OPTIONAL_FEATURES};
use mmgcn::io::safetensors::WeightFile;
use mmgcn::layout::Layout;
use mmgcn::model::any::Net;
use mmgcn::model::encoder::UNIT_STRIDES;
use mmgcn::model::mmgcn::MotionInput;
use mmgcn::model::{Model, ModelKind};

use crate::{DeviceArgs, Opened};

pub fn run(args: &DeviceArgs) -> mmgcn::Result<ExitCode> {
    print_adapters();
    let (opened, said) = args.open()?;
    let Opened::Gpu(g) = &opened else {
        println!("chosen: {said}; no wgpu");
        return Ok(ExitCode::SUCCESS);
    };
    println!("chosen: {said}");
    let ctx = g.context();
    crate::print_kernels(ctx);
    print_tuning(ctx);
    print_features(ctx.features());
    let (lo, hi) = ctx.adapter().subgroup_sizes;
    println!("subgroup sizes: {lo} to {hi}");
    print_cooperative_matrices(ctx.cooperative_matrices());
    print_limits(ctx.limits());
    Ok(ExitCode::SUCCESS)
}

/// The tuning mode, the cache, and each choice the context took from it (or measured).
fn print_tuning(ctx: &Context) {
    let tuned = ctx.tuned();
    let cache = tune::cache_path(ctx).map_or(
        "none (no MMGCN_TUNE_CACHE, XDG_CACHE_HOME or HOME)".into(),
        |p| p.display().to_string(),
    );
    let all = tuned.all();
    println!(
        "tuning: MMGCN_TUNE={}, cache {cache}: {} choice(s) for this adapter, driver, family, \
         precision and kernels",
        tuned.mode(),
        all.len()
    );
    for (key, c) in &all {
        let from = match c.source {
            ChoiceSource::Cache => "from the cache",
            ChoiceSource::Measured => "measured now",
        };
        let speedup = match (key.starts_with(tune::AUTO_KEY), c.seconds > 0.0) {
            (true, _) => format!(
                ": GPU {:.1} ms, CPU executor {:.1} ms",
                c.default_seconds * 1e3,
                c.seconds * 1e3
            ),
            (false, true) => format!(", {:.2}x the rule's speed", c.default_seconds / c.seconds),
            (false, false) => String::new(),
        };
        println!("  {key:<34} {} ({from}{speedup})", c.candidate);
    }
    for w in tuned.warnings() {
        println!("  warning: {w}");
    }
}

/// Every adapter wgpu finds, one line each.
fn print_adapters() {
    let adapters = Context::list_adapters();
    println!("adapters ({}):", adapters.len());
    for (i, a) in adapters.iter().enumerate() {
        println!(
            "  [{i}] {:<40} backend {:<7} type {:<13} driver {} {}",
            a.name,
            format!("{:?}", a.backend),
            format!("{:?}", a.device_type),
            a.driver,
            a.driver_info
        );
    }
}

/// The optional features this library enables when the adapter has them.
fn print_features(f: wgpu::Features) {
    let named = [
        ("SHADER_F16", wgpu::Features::SHADER_F16),
        ("SUBGROUP", wgpu::Features::SUBGROUP),
        ("TIMESTAMP_QUERY", wgpu::Features::TIMESTAMP_QUERY),
        (
            "TIMESTAMP_QUERY_INSIDE_ENCODERS",
            wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS,
        ),
    ];
    debug_assert_eq!(
        named
            .iter()
            .fold(wgpu::Features::empty(), |a, (_, x)| a | *x),
        OPTIONAL_FEATURES
    );
    let names: Vec<String> = named
        .iter()
        .map(|(n, x)| format!("{n} {}", if f.contains(*x) { "yes" } else { "no" }))
        .collect();
    println!(
        "optional features (enabled when present, never required): {}",
        names.join(", ")
    );
}

/// The adapter limits the kernels are sized by.
fn print_limits(l: &wgpu::Limits) {
    println!("limits:");
    println!(
        "  max_storage_buffer_binding_size     {} ({} MiB)",
        l.max_storage_buffer_binding_size,
        l.max_storage_buffer_binding_size >> 20
    );
    println!(
        "  max_buffer_size                     {} ({} MiB)",
        l.max_buffer_size,
        l.max_buffer_size >> 20
    );
    println!(
        "  max_compute_workgroup_storage_size  {}",
        l.max_compute_workgroup_storage_size
    );
    println!(
        "  max_compute_invocations_per_workgroup {}",
        l.max_compute_invocations_per_workgroup
    );
    println!(
        "  max_compute_workgroup_size          ({}, {}, {})",
        l.max_compute_workgroup_size_x,
        l.max_compute_workgroup_size_y,
        l.max_compute_workgroup_size_z
    );
    println!(
        "  max_compute_workgroups_per_dimension {}",
        l.max_compute_workgroups_per_dimension
    );
    println!(
        "  max_storage_buffers_per_shader_stage {}",
        l.max_storage_buffers_per_shader_stage
    );
    println!(
        "  max_immediate_size                  {}",
        l.max_immediate_size
    );
}

/// One line per cooperative-matrix configuration, or a line saying there is none.
fn print_cooperative_matrices(configs: &[wgpu::CooperativeMatrixProperties]) {
    if configs.is_empty() {
        println!("cooperative matrices: none reported");
        return;
    }
    println!("cooperative matrices ({}):", configs.len());
    for c in configs {
        println!(
            "  {}x{}x{} (MxNxK) A/B {:?}, C/result {:?}{}",
            c.m_size,
            c.n_size,
            c.k_size,
            c.ab_type,
            c.cr_type,
            if c.saturating_accumulation {
                ", saturating"
            } else {
                ""
            }
        );
    }
}

/// `mmgcn info --weights FILE`: loads and validates without running. Exit 0 when every name
/// loads cleanly, 1 with every problem listed otherwise.
pub fn weights(path: &Path, graph: &crate::GraphArg) -> mmgcn::Result<ExitCode> {
    let file = WeightFile::open(path)?;
    let kind = ModelKind::recognise(&file)?;
    print_file(path, &file, kind);
    // The reference executor: validation needs no device. Every name is checked.
    let layout = print_layout(&file, graph)?;
    let model = match Model::load(&file, &Reference, Some(&layout), None) {
        Ok(m) => m,
        Err(mmgcn::Error::Weights { problems, .. }) => {
            println!("{} problem(s):", problems.len());
            for p in &problems {
                println!("  - {p}");
            }
            return Ok(ExitCode::from(1));
        }
        Err(e) => return Err(e),
    };
    print_blocks(&file, kind, &model);
    println!(
        "{} classes; every name in the file is used: valid",
        model.classes()
    );
    Ok(ExitCode::SUCCESS)
}

/// What the file holds: its model, tensors by dtype, parameters and metadata.
fn print_file(path: &Path, file: &WeightFile, kind: ModelKind) {
    println!("file: {}", path.display());
    println!("model: {kind}");
    let dtypes: Vec<String> = file
        .dtype_counts()
        .iter()
        .map(|(d, n)| format!("{n} {d}"))
        .collect();
    println!(
        "tensors: {} weights ({}), {} num_batches_tracked counters set aside",
        file.names().count(),
        dtypes.join(", "),
        file.counters().len()
    );
    println!("parameters: {}", file.parameter_count());
    for (k, v) in file.metadata() {
        if k != mmgcn::layout::METADATA_KEY {
            println!("metadata: {k} = {v}");
        }
    }
}

/// The layout the checkpoint loads with, and where it came from.
fn print_layout(file: &WeightFile, graph: &crate::GraphArg) -> mmgcn::Result<Layout> {
    let given = graph.layout()?;
    let layout = Layout::for_checkpoint(file, given.as_ref())?;
    let whence = match (Layout::of_checkpoint(file)?.is_some(), given.is_some()) {
        (true, _) => "carried by the checkpoint",
        (false, true) => "given with --graph; the checkpoint carries none",
        (false, false) => "the default: the checkpoint carries none (--graph gives another)",
    };
    println!("layout: {} ({whence})", layout.summary());
    println!("  nodes: {}", layout.nodes().join(", "));
    println!("  classes: {}", layout.classes().join(", "));
    if let Some(line) = motion_capture_line(&layout) {
        println!("  motion capture (.bvh): {line}");
    }
    Ok(layout)
}

/// How the layout reads BVH recordings, where it says anything of it.
fn motion_capture_line(layout: &Layout) -> Option<String> {
    let mc = layout.motion_capture();
    let mut parts = Vec::new();
    if let Some(fps) = mc.fps {
        parts.push(format!("resampled to {fps} fps"));
    }
    if let Some(h) = mc.height {
        parts.push(format!("scaled to a rest height of {h}"));
    }
    if mc.recentre {
        parts.push("recentred".to_string());
    }
    if !mc.joints.is_empty() {
        parts.push(format!("joint names given for {} nodes", mc.joints.len()));
    }
    (!parts.is_empty()).then(|| parts.join(", "))
}

/// The loaded model's blocks: data_bn, the encoder's units, MMGCN's streams.
fn print_blocks(file: &WeightFile, kind: ModelKind, model: &Model<Reference>) {
    let data_bn = model.data_bn();
    println!(
        "data_bn: {} channels x {} nodes",
        data_bn.channels, data_bn.nodes
    );
    if let Some(encoder) = model.encoder() {
        println!("encoder ({}l1 .. l10):", kind.encoder_prefix());
        for (unit, stride) in encoder.units.iter().zip(UNIT_STRIDES) {
            let (cin, cout) = unit.widths();
            println!("  {:<20} {cin:>4} -> {cout:<4} stride {stride}", unit.name);
        }
    }
    if let Net::Mmgcn(m) = model.net() {
        let motion = match &m.refinement.motion {
            MotionInput::Sinusoidal {
                pose, projection, ..
            } => match projection {
                Some(p) => format!(
                    "the sinusoidal encoding ({} channels) through a 1x1 conv to {}",
                    pose.out_dim,
                    p.widths().1
                ),
                None => format!("the sinusoidal encoding ({} channels)", pose.out_dim),
            },
            MotionInput::Encoded => "the graph encoder's features".into(),
            MotionInput::Raw => "the normalised coordinates".into(),
        };
        println!(
            "image encoder: 3 -> {} channels; fusion: {}; the refinement takes {motion}; \
             takes `image` (N, 3, Ti, H, W)",
            m.image.out_channels, m.fusion
        );
        let skipped = file.names().filter(|n| n.starts_with("task_head.")).count();
        if skipped > 0 {
            println!(
                "task_head ({skipped} tensors): read, not run (the auxiliary task head is not \
                 part of the segmentation output)"
            );
        }
    }
}
