//! The coop family's guards: asking for it where the adapter has no cooperative matrices is an
//! error naming what the adapter reports, and its self-check (run before a context first uses
//! the real kernels) passes on kernels that agree with the tiled family and refuses ones that
//! do not. The real kernels cannot run here (lavapipe reports no cooperative matrices), so the
//! check is proven on their emulated twins, which share its every line but the cooperative
//! operations.
#![cfg(feature = "gpu")]

mod common;

use mmgcn::backend::coop::{COOP_8X8_EMULATED, COOP_EMULATED, CoopKernels, check_kernels};
use mmgcn::device::{AdapterChoice, Context, DeviceOptions, KernelChoice, Precision};

fn context(kernels: KernelChoice, precision: Precision) -> Option<mmgcn::Result<Context>> {
    let choice = AdapterChoice::from_env().unwrap_or(AdapterChoice::Fallback);
    let options = DeviceOptions {
        kernels,
        precision,
        ..DeviceOptions::default()
    };
    let ctx = Context::with_options(&choice, options);
    match &ctx {
        Err(e) if !common::in_ci() && e.to_string().contains("adapter") => {
            eprintln!("skipping: {e}");
            None
        }
        _ => Some(ctx),
    }
}

#[test]
fn coop_without_cooperative_matrices_names_what_the_adapter_reports() {
    let Some(ctx) = context(KernelChoice::Coop, Precision::F32) else {
        return;
    };
    let Err(e) = ctx else {
        // An adapter with a fitting configuration: nothing to refuse.
        return;
    };
    let e = e.to_string();
    assert!(
        e.contains("kernel family coop")
            && e.contains("16x16x16 or 8x8x8 F16 -> F32")
            && e.contains("reports"),
        "{e}"
    );
}

/// The twins with B's fragments read column-major where they were stored row-major: what a
/// `coopLoad` in place of a `coopLoadT` would do.
fn transposed_b(kernels: &CoopKernels) -> CoopKernels {
    kernels.edited(|source| {
        let mut s = source.to_string();
        for k in 0..4 {
            for c in 0..4 {
                s = s.replace(
                    &format!("fb.at + (k0 + {k}u) * fb.stride + (col + {c}u)]"),
                    &format!("fb.at + (col + {c}u) * fb.stride + (k0 + {k}u)]"),
                );
            }
        }
        assert!(s != source, "the edit found no read of B to transpose");
        s
    })
}

/// The check on `kernels` in an f16 context (so it covers x staged split, from f32 inputs,
/// and unsplit, from f16 ones): it passes them, and refuses their deliberately wrong variants.
fn check_passes_and_refuses_wrong_variants(kernels: &CoopKernels) {
    let Some(ctx) = context(KernelChoice::CoopEmulated, Precision::F16) else {
        return;
    };
    let ctx = ctx.expect("a coop-emulated context on the test adapter");
    check_kernels(&ctx, kernels).expect("the twins agree with the tiled family");

    let e = check_kernels(&ctx, &transposed_b(kernels)).unwrap_err();
    assert!(
        e.contains("differ from the tiled family") && e.contains("pointwise_conv"),
        "{e}"
    );

    // A subgroup arrangement the kernels were not written for stores NaN: refused.
    let misarranged =
        kernels.edited(|s| s.replace("let arranged = true;", "let arranged = false;"));
    let e = check_kernels(&ctx, &misarranged).unwrap_err();
    assert!(e.contains("is NaN"), "{e}");
}

#[test]
fn self_check_of_16x16_fragments_passes_agreeing_kernels_and_refuses_wrong_ones() {
    check_passes_and_refuses_wrong_variants(&COOP_EMULATED);
}

#[test]
fn self_check_of_8x8_fragments_passes_agreeing_kernels_and_refuses_wrong_ones() {
    check_passes_and_refuses_wrong_variants(&COOP_8X8_EMULATED);
}
