//! f16 storage against PyTorch's own half precision: on each golden fixture, the logits of an
//! executor that stores f16 are at most 1.5x as far from the float64 reference as PyTorch's
//! `.half()` forward of the same weights and inputs (`tests/fixtures/torch_f16.json`, written
//! by `training/torch_f16_error.py`), on both kernel families.
//!
//! The early-fusion MMGCN variant's conditioning makes one figure a lottery: one f16 rounding
//! of its inputs moves PyTorch's own error from 0.12 to 0.24-0.57, and storing a single layer
//! in f16 rather than f32 moves ours 3x. There the test compares medians over eight seeded
//! draws of the inputs, each value scaled by (1 + 2^-11 u), the same draws PyTorch's figures
//! were measured on; each draw's reference is the reference executor's forward of that draw.

mod common;

use common::fixtures::{self, Fixture};
use mmgcn::HostTensor;
use mmgcn::backend::{Backend, Reference};
use mmgcn::model::Model;
use mmgcn_reference::ErrorStats;

/// How far from PyTorch's f16 error an f16 executor may be.
const TIMES_TORCH_F16: f64 = 1.5;

const TORCH_F16: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/torch_f16.json");

/// PyTorch's recorded f16 figures of `case` (`training/torch_f16_error.py`).
fn torch_f16(case: &str) -> serde_json::Value {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(TORCH_F16).unwrap()).unwrap();
    v["cases"][case].clone()
}

fn torch_f16_error(case: &str) -> f64 {
    let path = TORCH_F16;
    torch_f16(case)["logits_max_abs"]
        .as_f64()
        .unwrap_or_else(|| panic!("{path} has no PyTorch f16 error for {case}"))
}

fn check<B: Backend>(b: &B, f: &Fixture) {
    let model = Model::load(&f.weights, b, None, None).unwrap();
    let image = model.takes_images().then(|| f.tensor("image"));
    let logits = model.run(b, f.tensor("motion"), image).unwrap();
    let e = ErrorStats::between(logits.data(), f.tensor("logits").data());
    let torch = torch_f16_error(&f.name);
    eprintln!(
        "{} {}: f16 logits max abs {:.3e}, PyTorch .half() {torch:.3e}: {:.2}x",
        f.name,
        b.describe(),
        e.max_abs,
        e.max_abs / torch
    );
    assert!(
        e.non_finite == 0 && e.max_abs <= TIMES_TORCH_F16 * torch,
        "{} on {}: f16 logits max abs {:.3e} is {:.2}x PyTorch's f16 error {torch:.3e}",
        f.name,
        b.describe(),
        e.max_abs,
        e.max_abs / torch
    );
}

fn full_pgcn_f16_within_pytorchs<B: Backend>(b: &B) {
    if let Some(f) = fixtures::full("pgcn_full_T64") {
        check(b, &f);
    }
}

fn full_tfgcn_f16_within_pytorchs<B: Backend>(b: &B) {
    if let Some(f) = fixtures::full("tfgcn_full_T64") {
        check(b, &f);
    }
}

fn reduced_mmgcn_f16_within_pytorchs<B: Backend>(b: &B) {
    if let Some(f) = fixtures::full("mmgcn_reduced_T90") {
        check(b, &f);
    }
}

fn tiny_cases_f16_within_pytorchs<B: Backend>(b: &B) {
    for case in ["pgcn_tiny_T26", "tfgcn_tiny_T23", "mmgcn_tiny_T27"] {
        check(b, &fixtures::tiny(case));
    }
    check(b, &fixtures::variant("mmgcn_mid_tiny_T27"));
    check(b, &fixtures::variant("mmgcn_projected_tiny_T27"));
}

