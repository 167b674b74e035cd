//! The wgpu wrappers of the sinusoidal encoding.
//! Parameters and shape rules: [`crate::ops::encoding`]; kernels: `kernels/`.

use super::dispatch_elements;
use super::params::*;
use crate::device::Overrides;
use crate::device::kernel;
use crate::device::{Context, Kernel};
use crate::error::Result;
use crate::gpu_tensor::GpuTensor;
use crate::ops::encoding::*;
use crate::ops::nctv;

const SINUSOIDAL: Kernel = kernel!(sinusoidal_encoding);

/// `y[n, c*2F + 2k + s, t, v] = (sin, cos)[s](beta * x[n, c, t, v] / alpha^(k/F))`, F = out_dim / (2C).
///
/// x: (N, C, T, V); scales: (F, 2) from [`Sinusoidal::scales`] (uploaded at load time);
/// y: (N, out_dim, T, V). Kernel `kernels/shared/sinusoidal_encoding.wgsl`.
pub fn sinusoidal_encoding(
    ctx: &Context,
    out: [usize; 4],
    x: &GpuTensor,
    scales: &GpuTensor,
    p: Sinusoidal,
) -> Result<GpuTensor> {
    const OP: &str = "sinusoidal_encoding";
    let [n, c, t, v] = nctv(OP, "x", x.shape())?;
    let f = p.frequencies(c);
    // In the precision of its input: f32 in an f16 context, whose argument x * scale needs it.
    let y = GpuTensor::uninit_as(ctx, OP, &out, x.precision())?;
    dispatch_elements(
        ctx,
        &SINUSOIDAL,
        &Overrides::new(),
        n * c * f * t * v,
        {
            let [len, c, f, tv] = u32s(OP, [n * c * f * t * v, c, f, t * v])?;
            EncodingParams { len, c, f, tv }
        },
        &[x.binding(), scales.binding(), y.binding()],
    )?;
    Ok(y)
}
