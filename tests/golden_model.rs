//! Whole models against the golden fixtures (the authors' PyTorch code in float64): logits
//! and every stored activation, on every executor (the test adapter, the native CPU executor
//! and the reference).
//! Tolerance per tensor: max-abs error at most 4x PyTorch's own float32 error on the case.

mod common;

use common::fixtures::{self, Fixture};
use mmgcn::backend::Backend;
use mmgcn::graph::Graph;
use mmgcn::model::{Model, ModelKind, Taps};

/// Taps of exactly the fixture's stored activations, so that the model runs as a plain forward
/// does (a tap the debug mode asks for can keep a block from fusing its tail).
fn stored_taps<T: Clone>(f: &Fixture) -> Taps<T> {
    Taps::names(
        f.torch_err
            .keys()
            .map(|k| k.strip_prefix("act.").unwrap_or(k).to_string()),
    )
}

/// Loads the fixture's model on `b`, runs its inputs, and checks the logits and every stored
/// activation (`act.<path>`, and MMGCN's `in.classifier`). Returns the worst ratio.
fn check<B: Backend>(b: &B, f: &Fixture, kind: ModelKind) -> f64 {
    let model = Model::load(&f.weights, b, &Graph::bimacs(), Some(kind)).unwrap();
    let motion = b.upload_f32(f.tensor("motion")).unwrap();
    let image = model
        .takes_images()
        .then(|| b.upload(f.tensor("image")).unwrap());
    let mut taps = stored_taps(f);
    let logits = model
        .forward(b, &motion, image.as_ref(), &mut taps)
        .unwrap();
    let (mut checked, mut worst) = (0, 0f64);
    for (name, t) in &taps.tensors {
        // Taps finer than the fixture's (a unit's gcn1, conv1 of the image encoder) are for
        // the debug mode.
        let key = [format!("act.{name}"), name.clone()]
            .into_iter()
            .find(|k| f.torch_err.contains_key(k));
        if let Some(key) = key {
            worst = worst.max(f.check(&b.describe(), &key, &b.download(t).unwrap()));
            checked += 1;
        }
    }
    worst = worst.max(f.check(&b.describe(), "logits", &b.download(&logits).unwrap()));
    // Every stored activation of the fixture was produced and checked.
    let stored = f
        .torch_err
        .keys()
        .filter(|k| k.starts_with("act.") || k.starts_with("in."))
        .filter(|k| !k.starts_with("act.task_head"))
        .count();
    assert_eq!(
        checked, stored,
        "{}: all stored activations checked",
        f.name
    );
    eprintln!("{} {}: worst ratio {worst:.3}", f.name, b.describe());
    worst
}

fn tiny_tfgcn_matches_golden<B: Backend>(b: &B) {
    check(b, &fixtures::tiny("tfgcn_tiny_T23"), ModelKind::Tfgcn);
}

fn full_tfgcn_matches_golden<B: Backend>(b: &B) {
    if let Some(f) = fixtures::full("tfgcn_full_T64") {
        check(b, &f, ModelKind::Tfgcn);
    }
}

fn tiny_pgcn_matches_golden<B: Backend>(b: &B) {
    check(b, &fixtures::tiny("pgcn_tiny_T26"), ModelKind::Pgcn);
}

fn full_pgcn_matches_golden<B: Backend>(b: &B) {
    if let Some(f) = fixtures::full("pgcn_full_T64") {
        check(b, &f, ModelKind::Pgcn);
    }
}

fn tiny_mmgcn_matches_golden<B: Backend>(b: &B) {
    check(b, &fixtures::tiny("mmgcn_tiny_T27"), ModelKind::Mmgcn);
}

/// The paper's encoding (768 / 8 wide, a 1x1 conv to 512 / 8), recognised from its
/// `pose_projection` weights.
fn tiny_projected_mmgcn_matches_golden<B: Backend>(b: &B) {
    let f = fixtures::variant("mmgcn_projected_tiny_T27");
    assert!(f.weights.contains("pose_projection.weight"));
    check(b, &f, ModelKind::Mmgcn);
}

