//! `--device auto` with a hardware GPU present: one small forward of the loaded model timed
//! on the GPU and on the native CPU executor, the faster taken (an integrated GPU can be the
//! slower). The outcome is kept per adapter and model kind in the tuning cache
//! ([`crate::device::tune_cache`], key `auto <model>`), beside the tuned tiles, so it is measured
//! once; `MMGCN_TUNE=off` skips it (the GPU is taken, as before measuring existed).

use crate::backend::{CpuKernels, Executor, Opened};
use crate::device::DeviceOptions;
use crate::error::Result;
use crate::io::safetensors::WeightFile;
use crate::layout::Layout;

/// Opens `executor` for the model in `file` (read with `layout`): as
/// [`Executor::open_configured`], except that `auto` on a hardware GPU measures the GPU
/// against the CPU executor ([`choose_measured`]).
pub fn open_for_model(
    executor: &Executor,
    options: DeviceOptions,
    cpu_kernels: Option<CpuKernels>,
    (file, layout): (&WeightFile, &Layout),
) -> Result<(Opened, String)> {
    let opened = executor.open_configured(options, cpu_kernels)?;
    #[cfg(feature = "gpu")]
    if let (Executor::Auto(threads), (Opened::Gpu(gpu), _)) = (executor, &opened)
        && options.precision == crate::device::Precision::F32
    {
        return measured::choose_measured(gpu, (*threads, cpu_kernels), (file, layout));
    }
    let _ = (file, layout);
    Ok(opened)
}

#[cfg(feature = "gpu")]
pub use measured::{AUTO_FRAMES, choose_measured};

#[cfg(feature = "gpu")]
mod measured {
    use std::time::Instant;

    use mmgcn_reference::HostTensor;

    use crate::backend::tune::{self, AUTO_KEY};
    use crate::backend::{Backend, Cpu, CpuKernels, Executor, Gpu, Opened};
    use crate::device::DeviceOptions;
    use crate::device::tune_cache;
    use crate::device::{ChoiceSource, TuneMode, TunedChoice};
    use crate::error::Result;
    use crate::io::frames::sampled_frames;
    use crate::io::safetensors::WeightFile;
    use crate::layout::Layout;
    use crate::model::{Model, ModelKind};

    /// Frames of the small forward auto times (one window of the models' 64-frame demos; for
    /// MMGCN with its camera frames at 120 x 160).
    pub const AUTO_FRAMES: usize = 64;

    const AUTO_IMAGE: (usize, usize) = (120, 160);

    /// `gpu` or the native CPU executor (`threads`, `cpu_kernels`), whichever runs one small
    /// forward of the model in `file` faster, with a line giving both figures and why; the
    /// outcome kept in `gpu`'s context and the tuning cache, and read from them when there.
    pub fn choose_measured(
        gpu: &Gpu,
        (threads, cpu_kernels): (Option<usize>, Option<CpuKernels>),
        (file, layout): (&WeightFile, &Layout),
    ) -> Result<(Opened, String)> {
        // The CPU executor as `--device cpu` opens it (threads checked, RAYON_NUM_THREADS read).
        let (Opened::Cpu(cpu), _) =
            Executor::Cpu(threads).open_configured(DeviceOptions::default(), cpu_kernels)?
        else {
            unreachable!("the cpu executor opens as Opened::Cpu")
        };
        let ctx = gpu.context();
        let kind = ModelKind::recognise(file)?;
        let key = format!("{AUTO_KEY}{}", kind.to_string().to_ascii_lowercase());
        let adapter = ctx.adapter().name.clone();
        if ctx.tuned().mode() == TuneMode::Off {
            let said = format!("{adapter} (auto: the hardware GPU; MMGCN_TUNE=off, not measured)");
            return Ok((Opened::Gpu(gpu.clone()), said));
        }
        let (choice, from) = match ctx.tuned().get(&key) {
            Some(c) => (c, "from the tuning cache"),
            None => (
                measure(gpu, &cpu, (file, layout), (kind, &key))?,
                "measured now",
            ),
        };
        let figures = format!(
            "GPU {:.1} ms, CPU executor {:.1} ms per {AUTO_FRAMES}-frame forward ({from})",
            choice.default_seconds * 1e3,
            choice.seconds * 1e3
        );
        Ok(if choice.candidate == "cpu" {
            let said = format!(
                "the native CPU executor, {} threads (auto: faster than {adapter}: {figures})",
                cpu.threads()
            );
            (Opened::Cpu(cpu), said)
        } else {
            let said = format!("{adapter} (auto: faster than the CPU executor: {figures})");
            (Opened::Gpu(gpu.clone()), said)
        })
    }

    /// Times the forward on both, keeps the outcome: `seconds` is the CPU's, `default_seconds`
    /// the GPU's, `candidate` the faster.
    fn measure(
        gpu: &Gpu,
        cpu: &Cpu,
        (file, layout): (&WeightFile, &Layout),
        (kind, key): (ModelKind, &str),
    ) -> Result<TunedChoice> {
        let (motion, frames) = small_inputs(kind, layout);
        let gpu_s = time_forward(gpu, (file, layout), (&motion, frames.as_ref()))?;
        let cpu_s = time_forward(cpu, (file, layout), (&motion, frames.as_ref()))?;
        let choice = TunedChoice {
            candidate: if cpu_s < gpu_s { "cpu" } else { "gpu" }.into(),
            source: ChoiceSource::Measured,
            seconds: cpu_s,
            default_seconds: gpu_s,
        };
        let ctx = gpu.context();
        ctx.tuned().insert(key.to_string(), choice.clone());
        if let Some(path) = tune::cache_path(ctx) {
            let entry = tune_cache::CacheEntry {
                kernel_hash: tune::kernel_hash(ctx, key),
                key: key.to_string(),
                candidate: choice.candidate.clone(),
                seconds: cpu_s,
                default_seconds: gpu_s,
                ..tune::identity(ctx)
            };
            if let Err(e) = tune_cache::write_merged(&path, &[entry]) {
                ctx.tuned()
                    .warn(format!("the tuning cache was not written: {e}"));
            }
        }
        Ok(choice)
    }

    /// Seeded motion (1, C, 64, V, 1) of the layout, and MMGCN's camera frames.
    fn small_inputs(kind: ModelKind, layout: &Layout) -> (HostTensor, Option<HostTensor>) {
        let shape = [1, layout.channels(), AUTO_FRAMES, layout.num_nodes(), 1];
        let motion = HostTensor::seeded_uniform(shape.to_vec(), 0x2545_F491, 0.5);
        let frames = (kind == ModelKind::Mmgcn).then(|| {
            let count = sampled_frames(AUTO_FRAMES).len().max(1);
            crate::synthetic::frames(1, 1, count, AUTO_IMAGE)
        });
        (motion, frames)
    }

    /// The median of three forwards after a first (compiling, allocating) one.
    fn time_forward<B: Backend>(
        b: &B,
        (file, layout): (&WeightFile, &Layout),
        (motion, frames): (&HostTensor, Option<&HostTensor>),
    ) -> Result<f64> {
        let model = Model::load(file, b, Some(layout), None)?;
        model.run(b, motion, frames)?;
        let mut times = (0..3)
            .map(|_| {
                let t0 = Instant::now();
                model
                    .run(b, motion, frames)
                    .map(|_| t0.elapsed().as_secs_f64())
            })
            .collect::<Result<Vec<f64>>>()?;
        times.sort_by(f64::total_cmp);
        Ok(times[1])
    }
}
