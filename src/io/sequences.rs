//! Reading sequences to segment: the authors' per-sequence JSON (`nodes` T x 26 x 4, `label`,
//! optional `color_path`), NumPy .npz windows (`data` (N, T, V, C >= 3), `label` (N, T)) and
//! safetensors (`motion` (N, 3, T, 26, 1), optional `image` and `label` (N, T)). Every
//! problem is an error naming the file and what is wrong.

use std::path::{Path, PathBuf};

use mmgcn_reference::HostTensor;
use serde_json::Value;

use crate::error::{Error, Result};
use crate::weights::WeightFile;

/// The 14 action classes, by label index.
pub const CLASS_NAMES: [&str; 14] = [
    "idle", "approach", "retreat", "lift", "place", "hold", "pour", "cut", "hammer", "saw", "stir",
    "screw", "drink", "wipe",
];

/// One sequence (or window) to segment.
#[derive(Clone, Debug)]
pub struct Sequence {
    /// Where it came from (file, and index within it when a file holds several).
    pub name: String,
    /// (1, 3, T, V, 1), the coordinates as given (millimetres in the authors' data).
    pub motion: HostTensor,
    /// Per-frame ground truth, when the file has it (-1 = unlabelled).
    pub labels: Option<Vec<i64>>,
    /// MMGCN's frames for this sequence, when the file has them: (1, 3, Ti, H, W).
    pub image: Option<HostTensor>,
    /// The authors' `color_path`: image files of the recording, frame by frame; None where
    /// the file has `null` (a frame nobody rendered or recorded: `mmgcn scenes` writes only
    /// the frames 1 fps sampling reads).
    pub frame_files: Vec<Option<PathBuf>>,
}

fn invalid(path: &Path, message: impl Into<String>) -> Error {
    Error::Invalid {
        what: path.display().to_string(),
        message: message.into(),
    }
}

/// The JSON document in `path`.
fn read_json_value(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| invalid(path, format!("not valid JSON: {e}")))
}

/// Checks labels: each in 0..classes or -1.
pub fn check_labels(path: &Path, labels: &[i64], classes: usize) -> Result<()> {
    match labels
        .iter()
        .position(|&l| l != -1 && !(0..classes as i64).contains(&l))
    {
        Some(i) => Err(invalid(
            path,
            format!(
                "label of frame {i} is {}: labels are 0..{} or -1 (unlabelled)",
                labels[i],
                classes - 1
            ),
        )),
        None => Ok(()),
    }
}

fn label_array(path: &Path, v: &Value, classes: usize) -> Result<Vec<i64>> {
    let arr = v
        .as_array()
        .ok_or_else(|| invalid(path, "expected an array of integer labels"))?;
    arr.iter()
        .enumerate()
        .map(|(i, x)| match x.as_i64() {
            Some(l) if l == -1 || (0..classes as i64).contains(&l) => Ok(l),
            Some(l) => Err(invalid(
                path,
                format!(
                    "frame {i}: label {l} is outside 0..{} and not -1",
                    classes - 1
                ),
            )),
            None => Err(invalid(
                path,
                format!("frame {i}: {x} is not an integer label"),
            )),
        })
        .collect()
}

