//! Whole models against the golden fixtures (the authors' PyTorch code in float64): logits
//! and every stored activation, on every executor (the test adapter, the native CPU executor
//! and the reference).
//! Tolerance per tensor: max-abs error at most 4x PyTorch's own float32 error on the case.

mod common;

use common::fixtures::{self, Fixture};
use mmgcn::backend::Backend;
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
    let model = Model::load(&f.weights, b, None, Some(kind)).unwrap();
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

/// The authors' TFGCN in their IKEA ASM setting: 2-D pixel coordinates, 20 nodes (13 body
/// joints and 7 furniture parts), 32 classes; the layout comes from the checkpoint.
fn tiny_ikea_tfgcn_matches_golden<B: Backend>(b: &B) {
    let f = fixtures::layout_case("tfgcn_ikea_tiny_T29");
    check(b, &f, ModelKind::Tfgcn);
}

fn tiny_ikea_pgcn_matches_golden<B: Backend>(b: &B) {
    let f = fixtures::layout_case("pgcn_ikea_tiny_T31");
    check(b, &f, ModelKind::Pgcn);
}

/// Sizes no tile, window or fixture above has: T = 82, 97 and 133 with three windows a batch
/// (PGCN in bimacs at T = 82, where PyTorch's nearest resize takes another source frame than
/// `floor(dst * in / out)`; both models in IKEA's pixels, whose offset from zero data_bn
/// cancels).
fn odd_sizes_in_both_layouts_match_golden<B: Backend>(b: &B) {
    for (case, kind) in [
        ("pgcn_bimacs_tiny_T82_N3", ModelKind::Pgcn),
        ("tfgcn_ikea_tiny_T133_N3", ModelKind::Tfgcn),
        ("pgcn_ikea_tiny_T97_N3", ModelKind::Pgcn),
    ] {
        check(b, &fixtures::layout_case(case), kind);
    }
}

fn reduced_mmgcn_matches_golden<B: Backend>(b: &B) {
    if let Some(f) = fixtures::full("mmgcn_reduced_T90") {
        check(b, &f, ModelKind::Mmgcn);
    }
}

// The reference is checked against the same fixtures, far tighter, in reference_fidelity.rs.
per_executor!(
    tiny_tfgcn_matches_golden,
    full_tfgcn_matches_golden,
    tiny_pgcn_matches_golden,
    full_pgcn_matches_golden,
    tiny_mmgcn_matches_golden,
    tiny_projected_mmgcn_matches_golden,
    tiny_mid_fusion_mmgcn_matches_golden,
    tiny_early_fusion_mmgcn_matches_golden,
    tiny_ikea_tfgcn_matches_golden,
    tiny_ikea_pgcn_matches_golden,
    odd_sizes_in_both_layouts_match_golden,
    reduced_mmgcn_matches_golden,
);
