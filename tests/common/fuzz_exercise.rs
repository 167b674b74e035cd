#![allow(dead_code)] // each fuzz target uses one of these
//! What each fuzz target does with one input, shared by the targets (`fuzz/fuzz_targets/`)
//! and by the regression test that replays every kept finding on stable
//! (`tests/fuzz_regressions.rs`).
//! Each function must return (an `Err` is fine: bad input is expected) without panicking,
//! hanging or allocating beyond what the input's own size justifies.

use std::path::PathBuf;

use mmgcn::backend::Reference;
use mmgcn::io::safetensors::WeightFile;
use mmgcn::layout::Layout;
use mmgcn::model::Model;

/// A scratch file for the readers that take paths: one per process and extension.
fn scratch(ext: &str, data: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mmgcn-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch directory");
    let path = dir.join(format!("input.{ext}"));
    std::fs::write(&path, data).expect("scratch file");
    path
}

/// A checkpoint's bytes: the safetensors reader, then model recognition and loading (every
/// name and shape checked) on the reference executor.
pub fn weights(data: &[u8]) {
    if let Ok(file) = WeightFile::from_bytes(data, "fuzz input") {
        let _ = Model::load(&file, &Reference, None, None);
    }
}

/// A sequence file: the first byte picks the reader (JSON, npz, npy or safetensors) and the
/// layout it is read in (bimacs, 3-D; ikea, 2-D).
pub fn sequences(data: &[u8]) {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let ext = ["json", "npz", "npy", "safetensors"][pick as usize % 4];
    let layout = if pick & 4 == 0 {
        Layout::bimacs()
    } else {
        Layout::ikea()
    };
    let _ = mmgcn::io::sequences::read_sequences(&scratch(ext, rest), &layout, None, None);
}

/// A BVH recording: the first byte picks the layout it is read in (the built-in humanoid,
/// scaled and recentred at 30 fps; or a one-node layout taking a joint named `a` at the
/// file's own rate) and the frame rate asked for (none, or 1 to 1000 fps); when it parses,
/// its rest pose and first frame are posed too.
pub fn bvh(data: &[u8]) {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let layout = if pick & 1 == 0 {
        Layout::humanoid()
    } else {
        Layout::new(
            "a",
            vec!["a".into()],
            Vec::new(),
            3,
            pick & 2 != 0,
            vec!["x".into()],
        )
        .expect("a valid layout")
    };
    let fps = (pick & 4 != 0).then(|| [1.0, 24.0, 1000.0][pick as usize / 8 % 3]);
    let _ = mmgcn::io::sequences::read_sequences(&scratch("bvh", rest), &layout, None, fps);
    if let Ok(bvh) = std::str::from_utf8(rest)
        .map_err(|_| ())
        .and_then(|t| mmgcn::io::bvh::Bvh::parse(t, "fuzz input").map_err(|_| ()))
    {
        let all: Vec<usize> = (0..bvh.joint_names().count()).collect();
        let _ = bvh.positions(None, &all);
        let _ = bvh.positions(Some(0), &all);
    }
}

/// A layout JSON file (`--graph FILE`, a checkpoint's carried layout): parsed, and when it
/// is a layout, its adjacency built and its JSON read back to the same layout.
pub fn layouts(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(layout) = Layout::from_json(text, "fuzz input") {
        let _ = layout.graph().adjacency();
        let again = Layout::from_json(&layout.to_json(), "round trip").expect("its own JSON reads");
        assert_eq!(again.to_json(), layout.to_json());
    }
}

/// `eval`'s label files (JSON).
pub fn labels(data: &[u8]) {
    let _ = mmgcn::io::sequences::read_label_file(&scratch("json", data), 14);
}

/// A camera frame: the first byte picks PNG or JPEG and whether it is resized.
pub fn frames(data: &[u8]) {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let ext = if pick & 1 == 0 { "png" } else { "jpg" };
    let resize = (pick & 2 != 0).then_some((24, 32));
    let _ = mmgcn::io::frames::load_frames(&[scratch(ext, rest)], resize);
}

/// One drive of the windowed and streaming paths: a model of `kind` in a chain layout of
/// `model_nodes` nodes, `model_coords`-D, given motion of `shape` (any rank and sizes) cut
/// into windows of `window` frames every `hop`, and pushed frame block by frame block.
#[derive(Clone, Debug)]
pub struct SegmentCase {
    pub kind: u8,
    pub model_nodes: usize,
    pub model_coords: usize,
    pub shape: Vec<usize>,
    pub window: usize,
    pub hop: usize,
    pub push: usize,
}

