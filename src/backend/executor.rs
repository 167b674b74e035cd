//! Choosing and opening an executor by the names the CLI and the Python package share:
//! `auto` (a hardware GPU, else the native CPU executor; [`crate::auto::open_for_model`]
//! measures that GPU against the CPU executor on a model), `gpu`, `fallback`, `cpu`,
//! `reference`, or an adapter's name.

#[cfg(feature = "gpu")]
use std::sync::Arc;

#[cfg(feature = "gpu")]
use super::Gpu;
use super::{Backend, BackendImpl, Cpu, CpuKernels, Reference};
#[cfg(feature = "gpu")]
use crate::device::{AdapterChoice, Context};
use crate::device::{DeviceOptions, Precision};
use crate::error::{Error, Result};

/// Which executor to open.
#[derive(Clone, Debug, PartialEq)]
pub enum Executor {
    /// A hardware GPU when there is one, else the native CPU executor (on this many threads).
    Auto(Option<usize>),
    /// A wgpu adapter (hardware, fallback, or by name).
    #[cfg(feature = "gpu")]
    Adapter(AdapterChoice),
    /// The native CPU executor, on this many threads (all cores, or `RAYON_NUM_THREADS`).
    Cpu(Option<usize>),
    /// The f64 reference.
    Reference,
}

impl Executor {
    /// `auto`, `gpu`, `fallback`, `cpu` or `reference`; any other name picks the adapter whose
    /// name contains it.
    pub fn parse(device: &str, threads: Option<usize>) -> Result<Self> {
        if let Some(n) = threads {
            Cpu::check_threads(n, "the native CPU executor")?;
        }
        Ok(match device.trim().to_ascii_lowercase().as_str() {
            "" => {
                return Err(Error::param(
                    "device",
                    "expected auto, gpu, fallback, cpu, reference or an adapter's name; found ''",
                ));
            }
            "auto" => Executor::Auto(threads),
            "cpu" => Executor::Cpu(threads),
            "reference" => Executor::Reference,
            #[cfg(feature = "gpu")]
            "gpu" => Executor::Adapter(AdapterChoice::Hardware),
            #[cfg(feature = "gpu")]
            "fallback" => Executor::Adapter(AdapterChoice::Fallback),
            #[cfg(feature = "gpu")]
            _ => Executor::Adapter(AdapterChoice::parse(device)),
            #[cfg(not(feature = "gpu"))]
            _ => {
                return Err(Error::param(
                    "device",
                    format!(
                        "expected auto, cpu or reference (this build has no wgpu executor: \
                         the crate's `gpu` feature is off); found {device:?}"
                    ),
                ));
            }
        })
    }

    /// Opens it, with a line saying what was opened and why; an adapter runs the kernel
    /// family `MMGCN_KERNELS` names, else its type's, and stores `MMGCN_PRECISION` (f32 when
    /// unset).
    pub fn open(&self) -> Result<(Opened, String)> {
        self.open_with(DeviceOptions::from_env()?)
    }

    /// [`Executor::open_with`], the native CPU executor held to `cpu_kernels` where given
    /// (its description then joins the line): what [`crate::session::Session::open`] and the
    /// CLI open.
    pub fn open_configured(
        &self,
        options: DeviceOptions,
        cpu_kernels: Option<CpuKernels>,
    ) -> Result<(Opened, String)> {
        Ok(match (self.open_with(options)?, cpu_kernels) {
            ((Opened::Cpu(cpu), said), Some(level)) => {
                let cpu = cpu.with_cpu_kernels(level);
                let said = format!("{said}; {}", cpu.describe());
                (Opened::Cpu(cpu), said)
            }
            (opened, _) => opened,
        })
    }

    /// [`Executor::open`] with an adapter's kernel family and storage precision chosen by
    /// `options`. f16 is a wgpu storage path: asking it of the native CPU executor or the
    /// reference (both f32 and f64 only), or of `auto` where there is no hardware GPU, is an
    /// error that says so, never a silent f32.
    pub fn open_with(&self, options: DeviceOptions) -> Result<(Opened, String)> {
        let f16 = options.precision == Precision::F16;
        Ok(match self {
            #[cfg(feature = "gpu")]
            Executor::Adapter(choice) => opened_gpu(Context::with_options(choice, options)?, None),
            #[cfg(feature = "gpu")]
            Executor::Auto(threads) => return auto(*threads, options),
            #[cfg(not(feature = "gpu"))]
            Executor::Auto(_) if f16 => return Err(no_f16("this build has no wgpu executor, and")),
            #[cfg(not(feature = "gpu"))]
            Executor::Auto(threads) => cpu(*threads, "auto: a build without the wgpu executor")?,
            Executor::Cpu(_) | Executor::Reference if f16 => return Err(no_f16("")),
            Executor::Cpu(threads) => cpu(*threads, "the `cpu` device")?,
            Executor::Reference => (
                Opened::Reference(Reference),
                "the CPU reference executor (the `reference` device): f64 loops, one thread".into(),
            ),
        })
    }
}

