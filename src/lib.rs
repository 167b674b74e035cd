//! mmgcn: handwritten WGSL compute kernels, run through wgpu, for the PGCN / TFGCN / MMGCN
//! family of skeleton-and-object action segmentation models, with a plain CPU reference
//! (`mmgcn-reference`) that every kernel is checked against.
//!
//! Layers, bottom up (each imports only from those below it):
//! - [`host_memory`]: what the process may still allocate (available memory, `ulimit -v`);
//! - [`device`]: adapter choice, [`Context`](device::Context) (device, queue, pipeline cache,
//!   buffer pool, the open command encoder);
//! - [`tensor`]: [`GpuTensor`](tensor::GpuTensor), a pooled buffer and a shape;
//! - [`ops`]: one file per op family: parameters and shape rules, no executor;
//! - [`backend`]: the [`Backend`](backend::Backend) op interface and its executors, each a
//!   folder with one file per op family (`backend/gpu/`: the wgpu wrappers, tilings and loop
//!   budgets; `backend/cpu/`: the native kernels) beside the f64 reference;
//! - [`graph`]: a skeleton-and-objects graph as data, and its adjacency matrices;
//! - [`layout`]: a model's nodes, coordinates and classes (built in, from JSON, or carried by
//!   a checkpoint);
//! - [`model`]: PGCN, TFGCN and MMGCN from shared blocks, over any backend;
//! - [`segmenter`]: recordings of any length as windows, offline and frame by frame;
//! - [`session`]: a checkpoint loaded on an executor chosen by name, behind one type (what
//!   the Python package and the C ABI wrap);
//! - [`synthetic`]: seeded full-width checkpoints and inputs, for benchmarks without files.
//!
//! ```no_run
//! # #[cfg(feature = "gpu")]
//! # fn main() -> mmgcn::Result<()> {
//! use mmgcn::backend::{Backend, BackendImpl, Gpu};
//! use mmgcn::device::{AdapterChoice, Context};
//! use mmgcn::ops::conv::Pointwise;
//! use mmgcn::HostTensor;
//!
//! let gpu = Gpu::new(std::sync::Arc::new(Context::new(&AdapterChoice::Auto)?));
//! let x = gpu.upload(&HostTensor::from_fn([1, 64, 120, 26], |i| (i % 7) as f32))?;
//! let w = gpu.upload(&HostTensor::from_fn([128, 64], |i| (i % 5) as f32 * 0.01))?;
//! let y = gpu.pointwise_conv(&x, &w, None, None, Pointwise::default())?;
//! let host = gpu.download(&y)?; // one submit, one readback
//! assert_eq!(host.shape(), &[1, 128, 120, 26]);
//! # Ok(())
//! # }
//! # #[cfg(not(feature = "gpu"))]
//! # fn main() {}
//! ```
//!
//! Features: `gpu` (default) is the wgpu executor; without it the crate is the native CPU
//! executor and the reference alone (`cargo build --no-default-features`). `cli` (default)
//! is what the `mmgcn` binary needs beyond the library.

pub mod auto;
pub mod backend;
pub mod device;
pub mod error;
#[cfg(feature = "gpu")]
pub mod gpu_tensor;
pub mod graph;
pub mod host_memory;
pub mod io;
pub mod layout;
pub mod metrics;
pub mod model;
pub mod ops;
pub mod parity;
pub mod robustness;
#[cfg(feature = "scenes")]
pub mod scenes;
pub mod segmenter;
pub mod session;
pub mod synthetic;
/// The old path of [`gpu_tensor`], kept for one release.
#[cfg(feature = "gpu")]
pub mod tensor {
    pub use crate::gpu_tensor::*;
}
/// The checkpoint reader's old path, kept for one release: it is [`io::safetensors`] now.
pub mod weights {
    pub use crate::io::safetensors::*;
}

pub use error::{Error, Result};
pub use mmgcn_reference::{BatchNorm, Element, ErrorStats, HostTensor};
