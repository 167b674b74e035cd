//! The CPU reference of every op in `mmgcn`: each one a direct loop over its definition, on
//! f64 tensors from input to output (no value passes through f32 on the way), written for
//! obviousness rather than speed. Where the authors' PyTorch code itself rounds a constant to
//! float32 even in a float64 run (the sinusoidal frequencies, the nearest resize's scale),
//! the op says so and does the same. Nothing here shares a code
//! path with the WGSL kernels; the kernels and whole models are checked against it.
//!
//! Layouts follow PyTorch: activations are `(N, C, T, V)` row-major (V fastest).
//!
//! ```
//! use mmgcn_reference::{conv2d, Conv2dParams, HostTensor};
//! // A 3-tap temporal conv over one channel, T = 4, V = 1, zero padded.
//! let x = HostTensor::new([1, 1, 4, 1], vec![1.0f64, 2.0, 3.0, 4.0]);
//! let w = HostTensor::new([1, 1, 3, 1], vec![1.0, 1.0, 1.0]);
//! let y = conv2d(&x, &w, None, Conv2dParams { padding: (1, 0), ..Default::default() });
//! assert_eq!(y.data(), &[3.0, 6.0, 9.0, 7.0]);
//! ```

pub mod compare;
pub mod conv;
pub mod elementwise;
pub mod encoding;
pub mod graph_conv;
pub mod layout;
pub mod normalization;
pub mod pool;
pub mod resize;
pub mod tensor;
pub mod volume;

pub use compare::ErrorStats;
pub use conv::{Conv2dParams, conv2d};
pub use elementwise::{add, relu, sigmoid, tanh};
pub use encoding::{sinusoidal_encoding, sinusoidal_frequency};
pub use graph_conv::{ctr_aggregate, ctr_relation, graph_aggregate, pgcn_attention};
pub use layout::{concat_channels, narrow_channels};
pub use normalization::{BatchNorm, batch_norm, channel_affine, data_batch_norm, layer_norm};
pub use pool::{adaptive_avg_pool, adaptive_bin, max_pool_temporal};
pub use resize::{nearest_source, resize_bilinear, resize_nearest};
pub use tensor::{Element, HostTensor};
pub use volume::{Window3d, conv3d, max_pool3d};

/// The old module names, kept for one release: the files are named as the crate's op groups.
#[deprecated(note = "renamed graph_conv")]
pub use graph_conv as graph;
#[deprecated(note = "renamed normalization")]
pub use normalization as norm;