/// The label sequences of one JSON file (`mmgcn eval`'s truth and predictions): an array of
/// labels (one sequence), an array of arrays (several), `mmgcn segment`'s output
/// (`{"sequences": [{"labels": [...]}, ...]}` or `{"labels": [...]}`), or the authors'
/// per-sequence file (`{"label": [...], ...}`). Every label is in 0..classes or -1; no sequence
/// is empty.
pub fn read_label_file(path: &Path, classes: usize) -> Result<Vec<Vec<i64>>> {
    let v = read_json_value(path)?;
    let seqs = match &v {
        Value::Array(items) if items.iter().all(Value::is_array) && !items.is_empty() => items
            .iter()
            .map(|s| label_array(path, s, classes))
            .collect::<Result<Vec<_>>>()?,
        Value::Array(_) => vec![label_array(path, &v, classes)?],
        // `mmgcn segment`'s output: {"sequences": [{"labels": [...]}, ...]} or {"labels": [...]};
        // the authors' per-sequence file: {"label": [...], "nodes": ...}.
        Value::Object(o) => match (o.get("sequences"), o.get("labels").or(o.get("label"))) {
            (Some(Value::Array(seqs)), _) => seqs
                .iter()
                .map(|s| {
                    let labels = s
                        .get("labels")
                        .ok_or_else(|| invalid(path, "a sequence without `labels`"))?;
                    label_array(path, labels, classes)
                })
                .collect::<Result<Vec<_>>>()?,
            (_, Some(labels)) => vec![label_array(path, labels, classes)?],
            _ => {
                return Err(invalid(
                    path,
                    "expected an array of labels, an array of arrays, or an object with \
                     `labels`, `label` or `sequences`",
                ));
            }
        },
        _ => return Err(invalid(path, "expected a JSON array or object")),
    };
    if let Some(i) = seqs.iter().position(Vec::is_empty) {
        return Err(invalid(path, format!("sequence {i} is empty")));
    }
    Ok(seqs)
}

/// Reads every sequence of `path`, by its extension (.json, .npz or .safetensors).
pub fn read_sequences(path: &Path, nodes: usize) -> Result<Vec<Sequence>> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("json") => Ok(vec![read_json(path, nodes)?]),
        Some("npz") => read_npz(path, nodes),
        Some("safetensors") => read_safetensors(path),
        _ => Err(invalid(
            path,
            "expected a .json (the authors' per-sequence format), .npz or .safetensors file",
        )),
    }
}

/// One array of an npz archive as f64 values and its shape (float or integer dtypes).
fn npz_array(
    path: &Path,
    npz: &mut npyz::npz::NpzArchive<std::io::BufReader<std::fs::File>>,
    name: &str,
) -> Result<Option<(Vec<usize>, Vec<f64>)>> {
    let bad = |e: std::io::Error| invalid(path, format!("array `{name}`: {e}"));
    let Some(arr) = npz.by_name(name).map_err(bad)? else {
        return Ok(None);
    };
    let shape: Vec<usize> = arr.shape().iter().map(|&d| d as usize).collect();
    let type_str = match arr.dtype() {
        npyz::DType::Plain(t) => t.to_string(),
        other => {
            return Err(invalid(
                path,
                format!("array `{name}` has dtype {other:?}: expected a plain number type"),
            ));
        }
    };
    let values: Vec<f64> = match &type_str[1..] {
        "f8" => arr.into_vec::<f64>().map_err(bad)?,
        "f4" => arr
            .into_vec::<f32>()
            .map_err(bad)?
            .into_iter()
            .map(f64::from)
            .collect(),
        "i8" => arr
            .into_vec::<i64>()
            .map_err(bad)?
            .into_iter()
            .map(|v| v as f64)
            .collect(),
        "i4" => arr
            .into_vec::<i32>()
            .map_err(bad)?
            .into_iter()
            .map(f64::from)
            .collect(),
        other => {
            return Err(invalid(
                path,
                format!("array `{name}` has dtype {other}: expected f4, f8, i4 or i8"),
            ));
        }
    };
    Ok(Some((shape, values)))
}