/// `auto`: the best hardware adapter; without one, the native executor, which beats the
/// fallback adapter many times over.
#[cfg(feature = "gpu")]
fn auto(threads: Option<usize>, options: DeviceOptions) -> Result<(Opened, String)> {
    match Context::with_options(&AdapterChoice::Hardware, options) {
        Ok(ctx) => Ok(opened_gpu(
            ctx,
            Some("auto: the best hardware adapter, discrete > integrated > other"),
        )),
        Err(Error::NoAdapter { .. } | Error::AdapterNotFound { .. })
            if options.precision == Precision::F16 =>
        {
            Err(no_f16("the `auto` device found no hardware GPU, and"))
        }
        Err(Error::NoAdapter { .. } | Error::AdapterNotFound { .. }) => {
            cpu(threads, "auto: no hardware GPU, so the native CPU executor")
        }
        Err(e) => Err(e),
    }
}

#[cfg(feature = "gpu")]
fn opened_gpu(ctx: Context, why: Option<&str>) -> (Opened, String) {
    let said = format!("{} ({})", ctx.adapter(), why.unwrap_or(ctx.reason()));
    (Opened::Gpu(Gpu::new(Arc::new(ctx))), said)
}

fn no_f16(why: &str) -> Error {
    let why = if why.is_empty() {
        String::new()
    } else {
        format!("{why} ")
    };
    Error::Invalid {
        what: "precision f16".into(),
        message: format!(
            "expected a wgpu adapter with SHADER_F16 (f16 is a storage path of the WGSL \
             kernels); {why}the native CPU executor and the reference compute in f32 and f64 \
             only: use a wgpu adapter (a hardware GPU, or the fallback adapter: lavapipe has \
             SHADER_F16), or f32 storage"
        ),
    }
}

fn cpu(threads: Option<usize>, why: &str) -> Result<(Opened, String)> {
    let cpu = match threads {
        Some(n) => Cpu::with_threads(n)?,
        // rayon's global pool starts with RAYON_NUM_THREADS threads: checked first.
        None => Cpu::env_threads().map(|_| Cpu::new())?,
    };
    let said = format!("the native CPU executor, {} threads ({why})", cpu.threads());
    Ok((Opened::Cpu(cpu), said))
}

/// Code generic over the executor, run on whichever an [`Opened`] holds
/// ([`Opened::visit`]): for callers that cannot use [`with_backend!`](crate::with_backend)
/// (a crate built with other features than this one).
pub trait Visit {
    type Output;
    fn visit<B: Backend + 'static>(self, b: &B) -> Self::Output;
}

/// The registry of executors: each entry a variant of [`Opened`] and the [`BackendImpl`]
/// type it holds. [`Opened`], [`Opened::visit`] and [`with_backend!`](crate::with_backend)
/// (what the CLI, the session and through it Python and C dispatch with) come from this one
/// list; an executor added here and given its `*_impl` methods is reached by all of them.
macro_rules! executors {
    ($d:tt $( $(#[doc = $doc:literal])* $(#[cfg($c:meta)])? $variant:ident($ty:ty) ),* $(,)?) => {
        /// An opened executor; [`with_backend!`](crate::with_backend) or [`Opened::visit`]
        /// runs generic code on it.
        #[derive(Clone, Debug)]
        pub enum Opened {
            $( $(#[doc = $doc])* $(#[cfg($c)])? $variant($ty), )*
        }

        impl Opened {
            /// Runs `v` on the executor inside.
            pub fn visit<V: Visit>(&self, v: V) -> V::Output {
                match self {
                    $( $(#[cfg($c)])? Opened::$variant(b) => v.visit(b), )*
                }
            }

            /// How it stores tensors ([`BackendImpl::precision`]).
            pub fn precision(&self) -> Precision {
                match self {
                    $( $(#[cfg($c)])? Opened::$variant(b) => b.precision(), )*
                }
            }
        }

        /// Runs `$body` with `$b` bound to the executor inside an [`Opened`] (by
        /// reference). Its arms carry this crate's `cfg`s, evaluated where it expands: use it
        /// in this package (its binaries, tests, benches, examples); elsewhere use
        /// [`Opened::visit`].
        #[macro_export]
        macro_rules! with_backend {
            ($d opened:expr, $d b:ident => $d body:expr) => {
                match $d opened {
                    $( $(#[cfg($c)])? $crate::backend::Opened::$variant($d b) => $d body, )*
                }
            };
        }
    };
}

executors! { $
    /// The WGSL kernels through wgpu, on one adapter.
    #[cfg(feature = "gpu")]
    Gpu(Gpu),
    /// Native f32 on the host's cores.
    Cpu(Cpu),
    /// The f64 reference.
    Reference(Reference),
}
