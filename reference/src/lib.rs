//! The CPU reference of every op in `mmgcn`: each one a direct loop over its definition,
//! accumulating in f64, written for obviousness rather than speed. Nothing here shares a code
//! path with the WGSL kernels; the kernels and whole models are checked against it.
//!
//! Layouts follow PyTorch: activations are `(N, C, T, V)` row-major (V fastest).

pub mod compare;
pub mod conv;
pub mod elementwise;
pub mod encoding;
pub mod norm;
pub mod tensor;

pub use compare::ErrorStats;
pub use conv::{Conv2dParams, conv2d};
pub use elementwise::{add, concat_channels, relu, sigmoid, tanh};
pub use encoding::sinusoidal_encoding;
pub use norm::{BatchNorm, batch_norm, channel_affine, data_batch_norm};
pub use tensor::HostTensor;
