//! `mmgcn kernels --compile`: every pipeline the three models create on an adapter, each
//! named on stderr just before the driver compiles it.
//!
//! A driver that prints what it compiled (Mesa RADV with `RADV_DEBUG=shaderstats` prints
//! registers, spills, LDS and occupancy per pipeline, and calls every entry point `main`)
//! then prints each pipeline's statistics right after the line that names it:
//! `benches/gpu/isa.sh` runs this on RADV's compiler for AMD GPUs that are not there and
//! turns the two into one table.

use std::process::ExitCode;
use std::sync::Arc;

use mmgcn::backend::Gpu;
use mmgcn::device::{Context, DeviceOptions, KernelChoice, Precision};
use mmgcn::io::frames::sampled_frames;
use mmgcn::layout::Layout;
use mmgcn::model::{Model, ModelKind};
use mmgcn::synthetic;

use crate::DeviceArgs;
use crate::forward::KindArg;

#[derive(clap::Args)]
pub struct KernelsArgs {
    #[command(flatten)]
    device: DeviceArgs,
    /// Create every pipeline the models create, in each kernel family and storage precision,
    /// by running their forwards at the models' shapes (seeded full-width weights), each
    /// named on stderr before it is created (`mmgcn-pipeline kernel=... overrides=...`).
    /// Meant for a compiler-only device (RADV over the no-op DRM shim), where a dispatch costs
    /// nothing; on a real adapter it runs the forwards.
    #[arg(long)]
    compile: bool,
    /// The models whose pipelines to create.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "pgcn,tfgcn,mmgcn"
    )]
    model: Vec<KindArg>,
    /// Windows per forward: a pipeline's tiles can depend on the batch.
    #[arg(long, value_delimiter = ',', default_value = "1,8,32", value_parser = crate::parse_positive)]
    n: Vec<usize>,
    /// Frames per window.
    #[arg(long, default_value_t = 120, value_parser = crate::parse_positive)]
    t: usize,
    /// MMGCN's camera frames, HxW.
    #[arg(long, default_value = "480x640", value_parser = crate::forward::parse_size)]
    image: (usize, usize),
    /// The kernel families to compile (`coop` where the adapter has cooperative matrices;
    /// skipped, and said, where it has none).
    #[arg(long, value_delimiter = ',', default_value = "tiled,blocked,coop")]
    families: Vec<String>,
    /// The storage precisions to compile (f16 where the adapter has SHADER_F16).
    #[arg(long, value_delimiter = ',', default_value = "f32,f16")]
    precisions: Vec<String>,
}

/// The storage-binding cap of `--compile` (see where it is set).
const BINDING_CAP: u64 = 64 << 20;

pub fn run(args: &KernelsArgs) -> mmgcn::Result<ExitCode> {
    if !args.compile {
        return Err(mmgcn::Error::Invalid {
            what: "kernels".into(),
            message: "nothing asked: --compile creates every pipeline the models use".into(),
        });
    }
    let choice = args.device.adapter_choice()?;
    let families: Vec<KernelChoice> = args
        .families
        .iter()
        .map(|f| KernelChoice::parse(f))
        .collect::<mmgcn::Result<_>>()?;
    let precisions: Vec<Precision> = args
        .precisions
        .iter()
        .map(|p| Precision::parse(p))
        .collect::<mmgcn::Result<_>>()?;
    let models: Vec<ModelKind> = args.model.iter().map(|&k| k.into()).collect();
    let mut total = 0;
    for &kernels in &families {
        for &precision in &precisions {
            for (&kind, &n) in models
                .iter()
                .flat_map(|k| args.n.iter().map(move |n| (k, n)))
            {
                // A context of its own per model and batch: a compiler-only device's memory
                // (the DRM shim's, a few GiB) then holds one forward's buffers at a time.
                let options = DeviceOptions {
                    kernels,
                    precision,
                    limits: args.device.limit_ceiling(),
                };
                let ctx = match Context::with_options(&choice, options) {
                    Ok(ctx) => Arc::new(ctx),
                    Err(e) if precision == Precision::F16 || kernels == KernelChoice::Coop => {
                        println!("{kernels:?} {precision}: skipped ({e})");
                        break;
                    }
                    Err(e) => return Err(e),
                };
                // A compiler-only device runs no kernel, so the coop family's self-check
                // (which compares outputs) cannot pass there: it is marked passed, so that
                // the models create the family's pipelines. Never on a device that runs.
                if kernels == KernelChoice::Coop {
                    let _ = ctx.coop_check_cell().set(Ok(()));
                }
                ctx.set_label_pipelines(true);
                // With the bindings capped, a batch too large for them runs in groups, as on
                // any adapter whose binding limit it passes. Which pipelines a model creates
                // does not depend on N (tiles follow the channels and T x V): none is missed.
                ctx.cap_binding_size(BINDING_CAP);
                ctx.cap_buffer_size(BINDING_CAP);
                compile_model(&ctx, kind, n, args)?;
                println!(
                    "{kind} N = {n} on {}, kernels {}, precision {precision}: {} pipelines",
                    ctx.adapter().name,
                    ctx.kernel_family(),
                    ctx.pipelines_created()
                );
                total += ctx.pipelines_created();
            }
        }
    }
    println!("{total} pipelines created in all (the shared kernels once per context)");
    Ok(ExitCode::SUCCESS)
}

/// One model's forward on `n` windows: every pipeline it creates.
fn compile_model(
    ctx: &Arc<Context>,
    kind: ModelKind,
    n: usize,
    args: &KernelsArgs,
) -> mmgcn::Result<()> {
    let gpu = Gpu::new(Arc::clone(ctx));
    let file = synthetic::checkpoint(kind, 1)?;
    let model = Model::load(&file, &gpu, None, Some(kind))?;
    let motion = synthetic::motion(1, n, args.t, Layout::bimacs().num_nodes());
    let frames = (kind == ModelKind::Mmgcn).then(|| {
        let count = sampled_frames(args.t).len().max(1);
        synthetic::frames(1, n, count, args.image)
    });
    model.run(&gpu, &motion, frames.as_ref())?;
    Ok(())
}
