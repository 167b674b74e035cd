//! The CPU reference of every op in `mmgcn`: each one a direct loop over its definition,
//! accumulating in f64, written for obviousness rather than speed. Nothing here shares a code
//! path with the WGSL kernels; the kernels and whole models are checked against it.
//!
//! Layouts follow PyTorch: activations are `(N, C, T, V)` row-major (V fastest).
//!
//! ```
//! use mmgcn_reference::{conv2d, Conv2dParams, HostTensor};
//! // A 3-tap temporal conv over one channel, T = 4, V = 1, zero padded.
//! let x = HostTensor::new([1, 1, 4, 1], vec![1.0, 2.0, 3.0, 4.0]);
//! let w = HostTensor::new([1, 1, 3, 1], vec![1.0, 1.0, 1.0]);
//! let y = conv2d(&x, &w, None, Conv2dParams { padding: (1, 0), ..Default::default() });
//! assert_eq!(y.data(), &[3.0, 6.0, 9.0, 7.0]);
//! ```

pub mod compare;
pub mod conv;
pub mod elementwise;
pub mod encoding;
pub mod graph;
pub mod norm;
pub mod pool;
pub mod resize;
pub mod tensor;
pub mod volume;

pub use compare::ErrorStats;
pub use conv::{Conv2dParams, conv2d};
pub use elementwise::{add, concat_channels, relu, sigmoid, tanh};
pub use encoding::sinusoidal_encoding;
pub use graph::{ctr_aggregate, ctr_relation, graph_aggregate, pgcn_attention};
pub use norm::{BatchNorm, batch_norm, channel_affine, data_batch_norm};
pub use pool::{adaptive_avg_pool, adaptive_bin, max_pool_temporal, narrow_channels};
pub use resize::{resize_bilinear, resize_nearest};
pub use tensor::HostTensor;
pub use volume::{Window3d, conv3d, layer_norm, max_pool3d};
