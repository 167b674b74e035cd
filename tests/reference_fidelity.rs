//! The reference against the authors' float64 forward, to the last bit the fixtures keep.
//!
//! Every golden case stores the float64 run's outputs rounded to float32 (or, for the cases of
//! `training/golden_authors.py`, in float64). A stored f32 value is within half an ulp of the
//! float64 value it rounds, so a reference that computes what the authors' code computes, in
//! f64, is within half an ulp of every stored value plus its own f64 rounding: here at most
//! [`EXCESS`] of the tensor's largest magnitude beyond the half ulp. One value rounded to f32
//! anywhere on the reference's path (a folded weight, a stored activation, a constant) shows
//! as ~6e-8 relative, hundreds of times that.

mod common;

use common::fixtures::{self, Fixture};
use mmgcn::HostTensor;
use mmgcn::backend::{Backend, Reference};
use mmgcn::layout::Layout;
use mmgcn::model::{Model, ModelKind, Taps};

/// What the reference may be off by beyond the stored values' own rounding, relative to the
/// tensor's largest magnitude. f64 carries 1.1e-16 per rounding; 1e-9 leaves a margin of
/// millions of roundings (a conv sums thousands of products, the models are ~40 layers deep)
/// and is still 60 times below one f32 rounding.
const EXCESS: f64 = 1e-9;

/// How far `got` is from the stored `want` beyond the storage rounding: the largest
/// `|got - want| - (half an ulp of want if want was stored in f32)`, over the largest |want|.
fn excess(got: &HostTensor<f64>, want: &HostTensor<f64>, stored_f32: bool) -> f64 {
    assert_eq!(got.shape(), want.shape());
    let scale = want
        .data()
        .iter()
        .fold(0f64, |m, v| m.max(v.abs()))
        .max(1e-300);
    let worst = got
        .data()
        .iter()
        .zip(want.data())
        .map(|(&g, &w)| {
            let half_ulp = if stored_f32 {
                let a = (w as f32).abs();
                (a.next_up() as f64 - a as f64) / 2.0
            } else {
                0.0
            };
            ((g - w).abs() - half_ulp).max(0.0)
        })
        .fold(0f64, f64::max);
    worst / scale
}

/// `act.data_bn` is stored (N, V*C, T); the reference taps it as (N, C, T, V).
fn as_stored(f: &Fixture, key: &str, t: HostTensor<f64>) -> HostTensor<f64> {
    if key != "act.data_bn" {
        return t;
    }
    let m = f.tensor("motion").shape();
    let (c, v) = (m[1], m[3]);
    let s = t.shape().to_vec();
    let (n, tt) = (s[0], s[2]);
    HostTensor::from_fn([n, v * c, tt], |i| {
        let ti = i % tt;
        let ch = (i / tt) % (v * c);
        let ni = i / (tt * v * c);
        t.data()[((ni * c + ch % c) * tt + ti) * v + ch / c]
    })
}

/// Runs the reference on the fixture and checks the logits and every stored activation.
/// Returns the worst excess.
fn check(f: &Fixture, kind: ModelKind) -> f64 {
    check_in(f, kind, None)
}

fn check_in(f: &Fixture, kind: ModelKind, layout: Option<&Layout>) -> f64 {
    let b = Reference;
    let model = Model::load(&f.weights, &b, layout, Some(kind)).unwrap();
    let motion = b.upload_f32(f.tensor("motion")).unwrap();
    let image = model
        .takes_images()
        .then(|| b.upload(f.tensor("image")).unwrap());
    let mut taps = Taps::names(
        f.torch_err
            .keys()
            .map(|k| k.strip_prefix("act.").unwrap_or(k).to_string()),
    );
    let logits = model
        .forward(&b, &motion, image.as_ref(), &mut taps)
        .unwrap();
    let mut outputs: Vec<(String, HostTensor<f64>)> = taps
        .tensors
        .iter()
        .filter_map(|(name, t)| {
            [format!("act.{name}"), name.clone()]
                .into_iter()
                .find(|k| f.io.contains(k))
                .map(|k| (k, t.clone()))
        })
        .collect();
    outputs.push(("logits".into(), logits));
    let mut worst = 0f64;
    for (key, t) in outputs {
        let stored = f.io.get(&key).unwrap().unwrap();
        let stored_f32 = stored.dtype != mmgcn::io::safetensors::StoredDtype::F64;
        let e = excess(&as_stored(f, &key, t), &stored.exact(), stored_f32);
        eprintln!(
            "{} reference {key}: {e:.2e} of the largest value beyond the storage rounding",
            f.name
        );
        assert!(
            e <= EXCESS,
            "{}: the reference's {key} is {e:.3e} of its scale from the authors' float64 run",
            f.name
        );
        worst = worst.max(e);
    }
    worst
}