/// NumPy windows: `data` (N, T, V, C >= 3; the first three channels are x, y, z) and an
/// optional `label` (N, T).
pub fn read_npz(path: &Path, nodes: usize) -> Result<Vec<Sequence>> {
    let mut npz = npyz::npz::NpzArchive::open(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => Error::Io {
            path: path.to_path_buf(),
            source: e,
        },
        _ => invalid(path, format!("not a readable .npz archive: {e}")),
    })?;
    let (shape, data) = npz_array(path, &mut npz, "data")?
        .ok_or_else(|| invalid(path, "no `data` array (N, T, V, C >= 3)"))?;
    let &[n, t, v, c] = shape.as_slice() else {
        return Err(invalid(
            path,
            format!("`data` has shape {shape:?}, expected (N, T, {nodes}, C >= 3)"),
        ));
    };
    if n == 0 || t == 0 || v != nodes || c < 3 {
        return Err(invalid(
            path,
            format!("`data` has shape {shape:?}, expected (N >= 1, T >= 1, {nodes}, C >= 3)"),
        ));
    }
    if let Some(i) = data.iter().position(|x| !x.is_finite()) {
        return Err(invalid(
            path,
            format!(
                "`data` window {}, frame {}, node {} is not finite",
                i / (t * v * c),
                (i / (v * c)) % t,
                (i / c) % v
            ),
        ));
    }
    let labels = match npz_array(path, &mut npz, "label")? {
        None => None,
        Some((ls, l)) => {
            if ls != [n, t] {
                return Err(invalid(
                    path,
                    format!("`label` has shape {ls:?}, expected [{n}, {t}]"),
                ));
            }
            let l: Vec<i64> = l.iter().map(|&x| x as i64).collect();
            check_labels(path, &l, CLASS_NAMES.len())?;
            Some(l)
        }
    };
    Ok((0..n)
        .map(|b| {
            let motion = HostTensor::from_fn([1, 3, t, v, 1], |i| {
                let node = i % v;
                let f = (i / v) % t;
                let ch = i / (v * t);
                data[((b * t + f) * v + node) * c + ch] as f32
            });
            Sequence {
                name: format!("{}[{b}]", path.display()),
                motion,
                labels: labels.as_ref().map(|l| l[b * t..(b + 1) * t].to_vec()),
                image: None,
                frame_files: Vec::new(),
            }
        })
        .collect())
}

/// The authors' per-sequence JSON: `nodes` (T x V x 4: x, y, z, confidence; the confidence is
/// dropped), `label` (T ints, optional here), `color_path` (optional image paths).
pub fn read_json(path: &Path, nodes: usize) -> Result<Sequence> {
    let v = read_json_value(path)?;
    let (t, data) = json_nodes(path, &v, nodes)?;
    Ok(Sequence {
        name: path.display().to_string(),
        motion: HostTensor::new([1, 3, t, nodes, 1], data),
        labels: json_labels(path, &v, t)?,
        image: None,
        frame_files: json_frame_files(path, &v)?,
    })
}

/// `nodes` (T x V x 4) as T and the (3, T, V) coordinates.
fn json_nodes(path: &Path, v: &Value, nodes: usize) -> Result<(usize, Vec<f32>)> {
    let frames = v
        .get("nodes")
        .and_then(Value::as_array)
        .ok_or_else(|| invalid(path, "no `nodes` array (T x 26 x 4)"))?;
    if frames.is_empty() {
        return Err(invalid(
            path,
            "`nodes` is empty: a sequence needs at least one frame",
        ));
    }
    let t = frames.len();
    let mut data = vec![0f32; 3 * t * nodes];
    for (f, frame) in frames.iter().enumerate() {
        let frame = frame
            .as_array()
            .ok_or_else(|| invalid(path, format!("frame {f} of `nodes` is not an array")))?;
        if frame.len() != nodes {
            return Err(invalid(
                path,
                format!("frame {f} has {} nodes, expected {nodes}", frame.len()),
            ));
        }
        for (n, node) in frame.iter().enumerate() {
            let vals = node.as_array().filter(|a| a.len() >= 3).ok_or_else(|| {
                invalid(
                    path,
                    format!("frame {f}, node {n}: expected [x, y, z, confidence]"),
                )
            })?;
            for c in 0..3 {
                let x = vals[c].as_f64().filter(|x| x.is_finite()).ok_or_else(|| {
                    invalid(
                        path,
                        format!(
                            "frame {f}, node {n}: coordinate {c} is {} (not a finite number)",
                            vals[c]
                        ),
                    )
                })?;
                data[(c * t + f) * nodes + n] = x as f32;
            }
        }
    }
    Ok((t, data))
}

