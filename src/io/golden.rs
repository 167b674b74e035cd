//! The JSON record beside a golden fixture: PyTorch's own float32 error per tensor.

use std::path::{Path, PathBuf};

/// `NAME.json` beside `NAME.io.safetensors`, when there is one.
pub fn golden_record(input: &Path) -> Option<PathBuf> {
    let name = input.file_name()?.to_str()?;
    let stem = name.strip_suffix(".io.safetensors")?;
    let json = input.with_file_name(format!("{stem}.json"));
    json.exists().then_some(json)
}

/// PyTorch's float32 error on the logits, from a golden record.
pub fn torch_logits_error(json: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(json).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v["torch_float32_vs_reference_max_abs_per_tensor"]["logits"]
        .as_f64()
        .filter(|e| e.is_finite() && *e > 0.0)
}