#[test]
fn excess_measures_what_it_says() {
    let w = HostTensor::new([3], vec![1.0f64, -3.0, 0.5]);
    // Half an ulp of each f32 value is within the storage rounding: no excess.
    let half = |v: f32| (v.abs().next_up() - v.abs()) as f64 / 2.0;
    let g = HostTensor::new([3], vec![1.0 + half(1.0), -3.0 - half(3.0), 0.5]);
    assert_eq!(excess(&g, &w, true), 0.0);
    // One part in 1e8 of the scale beyond it is an excess of 1e-8.
    let g = HostTensor::new([3], vec![1.0, -3.0 - half(3.0) - 3e-8, 0.5]);
    assert!((excess(&g, &w, true) - 1e-8).abs() < 1e-12);
    // Stored in f64, nothing is forgiven.
    let g = HostTensor::new([3], vec![1.0, -3.0 + 3e-12, 0.5]);
    assert!((excess(&g, &w, false) - 1e-12).abs() < 1e-15);
}

#[test]
fn tiny_cases_match_the_authors_float64_forward() {
    for (case, kind) in [
        ("pgcn_tiny_T26", ModelKind::Pgcn),
        ("tfgcn_tiny_T23", ModelKind::Tfgcn),
        ("mmgcn_tiny_T27", ModelKind::Mmgcn),
    ] {
        check(&fixtures::tiny(case), kind);
    }
}

#[test]
fn variant_and_layout_cases_match_their_float64_forward() {
    for case in [
        "mmgcn_projected_tiny_T27",
        "mmgcn_mid_tiny_T27",
        "mmgcn_early_tiny_T27",
    ] {
        check(&fixtures::variant(case), ModelKind::Mmgcn);
    }
    for (case, kind) in [
        ("tfgcn_ikea_tiny_T29", ModelKind::Tfgcn),
        ("pgcn_ikea_tiny_T31", ModelKind::Pgcn),
        // Logits stored in float64: to 1e-9 outright.
        ("pgcn_bimacs_tiny_T82_N3", ModelKind::Pgcn),
        ("tfgcn_ikea_tiny_T133_N3", ModelKind::Tfgcn),
        ("pgcn_ikea_tiny_T97_N3", ModelKind::Pgcn),
    ] {
        check(&fixtures::layout_case(case), kind);
    }
}

#[test]
fn full_width_cases_match_the_authors_float64_forward() {
    for (case, kind) in [
        ("pgcn_full_T64", ModelKind::Pgcn),
        ("tfgcn_full_T64", ModelKind::Tfgcn),
        ("mmgcn_reduced_T90", ModelKind::Mmgcn),
    ] {
        if let Some(f) = fixtures::full(case) {
            check(&f, kind);
        }
    }
}

/// The cases `training/golden_authors.py` makes from the authors' own code (full width, other
/// layouts and sizes, outputs stored in float64), from the folder `MMGCN_AUTHORS_FIXTURES`
/// names; skipped when it is unset (they are too large to commit).
#[test]
fn authors_float64_cases_match_to_1e_9() {
    let Some(dir) = std::env::var_os("MMGCN_AUTHORS_FIXTURES") else {
        eprintln!("skipping: MMGCN_AUTHORS_FIXTURES is not set");
        return;
    };
    let dir = std::path::PathBuf::from(dir);
    let mut cases: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| {
            let name = e.unwrap().file_name().into_string().ok()?;
            Some(name.strip_suffix(".json")?.to_string())
        })
        .collect();
    cases.sort();
    assert!(!cases.is_empty(), "no cases in {}", dir.display());
    for case in cases {
        let f = fixtures::load(&dir, &case);
        let doc: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(format!("{case}.json"))).unwrap(),
        )
        .unwrap();
        let kind = match doc["model"].as_str() {
            Some("pgcn") => ModelKind::Pgcn,
            Some("tfgcn") => ModelKind::Tfgcn,
            other => panic!("{case}: model {other:?}"),
        };
        let layout = Layout::builtin(doc["layout"].as_str().unwrap()).unwrap();
        check_in(&f, kind, Some(&layout));
    }
}
