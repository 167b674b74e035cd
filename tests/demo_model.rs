//! The trained demo model on every executor but the reference, against the reference: the
//! bound a trained model is held to (random-weight golden fixtures amplify rounding far more).
//! The reference is not among the executors: it would be compared with itself.

mod common;

use mmgcn::backend::Backend;
use mmgcn::model::{Model, ModelKind, Taps};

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
    let file =
        mmgcn::io::safetensors::WeightFile::from_bytes(mmgcn::model::DEMO_WEIGHTS, "demo").unwrap();
    let model = Model::load(&file, b, None, Some(ModelKind::Tfgcn)).unwrap();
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

per_executor!(trained_demo_model_agrees_with_the_reference);
