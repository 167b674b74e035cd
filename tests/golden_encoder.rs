//! The PGCN and TFGCN encoders against the golden fixtures (the authors' PyTorch code in
//! float64), layer by layer, on every executor (the test adapter, the native CPU executor and the
//! reference).
//!
//! Tolerance, per stored tensor: max-abs error vs the float64 reference at most 4x PyTorch's
//! own float32 error on the same case ([`Fixture::check`]).

mod common;

use common::fixtures::{self, Fixture};
use mmgcn::backend::Backend;
use mmgcn::layout::Layout;
use mmgcn::model::{MotionEncoder, Taps};

fn check_encoder<B: Backend>(b: &B, f: &Fixture) {
    let model = MotionEncoder::load_encoder_only(&f.weights, b, &Layout::bimacs()).unwrap();
    let motion = b.upload_f32(f.tensor("motion")).unwrap();
    // Exactly the stored activations, so the units run fused as in a plain forward.
    let mut taps = Taps::names(
        f.torch_err
            .keys()
            .filter_map(|k| k.strip_prefix("act."))
            .map(str::to_string),
    );
    model.forward(b, &motion, &mut taps).unwrap();
    let mut worst: f64 = 0.0;
    let mut checked = 0;
    for (name, t) in &taps.tensors {
        // Taps finer than the fixture's (a unit's gcn1) are for the debug mode.
        let key = format!("act.{name}");
        if f.torch_err.contains_key(&key) {
            worst = worst.max(f.check(&b.describe(), &key, &b.download(t).unwrap()));
            checked += 1;
        }
    }
    assert_eq!(checked, 11, "data_bn and ten units checked");
    eprintln!("{} {}: worst ratio {worst:.3}", f.name, b.describe());
}

fn tiny_pgcn_encoder_matches_golden<B: Backend>(b: &B) {
    check_encoder(b, &fixtures::tiny("pgcn_tiny_T26"));
}

fn tiny_tfgcn_encoder_matches_golden<B: Backend>(b: &B) {
    check_encoder(b, &fixtures::tiny("tfgcn_tiny_T23"));
}

fn tiny_mmgcn_motion_encoder_matches_golden<B: Backend>(b: &B) {
    check_encoder(b, &fixtures::tiny("mmgcn_tiny_T27"));
}

/// Full width (f16 weights, T = 64, N = 2), read from `MMGCN_FIXTURES`.
fn full_pgcn_encoder_matches_golden<B: Backend>(b: &B) {
    if let Some(f) = fixtures::full("pgcn_full_T64") {
        check_encoder(b, &f);
    }
}

fn full_tfgcn_encoder_matches_golden<B: Backend>(b: &B) {
    if let Some(f) = fixtures::full("tfgcn_full_T64") {
        check_encoder(b, &f);
    }
}

/// MMGCN's motion encoder at widths / 4, T = 90 (strided layers 45, 23).
fn reduced_mmgcn_motion_encoder_matches_golden<B: Backend>(b: &B) {
    if let Some(f) = fixtures::full("mmgcn_reduced_T90") {
        check_encoder(b, &f);
    }
}

per_executor!(
    reference;
    tiny_pgcn_encoder_matches_golden,
    tiny_tfgcn_encoder_matches_golden,
    tiny_mmgcn_motion_encoder_matches_golden,
    full_pgcn_encoder_matches_golden,
    full_tfgcn_encoder_matches_golden,
    reduced_mmgcn_motion_encoder_matches_golden,
);