impl SegmentCase {
    /// A case from fuzz bytes: every field from one byte, the shape's rank and sizes after.
    pub fn from_bytes(data: &[u8]) -> Option<Self> {
        let (head, rest) = data.split_at_checked(7)?;
        let shape: Vec<usize> = rest.iter().take(6).map(|&b| b as usize % 48).collect();
        Some(Self {
            kind: head[0],
            model_nodes: 1 + head[1] as usize % 40,
            model_coords: 2 + head[2] as usize % 2,
            shape,
            window: head[3] as usize % 70,
            hop: head[4] as usize % 70,
            push: head[5] as usize % 9,
        })
    }
}

/// The tiny fixtures' checkpoints remapped to a chain layout, made once per layout.
fn layout_model(
    kind: u8,
    nodes: usize,
    coords: usize,
) -> (Model<Reference>, mmgcn::model::ModelKind) {
    use mmgcn::model::ModelKind;
    use std::collections::BTreeMap;
    use std::sync::{Mutex, OnceLock};
    type Cache = Mutex<BTreeMap<(u8, usize, usize), Model<Reference>>>;
    static MODELS: OnceLock<Cache> = OnceLock::new();
    let (kind, bytes): (ModelKind, &[u8]) = match kind % 2 {
        0 => (
            ModelKind::Tfgcn,
            include_bytes!("../fixtures/tiny/tfgcn_tiny_T23.weights.safetensors"),
        ),
        _ => (
            ModelKind::Pgcn,
            include_bytes!("../fixtures/tiny/pgcn_tiny_T26.weights.safetensors"),
        ),
    };
    let key = (kind as u8, nodes, coords);
    let cache = MODELS.get_or_init(Default::default);
    if let Some(m) = cache.lock().unwrap().get(&key) {
        return (m.clone(), kind);
    }
    let base = WeightFile::from_bytes(bytes, "tiny fixture").expect("a committed fixture");
    let layout = mmgcn::synthetic::chain_layout(nodes, coords, 3).expect("a valid chain");
    let file = mmgcn::synthetic::layout_checkpoint(kind, &base, &layout, 7, 0.67)
        .expect("a remapped checkpoint");
    let model = Model::load(&file, &Reference, None, Some(kind)).expect("it loads");
    cache.lock().unwrap().insert(key, model.clone());
    (model, kind)
}

/// Drives `segment_windowed` and a `Segmenter` (with provisional labels) with the case's
/// input: each either answers with labels of the right shape or refuses; neither panics.
pub fn segment_case(case: &SegmentCase) {
    use mmgcn::segmenter::{Provisional, Segmenter, Windows, segment_windowed};
    let (model, _) = layout_model(case.kind, case.model_nodes, case.model_coords);
    // Inputs stay small: this drives shapes, not sizes.
    if case.shape.iter().product::<usize>() > 40_000 {
        return;
    }
    let motion = mmgcn::HostTensor::from_fn(case.shape.clone(), |i| (i % 17) as f32 - 8.0);
    let windows = Windows {
        window: case.window,
        hop: case.hop,
    };
    if let Ok(logits) = segment_windowed(&Reference, &model, &motion, None, windows, 2) {
        let t = case.shape.get(2).copied().unwrap_or(0);
        assert_eq!(logits.shape(), &[1, model.classes(), t], "{case:?}");
    }
    let Ok(seg) = Segmenter::new(&Reference, &model, windows) else {
        return;
    };
    let mut seg = match seg.with_provisional(Provisional {
        lag: case.push,
        every_push: case.push % 2 == 0,
    }) {
        Ok(s) => s,
        Err(_) => return,
    };
    // Frames (F, C, V) of the input's own trailing sizes, a block at a time.
    let dims: Vec<usize> = case.shape.iter().rev().take(2).rev().copied().collect();
    let mut frame_shape = vec![case.push.max(1)];
    frame_shape.extend(dims);
    let frames = mmgcn::HostTensor::from_fn(frame_shape, |i| (i % 5) as f32);
    let mut returned = 0;
    for _ in 0..4 {
        if let Ok(p) = seg.push(&frames, None) {
            assert_eq!(p.finalized.start, returned, "{case:?}");
            returned += p.finalized.labels.len();
        }
    }
    if let Ok(done) = seg.finish() {
        assert_eq!(done.start, returned, "{case:?}");
    }
}

/// `segment_case` from fuzz bytes.
pub fn segment(data: &[u8]) {
    if let Some(case) = SegmentCase::from_bytes(data) {
        segment_case(&case);
    }
}
