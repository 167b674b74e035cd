//! Whole models against the golden fixtures (the authors' PyTorch code in float64): logits
//! and every stored activation, on the GPU backend (the test adapter) and the CPU reference.
//! Tolerance per tensor: max-abs error at most 4x PyTorch's own float32 error on the case.

mod common;

use common::fixtures::{self, Fixture};
use common::gpu;
use mmgcn::backend::{Backend, Cpu};
use mmgcn::graph::Graph;
use mmgcn::model::{Pgcn, Taps, Tfgcn};

/// Runs `forward` (a loaded model's) on the fixture's motion and checks logits and every
/// stored activation.
fn check<B: Backend>(
    b: &B,
    f: &Fixture,
    forward: impl Fn(&B::Tensor, &mut Taps<B::Tensor>) -> mmgcn::Result<B::Tensor>,
) {
    let motion = b.upload(f.tensor("motion")).unwrap();
    let mut taps = Taps::all();
    let logits = forward(&motion, &mut taps).unwrap();
    let mut checked = 0;
    for (name, t) in &taps.tensors {
        let key = format!("act.{name}");
        if f.torch_err.contains_key(&key) {
            f.check(&b.describe(), &key, &b.download(t).unwrap());
            checked += 1;
        }
    }
    f.check(&b.describe(), "logits", &b.download(&logits).unwrap());
    // Every stored activation of the fixture was produced and checked.
    let stored = f.torch_err.keys().filter(|k| k.starts_with("act.")).count();
    assert_eq!(
        checked, stored,
        "{}: all stored activations checked",
        f.name
    );
}

fn check_tfgcn<B: Backend>(b: &B, f: &Fixture) {
    let model = Tfgcn::load(&f.weights, b, &Graph::bimacs()).unwrap();
    check(b, f, |x, taps| model.forward(b, x, taps));
}

fn check_pgcn<B: Backend>(b: &B, f: &Fixture) {
    let model = Pgcn::load(&f.weights, b, &Graph::bimacs()).unwrap();
    check(b, f, |x, taps| model.forward(b, x, taps));
}

#[test]
fn tiny_tfgcn_matches_golden_on_both_backends() {
    let f = fixtures::tiny("tfgcn_tiny_T23");
    check_tfgcn(&Cpu, &f);
    if let Some(g) = gpu() {
        check_tfgcn(&g, &f);
    }
}

#[test]
fn full_tfgcn_matches_golden_on_both_backends() {
    let Some(f) = fixtures::full("tfgcn_full_T64") else {
        return;
    };
    check_tfgcn(&Cpu, &f);
    if let Some(g) = gpu() {
        check_tfgcn(&g, &f);
    }
}

#[test]
fn tiny_pgcn_matches_golden_on_both_backends() {
    let f = fixtures::tiny("pgcn_tiny_T26");
    check_pgcn(&Cpu, &f);
    if let Some(g) = gpu() {
        check_pgcn(&g, &f);
    }
}

#[test]
fn full_pgcn_matches_golden_on_both_backends() {
    let Some(f) = fixtures::full("pgcn_full_T64") else {
        return;
    };
    check_pgcn(&Cpu, &f);
    if let Some(g) = gpu() {
        check_pgcn(&g, &f);
    }
}
