//! The coop family: the GEMM-shaped convs on cooperative matrices (`kernels/coop/`, written by
//! `tools/gen_coop_kernels.py`), their emulated twins, and the self-check that stands between
//! a context and the real kernels' first use.
//!
//! The real kernels need a driver that runs them right, which nothing on a CPU can show: before
//! a context first runs one, [`coop_check`] runs each on small seeded problems of every shape
//! class it meets (pointwise with and without a temporal stride, K x 1 with padding, dilation
//! and stride, conv3d with strides and padding; every epilogue flag; x staged split and
//! unsplit) and compares with the tiled family on the same adapter. On a disagreement, an
//! error or a non-finite value the family is off for that context: the tiled family's
//! kernels run instead, and why is said once on stderr and by `mmgcn info`.

use mmgcn_reference::HostTensor;

use super::conv::{self, ConvOperands};
pub(crate) use super::gemm::Gemm;
use super::gemm::real_kernels;
pub use super::gemm::{COOP, COOP_8X8, COOP_8X8_EMULATED, COOP_EMULATED, CoopKernels};
use crate::device::{Context, KernelFamily, Precision};
use crate::error::Result;
use crate::gpu_tensor::GpuTensor;
use crate::ops::Activation;
use crate::ops::conv::{Pointwise, Temporal};
use crate::ops::volume::Conv3d;

/// The GEMM kernels of `ctx`'s family: the coop family's once its self-check has passed,
/// the tiled family's when it failed.
pub(crate) fn gemm(ctx: &Context) -> Gemm<'static> {
    match ctx.kernel_family() {
        KernelFamily::Blocked => Gemm::Blocked,
        KernelFamily::Tiled => Gemm::Tiled,
        KernelFamily::CoopEmulated => Gemm::Coop(&COOP_EMULATED),
        KernelFamily::Coop => match coop_check(ctx) {
            Ok(()) => Gemm::Coop(real_kernels(ctx)),
            Err(_) => Gemm::Tiled,
        },
    }
}

/// The coop family's self-check on `ctx`, run the first time it is asked for: `Err` says why
/// the family is off (said once on stderr, when it is found). `Ok` on every other family.
pub fn coop_check(ctx: &Context) -> &std::result::Result<(), String> {
    static NOT_COOP: std::result::Result<(), String> = Ok(());
    if ctx.kernel_family() != KernelFamily::Coop {
        return &NOT_COOP;
    }
    ctx.coop_check_cell().get_or_init(|| {
        let outcome = check_kernels(ctx, real_kernels(ctx));
        if let Err(why) = &outcome {
            eprintln!(
                "mmgcn: the coop kernel family failed its self-check on {} and is off; the \
                 tiled family runs instead: {why}",
                ctx.adapter().name
            );
        }
        outcome
    })
}

/// A small seeded problem: values in [-1, 1) from a xorshift generator.
fn seeded(shape: &[usize], seed: u64) -> HostTensor {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let data = (0..shape.iter().product::<usize>())
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect();
    HostTensor::new(shape.to_vec(), data)
}

