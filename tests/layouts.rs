//! Layouts other than bimacs, on every executor: PGCN, TFGCN and MMGCN on node counts from 1
//! to 64, on both sides of every node-count threshold the kernels have (the CPU executor's
//! 16-lane aggregation registers, the 32-node workgroup-memory graph kernels) in 2-D, at the
//! ends and past each threshold in 3-D, MMGCN with its camera frames,
//! against the f64 reference; and a checkpoint whose tensors contradict its layout, refused
//! naming each contradiction.
//!
//! The checkpoints are seeded ([`mmgcn::synthetic::calibrated_layout_checkpoint`]) at the
//! tiny fixtures' widths, remapped to each layout, their gain chosen so that no activation
//! leaves [100, 3000] (f16's range, as a trained model's batch norms keep it); they carry the
//! layout in their metadata, as exported ones do. Tolerance: the logits' relative error within [`mmgcn::parity::logits_rel`] (1e-3 in
//! f32, 5e-2 storing f16), as the whole-model tests of the bimacs checkpoints.

mod common;

use std::collections::BTreeMap;
use std::sync::{Mutex, OnceLock};

use common::fixtures;
use mmgcn::backend::{Backend, Reference};
use mmgcn::layout::Layout;
use mmgcn::model::{Model, ModelKind};
use mmgcn::synthetic;
use mmgcn::{ErrorStats, HostTensor};

/// Both sides of 16 and 32, the IKEA layout's 20 and a 40-node one, and the ends.
const NODES: [usize; 12] = [1, 2, 15, 16, 17, 20, 31, 32, 33, 40, 63, 64];

/// The node counts of the 3-D sweeps: the coordinates change only the first layers' input
/// channels (2 or 3), not a node-count threshold, so past the 2-D sweep's every threshold the
/// 3-D one takes the ends and one count past each threshold (the bimacs layout, 26 nodes in
/// 3-D, is every other suite's).
const NODES_3D: [usize; 4] = [1, 17, 33, 64];

fn base(kind: ModelKind) -> (fixtures::Fixture, usize) {
    match kind {
        ModelKind::Pgcn => (fixtures::tiny("pgcn_tiny_T26"), 26),
        ModelKind::Tfgcn => (fixtures::tiny("tfgcn_tiny_T23"), 23),
        ModelKind::Mmgcn => (fixtures::tiny("mmgcn_tiny_T27"), 27),
    }
}

struct Case {
    file: mmgcn::io::safetensors::WeightFile,
    motion: HostTensor,
    image: Option<HostTensor>,
    want: HostTensor,
}

/// The checkpoint, inputs and reference logits of `kind` on a chain of `v` nodes, `coords`-D,
/// 5 classes (made once, shared by every executor's test).
fn case(kind: ModelKind, v: usize, coords: usize) -> std::sync::Arc<Case> {
    static CASES: OnceLock<Mutex<BTreeMap<String, std::sync::Arc<Case>>>> = OnceLock::new();
    let key = format!("{kind} {v} {coords}");
    let cache = CASES.get_or_init(Default::default);
    if let Some(c) = cache.lock().unwrap().get(&key) {
        return c.clone();
    }
    let (fixture, t) = base(kind);
    let layout = synthetic::chain_layout(v, coords, 5).unwrap();
    let seed = 100 + v as u64;
    let image = (kind == ModelKind::Mmgcn).then(|| fixture.tensor("image").clone());
    let file = synthetic::calibrated_layout_checkpoint(
        kind,
        &fixture.weights,
        &layout,
        seed,
        (t, image.as_ref()),
    )
    .unwrap();
    let motion = synthetic::layout_motion(seed, 2, t, &layout);
    let reference = Model::load(&file, &Reference, None, Some(kind)).unwrap();
    assert_eq!(
        reference.layout(),
        &layout,
        "the layout comes from the metadata"
    );
    let want = reference.run(&Reference, &motion, image.as_ref()).unwrap();
    let c = std::sync::Arc::new(Case {
        file,
        motion,
        image,
        want,
    });
    cache.lock().unwrap().insert(key, c.clone());
    c
}

