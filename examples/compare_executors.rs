//! One op on every executor at hand, against the reference: what a kernel author checks first.
//! The same `Backend` call runs on the wgpu adapter (when one opens, and again storing f16
//! where it has SHADER_F16), the native CPU executor and the f64 reference.
//!
//! ```text
//! cargo run --release --example compare_executors
//! ```

use std::sync::Arc;

use mmgcn::HostTensor;
use mmgcn::backend::{Backend, BackendImpl, Cpu, Gpu, Reference};
use mmgcn::device::{AdapterChoice, Context, DeviceOptions, Precision};
use mmgcn::ops::Activation;
use mmgcn::ops::conv::Temporal;
use mmgcn_reference::ErrorStats;

/// A 9x1 temporal conv (64 -> 64 channels, T = 120, 26 nodes) with bias and ReLU on `b`.
fn conv<B: Backend>(
    b: &B,
    x: &HostTensor,
    w: &HostTensor,
    bias: &HostTensor,
) -> mmgcn::Result<HostTensor> {
    let p = Temporal {
        padding: 4,
        act: Activation::Relu,
        ..Temporal::default()
    };
    let y = b.temporal_conv(
        &b.upload(x)?,
        &b.upload(w)?,
        Some(&b.upload(bias)?),
        None,
        p,
    )?;
    b.download(&y)
}

fn main() -> mmgcn::Result<()> {
    let x = HostTensor::from_fn([1, 64, 120, 26], |i| {
        ((i * 7919) % 1000) as f32 / 500.0 - 1.0
    });
    let w = HostTensor::from_fn([64, 64, 9], |i| {
        ((i * 104729) % 1000) as f32 / 12000.0 - 0.04
    });
    let bias = HostTensor::from_fn([64], |i| i as f32 * 0.01);
    let want = conv(&Reference, &x, &w, &bias)?;
    let report = |name: &str, got: &HostTensor| {
        println!(
            "{name:<56} {}",
            ErrorStats::between(got.data(), want.data())
        );
    };
    report(&Cpu::new().describe(), &conv(&Cpu::new(), &x, &w, &bias)?);
    match Context::new(&AdapterChoice::Auto) {
        Ok(ctx) => {
            let gpu = Gpu::new(Arc::new(ctx));
            report(&gpu.describe(), &conv(&gpu, &x, &w, &bias)?);
        }
        Err(e) => println!("no wgpu adapter: {e}"),
    }
    // f16 storage: inputs and weights rounded to f16 on upload, the sums in f32 (expect ~1e-3).
    let f16 = DeviceOptions {
        precision: Precision::F16,
        ..DeviceOptions::default()
    };
    match Context::with_options(&AdapterChoice::Auto, f16) {
        Ok(ctx) => {
            let gpu = Gpu::new(Arc::new(ctx));
            report(&gpu.describe(), &conv(&gpu, &x, &w, &bias)?);
        }
        Err(e) => println!("no f16 wgpu adapter: {e}"),
    }
    Ok(())
}
