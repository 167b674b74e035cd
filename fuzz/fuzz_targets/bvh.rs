#![no_main]

#[path = "../../tests/common/fuzz_exercise.rs"]
mod exercise;

libfuzzer_sys::fuzz_target!(|data: &[u8]| exercise::bvh(data));
