//! Reading sequences to segment, in any [`Layout`]: the authors' per-sequence JSON (`nodes`
//! T x V x K, `label`, optional `color_path`), NumPy .npz windows (`data` (N, T, V, K),
//! `label` (N, T)), the authors' IKEA feeder's .npy (`(N, C, T, V, M)`, labels from a .npy
//! or JSON beside it) and safetensors (`motion` (N, C, T, V, 1), optional `image` and `label`
//! (N, T)), and BVH motion capture ([`crate::io::bvh`]). K is the layout's coordinates, optionally followed by a confidence (kept when the
//! layout takes one, dropped otherwise). Every problem is an error naming the file and what
//! is wrong.

use std::path::{Path, PathBuf};

use mmgcn_reference::HostTensor;
use serde_json::Value;

use crate::error::{Error, Result};
use crate::io::safetensors::WeightFile;
use crate::layout::{Layout, MAX_FPS};

/// One sequence (or window) to segment.
#[derive(Clone, Debug)]
pub struct Sequence {
    /// Where it came from (file, and index within it when a file holds several).
    pub name: String,
    /// (1, C, T, V, 1), the coordinates as given (millimetres in the authors' bimacs data,
    /// pixels in their IKEA data), and the confidence when the layout takes one.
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
    if classes == 0 {
        return Err(invalid(path, "labels of a layout with no classes"));
    }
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
    if classes == 0 {
        return Err(invalid(path, "labels of a layout with no classes"));
    }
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

/// Reads every sequence of `path` in `layout`, by its extension (.json, .npz, .npy,
/// .safetensors or .bvh). A .npy's labels are read from `labels` (a .npy of (N, T) or (T,),
/// or a JSON label file), when given. A .bvh is resampled to `fps` frames per second, else
/// to the layout's `motion_capture.fps`, else kept at its own rate; the other formats hold
/// frames as they are.
pub fn read_sequences(
    path: &Path,
    layout: &Layout,
    labels: Option<&Path>,
    fps: Option<f64>,
) -> Result<Vec<Sequence>> {
    let ext = path.extension().and_then(|e| e.to_str());
    if let Some(fps) = fps.filter(|f| !(f.is_finite() && *f > 0.0 && *f <= MAX_FPS)) {
        return Err(invalid(
            path,
            format!("a frame rate of {fps}: expected one in (0, {MAX_FPS}] frames per second"),
        ));
    }
    if labels.is_some() && ext != Some("npy") {
        return Err(invalid(
            path,
            "separate labels are read for a .npy only; the other formats carry their own",
        ));
    }
    match ext {
        Some("json") => Ok(vec![read_json(path, layout)?]),
        Some("npz") => read_npz(path, layout),
        Some("npy") => read_npy(path, layout, labels),
        Some("safetensors") => read_safetensors(path, layout),
        Some("bvh") => Ok(vec![Sequence {
            name: path.display().to_string(),
            motion: crate::io::bvh::read_bvh(path, layout, fps)?,
            labels: None,
            image: None,
            frame_files: Vec::new(),
        }]),
        _ => Err(invalid(
            path,
            "expected a .json (the authors' per-sequence format), .npz, .npy (the authors' IKEA \
             feeder's (N, C, T, V, M)), .safetensors or .bvh (motion capture) file",
        )),
    }
}

/// Which of a node's K stored values are the layout's channels: its coordinates, then the
/// confidence (stored right after them) when the layout takes one. None when K is too few
/// or too many.
fn channel_sources(layout: &Layout, stored: usize) -> Option<Vec<usize>> {
    let coords = layout.coordinates();
    let fits = if layout.confidence() {
        stored == coords + 1
    } else {
        stored == coords || stored == coords + 1
    };
    fits.then(|| (0..layout.channels()).collect())
}

fn stored_form(layout: &Layout) -> String {
    let names = layout.channel_names().join(", ");
    if layout.confidence() {
        format!("{} values per node ({names})", layout.channels())
    } else {
        format!(
            "{} values per node ({names}), or {} with a confidence last (dropped)",
            layout.coordinates(),
            layout.coordinates() + 1
        )
    }
}

/// One array of an npz archive as f64 values and its shape (float or integer dtypes).
fn npz_array(
    path: &Path,
    npz: &mut npyz::npz::NpzArchive<std::io::BufReader<std::fs::File>>,
    name: &str,
) -> Result<Option<(Vec<usize>, Vec<f64>)>> {
    let bad = |e: std::io::Error| invalid(path, format!("array `{name}`: {e}"));
    match npz.by_name(name).map_err(bad)? {
        None => Ok(None),
        Some(arr) => npy_values(path, name, arr).map(Some),
    }
}

/// A .npy array's shape and values as f64, in C order (f4, f8, i4 or i8, either byte order;
/// a Fortran-order array, as `np.save(a.T)` writes, is reordered; no pickled objects).
fn npy_values<R: std::io::Read>(
    path: &Path,
    name: &str,
    arr: npyz::NpyFile<R>,
) -> Result<(Vec<usize>, Vec<f64>)> {
    let bad = |e: std::io::Error| invalid(path, format!("array `{name}`: {e}"));
    let shape: Vec<usize> = arr.shape().iter().map(|&d| d as usize).collect();
    let fortran = arr.order() == npyz::Order::Fortran;
    let type_str = match arr.dtype() {
        npyz::DType::Plain(t) => t.to_string(),
        other => {
            return Err(invalid(
                path,
                format!(
                    "array `{name}` has dtype {other:?}: expected a plain number type (pickled \
                     objects are not read)"
                ),
            ));
        }
    };
    let values: Vec<f64> = match &type_str[1..] {
        "f8" => arr.into_vec::<f64>().map_err(bad)?,
        "f4" => widen(arr.into_vec::<f32>().map_err(bad)?),
        "i8" => arr
            .into_vec::<i64>()
            .map_err(bad)?
            .into_iter()
            .map(|v| v as f64)
            .collect(),
        "i4" => widen(arr.into_vec::<i32>().map_err(bad)?),
        other => {
            return Err(invalid(
                path,
                format!("array `{name}` has dtype {other}: expected f4, f8, i4 or i8"),
            ));
        }
    };
    let values = if fortran {
        fortran_to_c(&values, &shape)
    } else {
        values
    };
    Ok((shape, values))
}

/// Values stored in Fortran order (the first axis fastest) of an array of `shape`, in C order.
fn fortran_to_c(values: &[f64], shape: &[usize]) -> Vec<f64> {
    // Fortran strides: 1, d0, d0*d1, ...
    let mut strides = vec![1; shape.len()];
    for a in 1..shape.len() {
        strides[a] = strides[a - 1] * shape[a - 1];
    }
    (0..values.len())
        .map(|mut c| {
            let mut at = 0;
            for a in (0..shape.len()).rev() {
                at += (c % shape[a]) * strides[a];
                c /= shape[a];
            }
            values[at]
        })
        .collect()
}

fn widen<T: Into<f64>>(v: Vec<T>) -> Vec<f64> {
    v.into_iter().map(Into::into).collect()
}

/// The first value that is not finite, as (window, frame, node) of a (N, T, V, K) array.
fn first_not_finite(data: &[f64], [t, v, k]: [usize; 3]) -> Option<String> {
    let i = data.iter().position(|x| !x.is_finite())?;
    Some(format!(
        "window {}, frame {}, node {} is {}, not finite",
        i / (t * v * k),
        (i / (v * k)) % t,
        (i / k) % v,
        data[i]
    ))
}

/// Labels (N, T) of a file's windows, rounded to integers and checked against the classes.
fn window_labels(
    path: &Path,
    shape: &[usize],
    l: &[f64],
    [n, t]: [usize; 2],
    classes: usize,
) -> Result<Vec<i64>> {
    if shape != [n, t] && !(n == 1 && shape == [t]) {
        return Err(invalid(
            path,
            format!("labels of shape {shape:?}, expected [{n}, {t}] (a label per frame)"),
        ));
    }
    let l: Vec<i64> = l.iter().map(|&x| x.round() as i64).collect();
    check_labels(path, &l, classes)?;
    Ok(l)
}

/// NumPy windows: `data` (N, T, V, K; K as [`read_sequences`] says) and an optional `label`
/// (N, T).
pub fn read_npz(path: &Path, layout: &Layout) -> Result<Vec<Sequence>> {
    let mut npz = npyz::npz::NpzArchive::open(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => Error::Io {
            path: path.to_path_buf(),
            source: e,
        },
        _ => invalid(path, format!("not a readable .npz archive: {e}")),
    })?;
    let nodes = layout.num_nodes();
    let expected = format!("(N >= 1, T >= 1, {nodes}, K) with {}", stored_form(layout));
    let (shape, data) = npz_array(path, &mut npz, "data")?
        .ok_or_else(|| invalid(path, format!("no `data` array {expected}")))?;
    let sources = match *shape.as_slice() {
        [n, t, v, k] if n > 0 && t > 0 && v == nodes => channel_sources(layout, k),
        _ => None,
    };
    let Some(sources) = sources else {
        return Err(invalid(
            path,
            format!(
                "`data` has shape {shape:?}, expected {expected} (layout `{}`)",
                layout.name()
            ),
        ));
    };
    let (n, t, v, k) = (shape[0], shape[1], shape[2], shape[3]);
    if let Some(what) = first_not_finite(&data, [t, v, k]) {
        return Err(invalid(path, format!("`data` {what}")));
    }
    let labels = match npz_array(path, &mut npz, "label")? {
        None => None,
        Some((ls, l)) => Some(window_labels(path, &ls, &l, [n, t], layout.num_classes())?),
    };
    let c = sources.len();
    Ok((0..n)
        .map(|b| {
            let motion = HostTensor::from_fn([1, c, t, v, 1], |i| {
                let (node, f, ch) = (i % v, (i / v) % t, i / (v * t));
                data[((b * t + f) * v + node) * k + sources[ch]] as f32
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

/// The authors' IKEA feeder's data: a .npy of (N, C, T, V, M) (or one sequence (C, T, V,
/// M)) with M = 1 person and C as [`read_sequences`] says, and per-frame labels from
/// `labels` (a .npy (N, T) or (T,), or a JSON label file) when given.
pub fn read_npy(path: &Path, layout: &Layout, labels: Option<&Path>) -> Result<Vec<Sequence>> {
    let (shape, data) = open_npy(path)?;
    let ([n, k, t, v], sources) = npy_dims(path, &shape, layout)?;
    if let Some(i) = data.iter().position(|x| !x.is_finite()) {
        let (node, f, ch, b) = (i % v, (i / v) % t, (i / (v * t)) % k, i / (v * t * k));
        return Err(invalid(
            path,
            format!(
                "sequence {b}, channel {ch}, frame {f}, node {node} is {}, not finite",
                data[i]
            ),
        ));
    }
    let labels = labels
        .map(|lp| npy_labels(lp, [n, t], layout.num_classes()))
        .transpose()?;
    let c = sources.len();
    Ok((0..n)
        .map(|b| Sequence {
            name: if n == 1 {
                path.display().to_string()
            } else {
                format!("{}[{b}]", path.display())
            },
            motion: HostTensor::from_fn([1, c, t, v, 1], |i| {
                let rest = i % (t * v);
                data[(b * k + sources[i / (t * v)]) * t * v + rest] as f32
            }),
            labels: labels.as_ref().map(|l| l[b * t..(b + 1) * t].to_vec()),
            image: None,
            frame_files: Vec::new(),
        })
        .collect())
}

/// A .npy file's shape and values (in f64).
fn open_npy(p: &Path) -> Result<(Vec<usize>, Vec<f64>)> {
    let file = std::fs::File::open(p).map_err(|source| Error::Io {
        path: p.to_path_buf(),
        source,
    })?;
    let arr = npyz::NpyFile::new(std::io::BufReader::new(file))
        .map_err(|e| invalid(p, format!("not a readable .npy file: {e}")))?;
    npy_values(p, "data", arr)
}

/// (N, K, T, V) of a motion .npy of `shape`, and which stored channel each of the layout's
/// channels reads; an error saying what was expected otherwise.
fn npy_dims(path: &Path, shape: &[usize], layout: &Layout) -> Result<([usize; 4], Vec<usize>)> {
    let nodes = layout.num_nodes();
    let expected = format!(
        "(N, C, T, {nodes}, 1) or (C, T, {nodes}, 1) with N, T >= 1 and C {}",
        stored_form(layout)
    );
    let dims = match *shape {
        [n, c, t, v, m] => Some([n, c, t, v, m]),
        [c, t, v, m] => Some([1, c, t, v, m]),
        _ => None,
    };
    let Some([n, k, t, v, m]) = dims.filter(|d| d[0] > 0 && d[2] > 0 && d[3] == nodes) else {
        return Err(invalid(
            path,
            format!("data of shape {shape:?}, expected {expected}"),
        ));
    };
    if m != 1 {
        return Err(invalid(
            path,
            format!("data of shape {shape:?} holds {m} persons; the models take one (M = 1)"),
        ));
    }
    match channel_sources(layout, k) {
        Some(sources) => Ok(([n, k, t, v], sources)),
        None => Err(invalid(
            path,
            format!("data of shape {shape:?}, expected {expected}"),
        )),
    }
}

/// The per-frame labels of `n` sequences of `t` frames: a .npy (N, T) or (T,), or a JSON
/// label file.
fn npy_labels(lp: &Path, [n, t]: [usize; 2], classes: usize) -> Result<Vec<i64>> {
    if lp.extension().and_then(|e| e.to_str()) == Some("npy") {
        let (ls, l) = open_npy(lp)?;
        return window_labels(lp, &ls, &l, [n, t], classes);
    }
    let seqs = read_label_file(lp, classes)?;
    if seqs.len() != n || seqs.iter().any(|s| s.len() != t) {
        let lens: Vec<usize> = seqs.iter().map(Vec::len).collect();
        return Err(invalid(
            lp,
            format!("label sequences of lengths {lens:?}, expected {n} of {t} frames"),
        ));
    }
    Ok(seqs.concat())
}

/// The authors' per-sequence JSON: `nodes` (T x V x K: the coordinates, then a confidence,
/// kept when `layout` takes one and dropped otherwise), `label` (T ints, optional here),
/// `color_path` (optional image paths).
pub fn read_json(path: &Path, layout: &Layout) -> Result<Sequence> {
    let v = read_json_value(path)?;
    let (t, data) = json_nodes(path, &v, layout)?;
    Ok(Sequence {
        name: path.display().to_string(),
        motion: HostTensor::new([1, layout.channels(), t, layout.num_nodes(), 1], data),
        labels: json_labels(path, &v, t, layout.num_classes())?,
        image: None,
        frame_files: json_frame_files(path, &v)?,
    })
}

/// `nodes` (T x V x K) as T and the (C, T, V) channels.
fn json_nodes(path: &Path, v: &Value, layout: &Layout) -> Result<(usize, Vec<f32>)> {
    let (nodes, c) = (layout.num_nodes(), layout.channels());
    let frames = v.get("nodes").and_then(Value::as_array).ok_or_else(|| {
        invalid(
            path,
            format!(
                "no `nodes` array (T x {nodes} x K, {})",
                stored_form(layout)
            ),
        )
    })?;
    if frames.is_empty() {
        return Err(invalid(
            path,
            "`nodes` is empty: a sequence needs at least one frame",
        ));
    }
    let t = frames.len();
    let mut data = vec![0f32; c * t * nodes];
    for (f, frame) in frames.iter().enumerate() {
        let frame = frame
            .as_array()
            .ok_or_else(|| invalid(path, format!("frame {f} of `nodes` is not an array")))?;
        if frame.len() != nodes {
            return Err(invalid(
                path,
                format!(
                    "frame {f} has {} nodes, but the layout `{}` has {nodes}",
                    frame.len(),
                    layout.name()
                ),
            ));
        }
        for (n, node) in frame.iter().enumerate() {
            let sources = node
                .as_array()
                .and_then(|a| channel_sources(layout, a.len()).map(|s| (a, s)));
            let Some((vals, sources)) = sources else {
                return Err(invalid(
                    path,
                    format!(
                        "frame {f}, node {n} is {node}: expected {}",
                        stored_form(layout)
                    ),
                ));
            };
            for (ch, &src) in sources.iter().enumerate() {
                let x = vals[src]
                    .as_f64()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| {
                        invalid(
                            path,
                            format!(
                                "frame {f}, node {n}: value {src} is {} (not a finite number)",
                                vals[src]
                            ),
                        )
                    })?;
                data[(ch * t + f) * nodes + n] = x as f32;
            }
        }
    }
    Ok((t, data))
}

/// `label`, if present: T labels, each a class or -1.
fn json_labels(path: &Path, v: &Value, t: usize, classes: usize) -> Result<Option<Vec<i64>>> {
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
            check_labels(path, &labels, classes)?;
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

/// safetensors with `motion` (N, C, T, V, 1) in `layout`, optional `image` (N, 3, Ti, H, W)
/// and optional `label` (N, T): one sequence per window.
pub fn read_safetensors(path: &Path, layout: &Layout) -> Result<Vec<Sequence>> {
    let file = WeightFile::open(path)?;
    let (c, v) = (layout.channels(), layout.num_nodes());
    let expected = format!(
        "(N, {c}, T, {v}, 1) with N, T >= 1 (the layout `{}`: {})",
        layout.name(),
        layout.channel_names().join(", ")
    );
    let motion = file
        .get("motion")?
        .ok_or_else(|| invalid(path, format!("no `motion` tensor {expected}")))?
        .tensor;
    let s = motion.shape().to_vec();
    if !matches!(*s.as_slice(), [n, cs, t, vs, 1] if n > 0 && t > 0 && cs == c && vs == v) {
        return Err(invalid(
            path,
            format!("`motion` has shape {s:?}, expected {expected}"),
        ));
    }
    let (n, t) = (s[0], s[2]);
    let labels = match file.contains("label") {
        false => None,
        true => {
            let l = file.exact("label")?;
            Some(window_labels(
                path,
                l.shape(),
                l.data(),
                [n, t],
                layout.num_classes(),
            )?)
        }
    };
    let image = file.get("image")?.map(|i| i.tensor);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A .npy file of `descr` (its bytes as given) in C or Fortran order, as NumPy writes it.
    fn npy(path: &Path, descr: &str, fortran: bool, shape: &[usize], bytes: &[u8]) {
        let array = crate::io::npz::NpyArray {
            name: "data",
            dtype: descr.into(),
            shape: shape.to_vec(),
            bytes: bytes.to_vec(),
        };
        let mut out = array.to_npy();
        if fortran {
            // "False" and "True " have one length: the header keeps its padding.
            let at = out.windows(5).position(|w| w == b"False").unwrap();
            out[at..at + 5].copy_from_slice(b"True ");
        }
        std::fs::write(path, out).unwrap();
    }

    #[test]
    fn fortran_order_and_big_endian_npy_read_as_numpy_means_them() {
        let dir = std::env::temp_dir().join(format!("mmgcn-npy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let layout = Layout::ikea();
        // (N, C, T, V, M) = (2, 2, 3, 20, 1); value = its C-order flat index.
        let shape = [2usize, 2, 3, 20, 1];
        let n: usize = shape.iter().product();
        let c_order: Vec<f64> = (0..n).map(|i| i as f64).collect();
        // The same array in Fortran order: element (a, b, c, d, e) at a + 2 (b + 2 (c + 3 d)).
        let mut fortran = vec![0f64; n];
        for (i, &v) in c_order.iter().enumerate() {
            let (d, c, b, a) = (i % 20, (i / 20) % 3, (i / 60) % 2, i / 120);
            fortran[a + 2 * (b + 2 * (c + 3 * d))] = v;
        }
        let le = |v: &[f64]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let be = |v: &[f64]| v.iter().flat_map(|x| x.to_be_bytes()).collect::<Vec<u8>>();
        let cases = [
            ("c.npy", "<f8", false, le(&c_order)),
            ("f.npy", "<f8", true, le(&fortran)),
            ("be.npy", ">f8", false, be(&c_order)),
            ("fbe.npy", ">f8", true, be(&fortran)),
        ];
        let mut read = Vec::new();
        for (name, descr, f, bytes) in &cases {
            npy(&dir.join(name), descr, *f, &shape, bytes);
            let seqs = read_npy(&dir.join(name), &layout, None).unwrap();
            let values: Vec<f32> = seqs.iter().flat_map(|s| s.motion.data().to_vec()).collect();
            read.push(values);
        }
        let want: Vec<f32> = c_order.iter().map(|&v| v as f32).collect();
        for (values, (name, ..)) in read.iter().zip(&cases) {
            assert_eq!(values, &want, "{name}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