/// `label`, if present: T labels, each a class or -1.
fn json_labels(path: &Path, v: &Value, t: usize) -> Result<Option<Vec<i64>>> {
    Ok(match v.get("label") {
        None | Some(Value::Null) => None,
        Some(Value::Array(a)) => {
            let labels = a
                .iter()
                .enumerate()
                .map(|(i, x)| {
                    x.as_i64()
                        .ok_or_else(|| invalid(path, format!("label {i} is {x}, not an integer")))
                })
                .collect::<Result<Vec<i64>>>()?;
            if labels.len() != t {
                return Err(invalid(
                    path,
                    format!("{} labels for {t} frames of `nodes`", labels.len()),
                ));
            }
            check_labels(path, &labels, CLASS_NAMES.len())?;
            Some(labels)
        }
        Some(other) => return Err(invalid(path, format!("`label` is {other}, not an array"))),
    })
}

/// `color_path`, if present: one image path (relative to the JSON file) or null per frame.
fn json_frame_files(path: &Path, v: &Value) -> Result<Vec<Option<PathBuf>>> {
    Ok(match v.get("color_path") {
        Some(Value::Array(a)) => {
            let base = path.parent().unwrap_or(Path::new("."));
            a.iter()
                .enumerate()
                .map(|(i, p)| match p {
                    Value::Null => Ok(None),
                    Value::String(s) if !s.is_empty() => Ok(Some(base.join(s))),
                    other => Err(invalid(
                        path,
                        format!(
                            "`color_path` entry {i} is {other}: expected an image path or null"
                        ),
                    )),
                })
                .collect::<Result<Vec<_>>>()?
        }
        _ => Vec::new(),
    })
}

/// safetensors with `motion` (N, 3, T, V, 1), optional `image` (N, 3, Ti, H, W) and optional
/// `label` (N, T): one sequence per window.
pub fn read_safetensors(path: &Path) -> Result<Vec<Sequence>> {
    let file = WeightFile::open(path)?;
    let motion = &file
        .get("motion")
        .ok_or_else(|| invalid(path, "no `motion` tensor (N, 3, T, 26, 1)"))?
        .tensor;
    let s = motion.shape().to_vec();
    if s.len() != 5 || s[0] == 0 || s[2] == 0 {
        return Err(invalid(
            path,
            format!("`motion` has shape {s:?}, expected (N, 3, T, 26, 1) with N, T >= 1"),
        ));
    }
    let (n, t) = (s[0], s[2]);
    let labels = match file.get("label") {
        None => None,
        Some(l) => {
            if l.tensor.shape() != [n, t] {
                return Err(invalid(
                    path,
                    format!(
                        "`label` has shape {:?}, expected [{n}, {t}]",
                        l.tensor.shape()
                    ),
                ));
            }
            let all: Vec<i64> = l.tensor.data().iter().map(|&x| x.round() as i64).collect();
            check_labels(path, &all, CLASS_NAMES.len())?;
            Some(all)
        }
    };
    let image = file.get("image").map(|i| i.tensor.clone());
    if let Some(img) = &image
        && (img.shape().len() != 5 || img.shape()[0] != n)
    {
        return Err(invalid(
            path,
            format!(
                "`image` has shape {:?}, expected ({n}, 3, Ti, H, W)",
                img.shape()
            ),
        ));
    }
    Ok((0..n)
        .map(|i| Sequence {
            name: if n == 1 {
                path.display().to_string()
            } else {
                format!("{}[{i}]", path.display())
            },
            motion: motion.batch(i, 1),
            labels: labels.as_ref().map(|l| l[i * t..(i + 1) * t].to_vec()),
            image: image.as_ref().map(|img| img.batch(i, 1)),
            frame_files: Vec::new(),
        })
        .collect())
}
