//! The PGCN and TFGCN encoders against the golden fixtures (the authors' PyTorch code in
//! float64), layer by layer, on the GPU backend (the test adapter) and on the CPU reference.
//!
//! Tolerance, per stored tensor: max-abs error vs the float64 reference at most 4x PyTorch's
//! own float32 error on the same case ([`Fixture::check`]).

mod common;

use common::fixtures::{self, Fixture};
use common::gpu;
use mmgcn::backend::{Backend, Cpu};
use mmgcn::graph::Graph;
use mmgcn::model::{MotionEncoder, Taps};

fn check_encoder<B: Backend>(b: &B, f: &Fixture) {
    let model = MotionEncoder::load_encoder_only(&f.weights, b, &Graph::bimacs()).unwrap();
    let motion = b.upload(f.tensor("motion")).unwrap();
    let mut taps = Taps::all();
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

#[test]
fn tiny_pgcn_encoder_matches_golden_on_both_backends() {
    let f = fixtures::tiny("pgcn_tiny_T26");
    check_encoder(&Cpu, &f);
    if let Some(g) = gpu() {
        check_encoder(&g, &f);
    }
}

#[test]
fn tiny_tfgcn_encoder_matches_golden_on_both_backends() {
    let f = fixtures::tiny("tfgcn_tiny_T23");
    check_encoder(&Cpu, &f);
    if let Some(g) = gpu() {
        check_encoder(&g, &f);
    }
}

#[test]
fn tiny_mmgcn_motion_encoder_matches_golden_on_both_backends() {
    let f = fixtures::tiny("mmgcn_tiny_T27");
    check_encoder(&Cpu, &f);
    if let Some(g) = gpu() {
        check_encoder(&g, &f);
    }
}

/// Full width (f16 weights, T = 64, N = 2), read from `MMGCN_FIXTURES`.
#[test]
fn full_pgcn_encoder_matches_golden_on_both_backends() {
    let Some(f) = fixtures::full("pgcn_full_T64") else {
        return;
    };
    check_encoder(&Cpu, &f);
    if let Some(g) = gpu() {
        check_encoder(&g, &f);
    }
}

#[test]
fn full_tfgcn_encoder_matches_golden_on_both_backends() {
    let Some(f) = fixtures::full("tfgcn_full_T64") else {
        return;
    };
    check_encoder(&Cpu, &f);
    if let Some(g) = gpu() {
        check_encoder(&g, &f);
    }
}

/// MMGCN's motion encoder at widths / 4, T = 90 (strided layers 45, 23).
#[test]
fn reduced_mmgcn_motion_encoder_matches_golden_on_both_backends() {
    let Some(f) = fixtures::full("mmgcn_reduced_T90") else {
        return;
    };
    check_encoder(&Cpu, &f);
    if let Some(g) = gpu() {
        check_encoder(&g, &f);
    }
}
