#![allow(dead_code)] // each fuzz target uses one of these
//! What each fuzz target does with one input, shared by the targets (`fuzz/fuzz_targets/`)
//! and by the regression test that replays every kept finding on stable
//! (`tests/fuzz_regressions.rs`).
//! Each function must return (an `Err` is fine: bad input is expected) without panicking,
//! hanging or allocating beyond what the input's own size justifies.

use std::path::PathBuf;

use mmgcn::backend::Reference;
use mmgcn::graph::Graph;
use mmgcn::model::Model;
use mmgcn::weights::WeightFile;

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
        let _ = Model::load(&file, &Reference, &Graph::bimacs(), None);
    }
}

/// A sequence file: the first byte picks the reader (JSON, npz or safetensors).
pub fn sequences(data: &[u8]) {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let ext = ["json", "npz", "safetensors"][pick as usize % 3];
    let _ = mmgcn::io::sequences::read_sequences(&scratch(ext, rest), 26);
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
