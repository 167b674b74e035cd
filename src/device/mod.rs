//! The device layer: adapter choice, the `Context` (device, queue, pipeline cache, buffer pool,
//! command recording). It knows buffers and kernels, not tensors or ops, and imports nothing
//! from the layers above it.

mod adapter;
mod context;
mod counters;
mod family;
mod limits;
mod pipeline;
mod pool;
mod precision;
mod recording;

pub use adapter::{AdapterChoice, AdapterSummary, OPTIONAL_FEATURES, device_type_rank};
pub use context::{Context, DeviceOptions};
pub use counters::{DeviceStats, KernelTime};
pub use family::{KernelChoice, KernelFamily};
pub use limits::{LLVMPIPE_LOOP_ITERATIONS, SOFTWARE_LOOP_BUDGET};
pub use pipeline::Kernel;
pub use pool::{PoolStats, PooledBuffer, Reuse};
pub use precision::Precision;
pub use recording::Binding;