/// The inputs of draw `d`, as `training/torch_f16_error.py` makes them: every value x scaled by
/// f32(1 + noise * u), u in [-1, 1) from xorshift64 seeded by 2d + 1 (motion) or 2d + 2 (image).
fn perturbed(t: &HostTensor, seed: u64, noise: f64) -> HostTensor {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let data = t
        .data()
        .iter()
        .map(|&x| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let u = (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
            x * (1.0 + noise * u) as f32
        })
        .collect();
    HostTensor::new(t.shape().to_vec(), data)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// The reference executor's logits of each of `f`'s `n` draws: the same for every executor's
/// arm, so computed by the first arm that asks and kept.
fn drawn_references(f: &Fixture, n: usize, noise: f64) -> std::sync::Arc<Vec<HostTensor>> {
    use std::collections::HashMap;
    use std::sync::{Arc, Mutex, OnceLock};
    type Kept = Mutex<HashMap<String, Arc<OnceLock<Arc<Vec<HostTensor>>>>>>;
    static KEPT: OnceLock<Kept> = OnceLock::new();
    let cell = Arc::clone(
        KEPT.get_or_init(Default::default)
            .lock()
            .unwrap()
            .entry(f.name.clone())
            .or_default(),
    );
    Arc::clone(cell.get_or_init(|| {
        let reference = Model::load(&f.weights, &Reference, None, None).unwrap();
        let wants = (0..n as u64).map(|d| {
            let motion = perturbed(f.tensor("motion"), 2 * d + 1, noise);
            let image = perturbed(f.tensor("image"), 2 * d + 2, noise);
            reference.run(&Reference, &motion, Some(&image)).unwrap()
        });
        Arc::new(wants.collect())
    }))
}

/// Median over PyTorch's draws of `b`'s f16 error, each against the reference executor's
/// forward of the same draw, held to 1.5x the median of PyTorch's own.
fn check_drawn<B: Backend>(b: &B, f: &Fixture) {
    let draws = &torch_f16(&f.name)["draws"];
    let noise = draws["noise"].as_f64().expect("draws.noise");
    let torch: Vec<f64> = draws["errors"]
        .as_array()
        .expect("draws.errors")
        .iter()
        .map(|e| e.as_f64().unwrap())
        .collect();
    let model = Model::load(&f.weights, b, None, None).unwrap();
    let wants = drawn_references(f, torch.len(), noise);
    let ours: Vec<f64> = (0..torch.len() as u64)
        .map(|d| {
            let motion = perturbed(f.tensor("motion"), 2 * d + 1, noise);
            let image = perturbed(f.tensor("image"), 2 * d + 2, noise);
            let want = &wants[d as usize];
            let got = model.run(b, &motion, Some(&image)).unwrap();
            let e = ErrorStats::between(got.data(), want.data());
            assert_eq!(e.non_finite, 0, "{} draw {d}: non-finite logits", f.name);
            e.max_abs
        })
        .collect();
    let (ours_m, torch_m) = (median(ours.clone()), median(torch.clone()));
    let list = |v: &[f64]| {
        v.iter()
            .map(|e| format!("{e:.2e}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    eprintln!(
        "{} {}: f16 logits max abs over {} draws, median {ours_m:.3e} (PyTorch .half() \
         {torch_m:.3e}: {:.2}x); ours [{}], PyTorch's [{}]",
        f.name,
        b.describe(),
        ours.len(),
        ours_m / torch_m,
        list(&ours),
        list(&torch)
    );
    assert!(
        ours_m <= TIMES_TORCH_F16 * torch_m,
        "{} on {}: median f16 logits max abs {ours_m:.3e} over {} draws is {:.2}x PyTorch's \
         median {torch_m:.3e}",
        f.name,
        b.describe(),
        ours.len(),
        ours_m / torch_m
    );
}

fn early_mmgcn_f16_within_pytorchs_over_draws<B: Backend>(b: &B) {
    check_drawn(b, &fixtures::variant("mmgcn_early_tiny_T27"));
}

per_executor!(
    f16_golden;
    full_pgcn_f16_within_pytorchs,
    full_tfgcn_f16_within_pytorchs,
    reduced_mmgcn_f16_within_pytorchs,
    tiny_cases_f16_within_pytorchs,
    early_mmgcn_f16_within_pytorchs_over_draws,
);