fn sweep<B: Backend>(b: &B, kind: ModelKind, coords: usize) {
    let nodes: &[usize] = if coords == 3 { &NODES_3D } else { &NODES };
    for &v in nodes {
        let c = case(kind, v, coords);
        let model = Model::load(&c.file, b, None, Some(kind)).unwrap();
        let got = model.run(b, &c.motion, c.image.as_ref()).unwrap();
        assert_eq!(got.shape(), &[2, 5, c.motion.shape()[2]]);
        let e = ErrorStats::between(got.data(), c.want.data());
        let bound = mmgcn::parity::logits_rel(b.precision());
        let scale = c.want.data().iter().fold(0f32, |m, x| m.max(x.abs()));
        eprintln!(
            "{kind} V={v} {coords}-D on {}: logits up to {scale:.3e}, max abs {:.3e}, rel {:.3e}",
            b.describe(),
            e.max_abs,
            e.rel
        );
        assert!(
            e.non_finite == 0 && e.rel <= bound,
            "{kind} on {v} nodes, {coords}-D, on {}: relative error {:.3e} over {bound:.0e}",
            b.describe(),
            e.rel
        );
    }
}

fn tfgcn_on_any_node_count_2d<B: Backend>(b: &B) {
    sweep(b, ModelKind::Tfgcn, 2);
}

fn tfgcn_on_any_node_count_3d<B: Backend>(b: &B) {
    sweep(b, ModelKind::Tfgcn, 3);
}

fn pgcn_on_any_node_count_2d<B: Backend>(b: &B) {
    sweep(b, ModelKind::Pgcn, 2);
}

fn pgcn_on_any_node_count_3d<B: Backend>(b: &B) {
    sweep(b, ModelKind::Pgcn, 3);
}

fn mmgcn_on_any_node_count_2d<B: Backend>(b: &B) {
    sweep(b, ModelKind::Mmgcn, 2);
}

fn mmgcn_on_any_node_count_3d<B: Backend>(b: &B) {
    sweep(b, ModelKind::Mmgcn, 3);
}

// Every f32 executor, and both kernel families storing f16.
per_executor!(
    storage_independent;
    tfgcn_on_any_node_count_2d,
    tfgcn_on_any_node_count_3d,
    pgcn_on_any_node_count_2d,
    pgcn_on_any_node_count_3d,
    mmgcn_on_any_node_count_2d,
    mmgcn_on_any_node_count_3d,
);
per_executor!(
    f16_storage;
    tfgcn_on_any_node_count_2d,
    tfgcn_on_any_node_count_3d,
    pgcn_on_any_node_count_2d,
    pgcn_on_any_node_count_3d,
    mmgcn_on_any_node_count_2d,
    mmgcn_on_any_node_count_3d,
);

/// A bimacs checkpoint given the IKEA layout: every contradiction is named, and the hint
/// says which layouts would fit.
#[test]
fn contradictions_between_checkpoint_and_layout_are_named() {
    let tiny = fixtures::tiny("tfgcn_tiny_T23");
    let e = Model::load(&tiny.weights, &Reference, Some(&Layout::ikea()), None)
        .unwrap_err()
        .to_string();
    for want in [
        "does not fit the layout ikea",
        "`data_bn` normalises 78 values",
        "not 2 x 20 = 40",
        "3 channels x 26 nodes",
        "`encoder.l1.gcn1.PA` has shape [3, 26, 26], not (3, 20, 20)",
        "takes 3 input channels, not 2",
        "--graph",
    ] {
        assert!(e.contains(want), "missing {want:?} in: {e}");
    }
    // Nodes and channels agree, the classes do not.
    let bimacs = Layout::bimacs();
    let fewer = Layout::new(
        "fewer classes",
        bimacs.nodes().to_vec(),
        bimacs.graph().inward().to_vec(),
        3,
        false,
        vec!["a".into(), "b".into()],
    )
    .unwrap();
    let e = Model::load(&tiny.weights, &Reference, Some(&fewer), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("the classifier scores 14 classes; the layout names 2"),
        "{e}"
    );
    // A checkpoint that carries a layout refuses another one.
    let ikea = fixtures::layout_case("tfgcn_ikea_tiny_T29");
    let e = Model::load(&ikea.weights, &Reference, Some(&bimacs), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("carries the layout `ikea`") && e.contains("`bimacs`"),
        "{e}"
    );
    let m = Model::load(&ikea.weights, &Reference, None, None).unwrap();
    assert_eq!(m.layout(), &Layout::ikea());
}