/// Runs one problem's op on the kernels given.
type RunOn = Box<dyn Fn(&Context, Gemm<'_>) -> Result<GpuTensor>>;

/// One shape class of the check: runs its op on either family's kernels.
struct Case {
    what: String,
    run: RunOn,
}

/// The check's problems, x stored in `precision`: every kernel, every epilogue flag, tile
/// edges on every axis (70 output channels: two row tiles, the second partial; 40 input
/// channels: a partial depth step; 99 columns: two column tiles).
fn cases(ctx: &Context, precision: Precision) -> Result<Vec<Case>> {
    let mut cases = pointwise_cases(ctx, precision)?;
    cases.extend(temporal_cases(ctx, precision)?);
    cases.push(conv3d_case(ctx, precision)?);
    Ok(cases)
}

fn pointwise_cases(ctx: &Context, precision: Precision) -> Result<Vec<Case>> {
    let x = |shape: &[usize], seed| GpuTensor::upload_as(ctx, &seeded(shape, seed), precision);
    let w = |shape: &[usize], seed| GpuTensor::upload_as(ctx, &seeded(shape, seed), Precision::F32);
    let mut cases = Vec::new();
    // Pointwise: bias, residual and ReLU at stride 1; a temporal stride of 2, bias only.
    for (n, cin, cout, t, v, stride) in [
        (2usize, 40usize, 70usize, 9usize, 11usize, 1usize),
        (1, 33, 20, 10, 7, 2),
    ] {
        let out = [n, cout, t.div_ceil(stride), v];
        let (x, w, b) = (x(&[n, cin, t, v], 1)?, w(&[cout, cin], 2)?, w(&[cout], 3)?);
        let residual = (stride == 1)
            .then(|| x_like(ctx, &out, precision))
            .transpose()?;
        let act = if stride == 1 {
            Activation::Relu
        } else {
            Activation::None
        };
        let p = Pointwise {
            t_stride: stride,
            act,
        };
        cases.push(Case {
            what: format!("pointwise_conv x ({n}, {cin}, {t}, {v}) -> {cout}, stride {stride}"),
            run: Box::new(move |ctx, g| {
                let operands = ConvOperands::new(&x, &w, Some(&b), residual.as_ref());
                conv::pointwise_conv_in(ctx, (g, None), out, operands, p)
            }),
        });
    }
    Ok(cases)
}

fn temporal_cases(ctx: &Context, precision: Precision) -> Result<Vec<Case>> {
    let x = |shape: &[usize], seed| GpuTensor::upload_as(ctx, &seeded(shape, seed), precision);
    let w = |shape: &[usize], seed| GpuTensor::upload_as(ctx, &seeded(shape, seed), Precision::F32);
    let mut cases = Vec::new();
    // K x 1: 9 taps padded 4 with a residual; 5 taps dilated 2, stride 2, ReLU.
    for (cin, cout, t, v, k, dilation, stride) in [
        (24usize, 36usize, 20usize, 5usize, 9usize, 1usize, 1usize),
        (16, 66, 17, 3, 5, 2, 2),
    ] {
        let padding = (k - 1) * dilation / 2;
        let t_out = (t + 2 * padding - dilation * (k - 1) - 1) / stride + 1;
        let out = [1, cout, t_out, v];
        let (x, w, b) = (
            x(&[1, cin, t, v], 5)?,
            w(&[cout, cin, k], 6)?,
            w(&[cout], 7)?,
        );
        let residual = (stride == 1)
            .then(|| x_like(ctx, &out, precision))
            .transpose()?;
        let act = if stride == 1 {
            Activation::None
        } else {
            Activation::Relu
        };
        let p = Temporal {
            stride,
            dilation,
            padding,
            groups: 1,
            act,
        };
        cases.push(Case {
            what: format!("temporal_conv x (1, {cin}, {t}, {v}) -> {cout}, {k} taps, dilation {dilation}, stride {stride}"),
            run: Box::new(move |ctx, g| {
                let operands = ConvOperands::new(&x, &w, Some(&b), residual.as_ref());
                conv::temporal_conv_in(ctx, (g, None), out, operands, p)
            }),
        });
    }
    Ok(cases)
}

fn conv3d_case(ctx: &Context, precision: Precision) -> Result<Case> {
    let x = |shape: &[usize], seed| GpuTensor::upload_as(ctx, &seeded(shape, seed), precision);
    let w = |shape: &[usize], seed| GpuTensor::upload_as(ctx, &seeded(shape, seed), Precision::F32);
    // conv3d: 3 x 3 x 3 taps, strides (1, 2, 2), padding 1, ReLU.
    let (xs, ws) = ([1, 3, 4, 9, 10], [24, 3, 3, 3, 3]);
    let p = Conv3d {
        stride: [1, 2, 2],
        padding: [1; 3],
        act: Activation::Relu,
    };
    let out = [1, 24, 4, 5, 5];
    let (x, w, b) = (x(&xs, 8)?, w(&ws, 9)?, w(&[24], 10)?);
    Ok(Case {
        what: format!("conv3d x {xs:?}, w {ws:?}, stride (1, 2, 2)"),
        run: Box::new(move |ctx, g| {
            super::volume::conv3d_in(ctx, (g, None), out, &x, &w, Some(&b), p)
        }),
    })
}

/// A residual for an output of `shape`.
fn x_like(ctx: &Context, shape: &[usize], precision: Precision) -> Result<GpuTensor> {
    GpuTensor::upload_as(ctx, &seeded(shape, 11), precision)
}

/// Runs every shape class on `kernels` and on the tiled family, in f32 storage and (in an f16
/// context) f16 too: `Err` names the first class that disagrees, errs or is not finite.
pub fn check_kernels(ctx: &Context, kernels: &CoopKernels) -> std::result::Result<(), String> {
    let mut precisions = vec![Precision::F32];
    if ctx.precision() == Precision::F16 {
        precisions.push(Precision::F16);
    }
    for precision in precisions {
        // The bound: the split halves carry about 22 bits of each operand (f32 storage);
        // f16 storage rounds each output once, 2^-11 of the largest.
        let bound = match precision {
            Precision::F32 => 1e-4,
            Precision::F16 => 2e-3,
        };
        for case in cases(ctx, precision).map_err(|e| e.to_string())? {
            let coop = (case.run)(ctx, Gemm::Coop(kernels)).and_then(|y| y.download(ctx));
            let tiled = (case.run)(ctx, Gemm::Tiled).and_then(|y| y.download(ctx));
            let (coop, tiled) = match (coop, tiled) {
                (Ok(c), Ok(t)) => (c, t),
                (Err(e), _) => return Err(format!("{} ({precision}): {e}", case.what)),
                (_, Err(e)) => return Err(format!("{} ({precision}), tiled: {e}", case.what)),
            };
            compare(coop.data(), tiled.data(), bound)
                .map_err(|e| format!("{} ({precision}): {e}", case.what))?;
        }
    }
    Ok(())
}

/// `Err` unless every value of `coop` is finite and within `bound` of the largest |tiled|.
fn compare(coop: &[f32], tiled: &[f32], bound: f64) -> std::result::Result<(), String> {
    let scale = tiled.iter().fold(0f64, |m, &v| m.max((v as f64).abs()));
    if !(scale > 0.0 && scale.is_finite()) {
        return Err(format!(
            "the tiled family's output has scale {scale}: the adapter did not run the check"
        ));
    }
    if let Some(i) = coop.iter().position(|v| !v.is_finite()) {
        return Err(format!("coop output {i} is {}", coop[i]));
    }
    let worst = coop
        .iter()
        .zip(tiled)
        .map(|(&c, &t)| (c as f64 - t as f64).abs())
        .fold(0f64, f64::max);
    if worst > bound * scale {
        return Err(format!(
            "the coop kernels differ from the tiled family by {:.2e} of the output's scale \
             (bound {bound:.0e})",
            worst / scale
        ));
    }
    Ok(())
}
