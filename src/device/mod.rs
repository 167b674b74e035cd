//! The device layer: adapter choice, the `Context` (device, queue, pipeline cache, buffer pool,
//! command recording, limits, counters). It knows buffers and kernels, not tensors or ops, and
//! imports nothing from the layers above it. Without the `gpu` feature only what the other
//! executors share is here: kernel family and precision names, and the counters' types.

#[cfg(feature = "gpu")]
mod adapter;
#[cfg(feature = "gpu")]
mod binding;
#[cfg(feature = "gpu")]
mod context;
mod counters;
mod env;
mod family;
#[cfg(feature = "gpu")]
mod features;
#[cfg(feature = "gpu")]
mod limits;
#[cfg(feature = "gpu")]
pub(crate) mod params;
#[cfg(feature = "gpu")]
pub(crate) mod pipeline;
#[cfg(feature = "gpu")]
mod pool;
mod precision;
#[cfg(feature = "gpu")]
mod recording;
#[cfg(feature = "gpu")]
mod timestamps;
pub mod tune_cache;
mod tuned;

#[cfg(feature = "gpu")]
pub use adapter::{AdapterChoice, AdapterSummary, OPTIONAL_FEATURES, device_type_rank};
#[cfg(feature = "gpu")]
pub use binding::Binding;
#[cfg(feature = "gpu")]
pub use context::Context;
pub use counters::{DeviceStats, KernelTime, PoolStats};
pub use family::{CoopSupport, DeviceOptions, KernelChoice, KernelFamily, LimitCeiling};
#[cfg(feature = "gpu")]
#[allow(deprecated)]
pub use limits::{
    FALLBACK_LOOP_BUDGET, LAVAPIPE_LOOP_ITERATIONS, LLVMPIPE_LOOP_ITERATIONS, SOFTWARE_LOOP_BUDGET,
};
#[cfg(feature = "gpu")]
pub use params::Overrides;
#[cfg(feature = "gpu")]
pub(crate) use pipeline::kernel;
#[cfg(feature = "gpu")]
pub use pipeline::{Kernel, pipeline_label};
#[cfg(feature = "gpu")]
pub use pool::{PooledBuffer, Reuse};
pub use precision::Precision;
pub use tuned::{ChoiceSource, TuneMode, TunedChoice, TunedChoices};
