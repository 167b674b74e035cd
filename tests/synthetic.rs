//! The seeded full-width checkpoints and inputs of `mmgcn::synthetic`: their shapes are the
//! generator's, they load, they are the same bytes on every call, and their gains keep a
//! forward within f16's range.

mod common;

use std::process::Command;

use mmgcn::backend::{Backend, BackendImpl, Cpu};
use mmgcn::io::frames::sampled_frames;
use mmgcn::model::{Model, ModelKind, Taps};
use mmgcn::synthetic;

const KINDS: [ModelKind; 3] = [ModelKind::Pgcn, ModelKind::Tfgcn, ModelKind::Mmgcn];

/// The bench's camera frames, smaller: the gain is a property of the weights' depth, and a
/// frame of 240x320 pools to the same cells' statistics as one of 480x640.
const IMAGE: (usize, usize) = (240, 320);

#[test]
fn synthetic_shapes_are_generated() {
    let fixtures = common::fixtures::dir();
    if !fixtures
        .join("mmgcn_reduced_T90.weights.safetensors")
        .exists()
    {
        assert!(
            !common::in_ci(),
            "CI=true and no fixtures in {}",
            fixtures.display()
        );
        eprintln!("skipped: no full-width fixtures in {}", fixtures.display());
        return;
    }
    let out = std::env::temp_dir().join(format!("mmgcn_shapes_{}", std::process::id()));
    let root = env!("CARGO_MANIFEST_DIR");
    let status = Command::new("python3")
        .arg(format!("{root}/tools/gen_synthetic_shapes.py"))
        .arg(&fixtures)
        .arg(&out)
        .status()
        .expect("python3 runs the generator");
    assert!(status.success());
    for kind in ["pgcn", "tfgcn", "mmgcn"] {
        let fresh = std::fs::read_to_string(out.join(format!("{kind}.shapes"))).unwrap();
        let committed =
            std::fs::read_to_string(format!("{root}/src/synthetic/{kind}.shapes")).unwrap();
        assert!(
            fresh == committed,
            "src/synthetic/{kind}.shapes differs from tools/gen_synthetic_shapes.py's output: \
             rerun it"
        );
    }
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn synthetic_checkpoints_are_the_same_bytes_per_seed() {
    for kind in KINDS {
        let (a, b) = (
            synthetic::tensors(kind, 7, 0.5),
            synthetic::tensors(kind, 7, 0.5),
        );
        let other = synthetic::tensors(kind, 8, 0.5);
        assert_eq!(a.len(), synthetic::shapes(kind).len());
        let differs = a.iter().zip(&other).any(|(x, y)| x.1.data() != y.1.data());
        assert!(
            a.iter()
                .zip(&b)
                .all(|(x, y)| x.0 == y.0 && x.1.data() == y.1.data())
        );
        assert!(differs, "{kind}: seeds 7 and 8 give the same weights");
    }
    // Window i is the same input at every batch size.
    let (one, eight) = (
        synthetic::motion(3, 1, 40, 26),
        synthetic::motion(3, 8, 40, 26),
    );
    let first = synthetic::windows(&eight, &[0]).unwrap();
    assert_eq!(one.data(), first.data());
    let (w1, w2) = (
        synthetic::windows(&eight, &[1]).unwrap(),
        synthetic::windows(&eight, &[2]).unwrap(),
    );
    assert_ne!(w1.data(), w2.data());
    assert!(synthetic::windows(&eight, &[8]).is_err());
}

/// The largest magnitude of any tapped layer, and its name, in one forward of the seeded
/// checkpoint at `gain` (CPU executor, N = 1, T = 120).
fn largest_activation(kind: ModelKind, gain: f32) -> (f64, String) {
    let cpu = Cpu::new();
    let file = synthetic::checkpoint_with_gain(kind, 1, gain).unwrap();
    let model = Model::load(&file, &cpu, None, Some(kind)).unwrap();
    let x = cpu.upload_f32(&synthetic::motion(1, 1, 120, 26)).unwrap();
    let frames = (kind == ModelKind::Mmgcn).then(|| {
        let count = sampled_frames(120).len();
        cpu.upload(&synthetic::frames(1, 1, count, IMAGE)).unwrap()
    });
    let mut taps = Taps::all();
    let logits = model.forward(&cpu, &x, frames.as_ref(), &mut taps).unwrap();
    let max = |t: &mmgcn::HostTensor| t.data().iter().fold(0f64, |m, v| m.max(v.abs() as f64));
    let mut all: Vec<(f64, String)> = taps
        .tensors
        .iter()
        .map(|(name, t)| (max(&cpu.download(t).unwrap()), name.clone()))
        .collect();
    all.push((max(&cpu.download(&logits).unwrap()), "logits".into()));
    all.into_iter().max_by(|a, b| a.0.total_cmp(&b.0)).unwrap()
}

#[test]
fn synthetic_gains_keep_every_layer_within_f16s_range() {
    for kind in KINDS {
        let (v, layer) = largest_activation(kind, synthetic::gain(kind));
        eprintln!(
            "{kind}: largest value {v:.1} ({layer}) at gain {}",
            synthetic::gain(kind)
        );
        assert!(
            (100.0..=3000.0).contains(&v),
            "{kind}: the largest value {v:.1} ({layer}) at gain {} is outside [100, 3000]",
            synthetic::gain(kind)
        );
    }
}

/// Prints the gain bisection that chose [`synthetic::gain`] (run by hand with --ignored).
#[test]
#[ignore]
fn calibrate_synthetic_gains() {
    for kind in KINDS {
        let (mut lo, mut hi) = (0.05f32, 2.0f32);
        for _ in 0..14 {
            let mid = (lo * hi).sqrt();
            let (v, layer) = largest_activation(kind, mid);
            eprintln!("{kind}: gain {mid:.4}: largest {v:.1} ({layer})");
            match v {
                _ if v < 300.0 => lo = mid,
                _ if v > 1000.0 => hi = mid,
                _ => break,
            }
        }
    }
}
