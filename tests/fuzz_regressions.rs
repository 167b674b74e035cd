//! Replays every input kept under `tests/fuzz_regressions/<target>/` (the fuzzers' findings,
//! once fixed, and hand-made hostile files) through the same code the cargo-fuzz targets run
//! (`tests/common/fuzz_exercise.rs`), on stable: each must return without a panic.
//! `fuzz/README.md` says how to run the fuzzers and keep a new finding here.

#[path = "common/fuzz_exercise.rs"]
mod exercise;
#[path = "common/fuzz_replay.rs"]
mod fuzz_replay;

use std::path::Path;

fn replay(target: &str, run: fn(&[u8])) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz_regressions")
        .join(target);
    fuzz_replay::replay_folder(&dir, run);
}

#[test]
fn weights() {
    replay("weights", exercise::weights);
}

#[test]
fn sequences() {
    replay("sequences", exercise::sequences);
}

#[test]
fn bvh() {
    replay("bvh", exercise::bvh);
}

#[test]
fn labels() {
    replay("labels", exercise::labels);
}

#[test]
fn frames() {
    replay("frames", exercise::frames);
}

#[test]
fn layouts() {
    replay("layouts", exercise::layouts);
}

#[test]
fn segment() {
    replay("segment", exercise::segment);
}