/// Mid fusion: the graph encoder's features into the refinement, no decoder.
fn tiny_mid_fusion_mmgcn_matches_golden<B: Backend>(b: &B) {
    let f = fixtures::variant("mmgcn_mid_tiny_T27");
    assert!(!f.weights.names().any(|n| n.starts_with("decoder1.")));
    check(b, &f, ModelKind::Mmgcn);
}

/// Early fusion: the normalised coordinates into the refinement, no graph network.
fn tiny_early_fusion_mmgcn_matches_golden<B: Backend>(b: &B) {
    let f = fixtures::variant("mmgcn_early_tiny_T27");
    assert!(!f.weights.names().any(|n| n.starts_with("motion_encoder.")));
    check(b, &f, ModelKind::Mmgcn);
}

fn reduced_mmgcn_matches_golden<B: Backend>(b: &B) {
    if let Some(f) = fixtures::full("mmgcn_reduced_T90") {
        check(b, &f, ModelKind::Mmgcn);
    }
}

/// The demo window's logits on the reference, computed once for every executor's test.
fn demo_reference() -> &'static (mmgcn::HostTensor, mmgcn::HostTensor) {
    static CELL: std::sync::OnceLock<(mmgcn::HostTensor, mmgcn::HostTensor)> =
        std::sync::OnceLock::new();
    CELL.get_or_init(|| {
        let motion = demo_window();
        let logits = demo_logits(&mmgcn::backend::Reference, &motion);
        (motion, logits)
    })
}

/// The first 150 frames of the built-in demo scene (a pour, then a cut).
fn demo_window() -> mmgcn::HostTensor {
    let m = mmgcn::scenes::demo_scene().motion;
    let (t, v) = (m.shape()[2], m.shape()[3]);
    let keep = 150.min(t);
    let data = (0..3)
        .flat_map(|c| m.data()[c * t * v..(c * t + keep) * v].to_vec())
        .collect();
    mmgcn::HostTensor::new([1, 3, keep, v, 1], data)
}

fn demo_logits<B: Backend>(b: &B, motion: &mmgcn::HostTensor) -> mmgcn::HostTensor {
    let file = mmgcn::weights::WeightFile::from_bytes(mmgcn::model::DEMO_WEIGHTS, "demo").unwrap();
    let model = Model::load(&file, b, &Graph::bimacs(), Some(ModelKind::Tfgcn)).unwrap();
    let x = b.upload_f32(motion).unwrap();
    let logits = model.forward(b, &x, None, &mut Taps::none()).unwrap();
    b.download(&logits).unwrap()
}

/// The trained demo model (random-weight fixtures amplify rounding far more than trained
/// weights do) against the reference: logits within 1e-2 of their scale and at least 98% of
/// frames with the same class, the bound the f16 path is held to; f32 executors meet it with
/// orders of magnitude to spare (their golden bound above is the tight one).
fn trained_demo_model_agrees_with_the_reference<B: Backend>(b: &B) {
    let (motion, want) = demo_reference();
    let got = demo_logits(b, motion);
    let e = mmgcn_reference::ErrorStats::between(got.data(), want.data());
    let (same, frames) = mmgcn::metrics::same_argmax(&got, want).unwrap();
    eprintln!(
        "demo on {}: {e}; same argmax on {same} of {frames} frames",
        b.describe()
    );
    assert!(e.non_finite == 0 && e.rel <= 1e-2, "{}: {e}", b.describe());
    assert!(
        same * 100 >= frames * 98,
        "{}: {same} of {frames} frames agree",
        b.describe()
    );
}

per_executor!(
    reference;
    tiny_tfgcn_matches_golden,
    full_tfgcn_matches_golden,
    tiny_pgcn_matches_golden,
    full_pgcn_matches_golden,
    tiny_mmgcn_matches_golden,
    tiny_projected_mmgcn_matches_golden,
    tiny_mid_fusion_mmgcn_matches_golden,
    tiny_early_fusion_mmgcn_matches_golden,
    reduced_mmgcn_matches_golden,
    trained_demo_model_agrees_with_the_reference,
);
