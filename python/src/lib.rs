//! `mmgcn._native`: the Rust library behind the `mmgcn` Python package (`pysrc/mmgcn`).
//! C-contiguous NumPy float32 arrays in (copied once into a host tensor; the Python wrapper
//! converts other layouts and dtypes first) and out; every library error becomes a Python
//! exception of its kind with the library's message (`ShapeError`, `LimitError`, ...: each a
//! `ValueError` for bad input and checkpoints, a `RuntimeError` for devices and limits, as
//! before there were kinds); forwards run with the GIL released.

use std::sync::Mutex;

use mmgcn::backend::CpuKernels;
use mmgcn::device::{Context, DeviceOptions, KernelChoice, Precision};
use mmgcn::error::LimitKind;
use mmgcn::io::safetensors::WeightFile;
use mmgcn::layout::Layout;
use mmgcn::metrics::{Report, Variant, segments};
use mmgcn::model::DEMO_WEIGHTS;
use mmgcn::segmenter::{self, Windows};
use mmgcn::session::{Session, SessionOptions, SessionSegmenter};
use mmgcn::{Error, HostTensor};
use numpy::{
    IntoPyArray, PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};

// One exception class per kind of the library's error, each a subclass of the built-in
// callers caught before there were kinds (ValueError for input, RuntimeError for devices and
// limits), so `except ValueError` still catches what it did.
create_exception!(
    _native,
    ShapeError,
    PyValueError,
    "A tensor of the wrong shape."
);
create_exception!(
    _native,
    ParamError,
    PyValueError,
    "An op parameter out of range."
);
create_exception!(
    _native,
    FileError,
    PyValueError,
    "A file that could not be read or written."
);
create_exception!(
    _native,
    WeightsError,
    PyValueError,
    "A checkpoint that does not hold the model's weights."
);
create_exception!(
    _native,
    InvalidInputError,
    PyValueError,
    "Input refused, with what was expected."
);
create_exception!(
    _native,
    NoAdapterError,
    PyRuntimeError,
    "No wgpu adapter at all."
);
create_exception!(
    _native,
    AdapterNotFoundError,
    PyRuntimeError,
    "No adapter of the name asked for."
);
create_exception!(
    _native,
    RequestDeviceError,
    PyRuntimeError,
    "The adapter would not open a device."
);
create_exception!(
    _native,
    GpuError,
    PyRuntimeError,
    "The device failed or was lost."
);
create_exception!(
    _native,
    LimitError,
    PyRuntimeError,
    "Work over a device or host limit; `kind` names which."
);

/// The name `LimitError.kind` gives each limit.
fn limit_name(kind: LimitKind) -> &'static str {
    match kind {
        LimitKind::StorageBinding => "storage_binding",
        LimitKind::Buffer => "buffer",
        LimitKind::Workgroup => "workgroup",
        LimitKind::LoopBudget => "loop_budget",
        LimitKind::U32 => "u32",
        LimitKind::HostMemory => "host_memory",
    }
}

/// The library's error as its kind's exception.
fn py_err(e: Error) -> PyErr {
    let message = e.to_string();
    match e {
        Error::Shape { .. } => ShapeError::new_err(message),
        Error::Param { .. } => ParamError::new_err(message),
        Error::Io { .. } => FileError::new_err(message),
        Error::Weights { .. } => WeightsError::new_err(message),
        Error::Invalid { .. } => InvalidInputError::new_err(message),
        Error::NoAdapter { .. } => NoAdapterError::new_err(message),
        Error::AdapterNotFound { .. } => AdapterNotFoundError::new_err(message),
        Error::RequestDevice { .. } => RequestDeviceError::new_err(message),
        Error::Gpu { .. } => GpuError::new_err(message),
        Error::Limit { kind, .. } => {
            let err = LimitError::new_err(message);
            Python::attach(|py| {
                // Setting an attribute on a fresh exception cannot fail in practice; if it
                // did, the exception still carries the message.
                let _ = err.value(py).setattr("kind", limit_name(kind));
            });
            err
        }
    }
}

/// Every exception class `py_err` raises, by name, for the module.
fn add_exceptions(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("ShapeError", py.get_type::<ShapeError>())?;
    m.add("ParamError", py.get_type::<ParamError>())?;
    m.add("FileError", py.get_type::<FileError>())?;
    m.add("WeightsError", py.get_type::<WeightsError>())?;
    m.add("InvalidInputError", py.get_type::<InvalidInputError>())?;
    m.add("NoAdapterError", py.get_type::<NoAdapterError>())?;
    m.add(
        "AdapterNotFoundError",
        py.get_type::<AdapterNotFoundError>(),
    )?;
    m.add("RequestDeviceError", py.get_type::<RequestDeviceError>())?;
    m.add("GpuError", py.get_type::<GpuError>())?;
    m.add("LimitError", py.get_type::<LimitError>())?;
    Ok(())
}

/// A NumPy float32 array as a host tensor (one copy: the host side of the upload).
fn host(a: &PyReadonlyArrayDyn<'_, f32>, what: &str) -> PyResult<HostTensor> {
    let shape = a.shape().to_vec();
    let data = match a.as_slice() {
        Ok(s) => s.to_vec(),
        Err(_) => {
            return Err(PyValueError::new_err(format!(
                "{what}: expected a C-contiguous float32 array"
            )));
        }
    };
    Ok(HostTensor::new(shape, data))
}

fn to_numpy<'py>(py: Python<'py>, t: HostTensor) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let shape = t.shape().to_vec();
    // The downloaded Vec becomes the array's memory: no copy on the way out.
    let flat = t.into_data().into_pyarray(py);
    flat.reshape(shape)
}

/// A PGCN, TFGCN or MMGCN checkpoint under the authors' names, loaded on an executor.
#[pyclass(module = "mmgcn._native", frozen)]
struct NativeModel {
    session: Session,
}

#[pymethods]
impl NativeModel {
    #[new]
    #[pyo3(signature = (weights, device="auto", threads=None, kernels="auto", precision="f32", graph=None, cpu_kernels=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        weights: &Bound<'_, PyAny>,
        device: &str,
        threads: Option<usize>,
        kernels: &str,
        precision: &str,
        graph: Option<&str>,
        cpu_kernels: Option<&str>,
    ) -> PyResult<Self> {
        let options = SessionOptions {
            device: device.to_string(),
            threads,
            cpu_kernels: cpu_kernels
                .map(CpuKernels::parse)
                .transpose()
                .map_err(py_err)?,
            device_options: DeviceOptions {
                kernels: KernelChoice::parse(kernels).map_err(py_err)?,
                precision: Precision::parse(precision).map_err(py_err)?,
                ..DeviceOptions::default()
            },
            layout: graph.map(Layout::parse).transpose().map_err(py_err)?,
        };
        let file = if let Ok(bytes) = weights.cast::<PyBytes>() {
            WeightFile::from_bytes(bytes.as_bytes(), "weights (bytes)")
        } else {
            let path: std::path::PathBuf = weights.extract().map_err(|_| {
                PyValueError::new_err("weights: expected a path (str or os.PathLike) or bytes")
            })?;
            WeightFile::open(&path)
        }
        .map_err(py_err)?;
        let session = Session::open(&file, &options).map_err(py_err)?;
        Ok(Self { session })
    }

    #[getter]
    fn kind(&self) -> String {
        self.session.kind().to_string()
    }

    #[getter]
    fn classes(&self) -> usize {
        self.session.classes()
    }

    #[getter]
    fn nodes(&self) -> usize {
        self.session.nodes()
    }

    #[getter]
    fn channels(&self) -> usize {
        self.session.channels()
    }

    #[getter]
    fn class_names(&self) -> Vec<String> {
        self.session.layout().classes().to_vec()
    }

    #[getter]
    fn node_names(&self) -> Vec<String> {
        self.session.layout().nodes().to_vec()
    }

    #[getter]
    fn layout(&self) -> String {
        self.session.layout().to_json()
    }

    #[getter]
    fn takes_images(&self) -> bool {
        self.session.takes_images()
    }

    #[getter]
    fn device(&self) -> String {
        self.session.device().to_string()
    }

    #[getter]
    fn precision(&self) -> String {
        self.session.precision().to_string()
    }

    #[pyo3(signature = (motion, image=None))]
    fn forward<'py>(
        &self,
        py: Python<'py>,
        motion: PyReadonlyArrayDyn<'py, f32>,
        image: Option<PyReadonlyArrayDyn<'py, f32>>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let motion = host(&motion, "motion")?;
        let image = image.map(|i| host(&i, "image")).transpose()?;
        let logits = py
            .detach(|| self.session.forward(&motion, image.as_ref()))
            .map_err(py_err)?;
        to_numpy(py, logits)
    }

    /// One sequence (1, C, T, V, 1) as windows (window 0: whole) -> mean logits (1, classes, T).
    #[pyo3(signature = (motion, image=None, window=120, hop=30, batch=4))]
    fn segment_logits<'py>(
        &self,
        py: Python<'py>,
        motion: PyReadonlyArrayDyn<'py, f32>,
        image: Option<PyReadonlyArrayDyn<'py, f32>>,
        window: usize,
        hop: usize,
        batch: usize,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let motion = host(&motion, "motion")?;
        let image = image.map(|i| host(&i, "image")).transpose()?;
        let logits = py
            .detach(|| {
                let windows = (window > 0)
                    .then(|| Windows::new(window, hop))
                    .transpose()?;
                self.session
                    .segment_logits(&motion, image.as_ref(), windows, batch)
            })
            .map_err(py_err)?;
        to_numpy(py, logits)
    }
}

#[pyclass(module = "mmgcn._native", frozen)]
struct NativeSegmenter {
    inner: Mutex<SessionSegmenter>,
}

/// A sequence as NumPy: motion (1, C, T, V, 1) and labels (T,).
type Scene<'py> = (Bound<'py, PyArrayDyn<f32>>, Bound<'py, PyArray1<i64>>);

/// (start, labels (K,), scores (K, classes)).
type Labels<'py> = (
    usize,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArrayDyn<f32>>,
);

fn returned<'py>(
    py: Python<'py>,
    classes: usize,
    done: segmenter::Labels,
) -> PyResult<Labels<'py>> {
    let frames = done.labels.len();
    let scores = HostTensor::new(vec![frames, classes], done.scores);
    Ok((
        done.start,
        done.labels.into_pyarray(py),
        to_numpy(py, scores)?,
    ))
}

impl NativeSegmenter {
    /// The segmenter, locked (a panic in another thread's push leaves it usable: a push
    /// keeps nothing of a failed call).
    fn lock(&self) -> std::sync::MutexGuard<'_, SessionSegmenter> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[pymethods]
impl NativeSegmenter {
    #[new]
    #[pyo3(signature = (model, window=120, hop=30, provisional_lag=None, every_push=true))]
    fn new(
        model: &NativeModel,
        window: usize,
        hop: usize,
        provisional_lag: Option<usize>,
        every_push: bool,
    ) -> PyResult<Self> {
        let w = Windows::new(window, hop).map_err(py_err)?;
        let provisional = provisional_lag.map(|lag| segmenter::Provisional { lag, every_push });
        let inner = model.session.segmenter(w, provisional).map_err(py_err)?;
        Ok(Self {
            inner: Mutex::new(inner),
        })
    }

    #[getter]
    fn latency_frames(&self) -> usize {
        self.lock().latency_frames()
    }

    #[pyo3(signature = (frames, images=None))]
    fn push<'py>(
        &self,
        py: Python<'py>,
        frames: PyReadonlyArrayDyn<'py, f32>,
        images: Option<PyReadonlyArrayDyn<'py, f32>>,
    ) -> PyResult<(Labels<'py>, Labels<'py>)> {
        let frames = host(&frames, "frames")?;
        let images = images.map(|i| host(&i, "images")).transpose()?;
        let (done, classes) = py
            .detach(|| {
                let mut s = self.lock();
                s.push(&frames, images.as_ref()).map(|d| (d, s.classes()))
            })
            .map_err(py_err)?;
        Ok((
            returned(py, classes, done.finalized)?,
            returned(py, classes, done.provisional)?,
        ))
    }

    fn finish<'py>(&self, py: Python<'py>) -> PyResult<Labels<'py>> {
        let (done, classes) = py
            .detach(|| {
                let mut s = self.lock();
                s.finish().map(|d| (d, s.classes()))
            })
            .map_err(py_err)?;
        returned(py, classes, done)
    }
}

/// Scores (truth, prediction) label sequences: the ten keys of `mmgcn eval --json`.
#[pyfunction]
#[pyo3(signature = (truth, pred, variant="standard", classes=14))]
fn metrics<'py>(
    py: Python<'py>,
    truth: Vec<Vec<i64>>,
    pred: Vec<Vec<i64>>,
    variant: &str,
    classes: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let variant = match variant {
        "standard" => Variant::Standard,
        "authors" => Variant::Authors,
        other => {
            return Err(PyValueError::new_err(format!(
                "variant: expected 'standard' or 'authors'; found {other:?}"
            )));
        }
    };
    if truth.len() != pred.len() {
        return Err(PyValueError::new_err(format!(
            "{} truth sequences but {} predictions",
            truth.len(),
            pred.len()
        )));
    }
    let pairs: Vec<(&[i64], &[i64])> = truth
        .iter()
        .zip(&pred)
        .map(|(t, p)| (t.as_slice(), p.as_slice()))
        .collect();
    let report = Report::new(variant, classes, &pairs).map_err(py_err)?;
    let d = PyDict::new(py);
    if let serde_json::Value::Object(map) = report.to_json() {
        for (k, v) in map {
            match v {
                serde_json::Value::String(s) => d.set_item(k, s)?,
                serde_json::Value::Number(n) if n.is_u64() => d.set_item(k, n.as_u64())?,
                serde_json::Value::Number(n) => d.set_item(k, n.as_f64())?,
                other => d.set_item(k, other.to_string())?,
            }
        }
    }
    Ok(d)
}

/// Runs of equal labels: (start, end, label, name) with `end` exclusive, named by
/// `class_names` (the bimacs classes when not given).
#[pyfunction]
#[pyo3(signature = (labels, class_names=None))]
fn label_segments(
    labels: Vec<i64>,
    class_names: Option<Vec<String>>,
) -> Vec<(usize, usize, i64, String)> {
    let names = class_names.unwrap_or_else(|| Layout::bimacs().classes().to_vec());
    segments(&labels, &[])
        .iter()
        .map(|s| {
            let name = usize::try_from(s.label)
                .ok()
                .and_then(|i| names.get(i).cloned())
                .unwrap_or_else(|| "unlabelled".to_string());
            (s.start, s.end, s.label, name)
        })
        .collect()
}

/// One sequence as `read_sequences` gives it: name, motion, labels, image.
type SequenceArrays<'py> = (
    String,
    Bound<'py, PyArrayDyn<f32>>,
    Option<Bound<'py, PyArray1<i64>>>,
    Option<Bound<'py, PyArrayDyn<f32>>>,
);

/// The layout named by `graph` (a built-in name or a layout file) or given as JSON text
/// (`layout`, a model's own); bimacs without either.
fn layout_of(graph: Option<&str>, layout: Option<&str>) -> mmgcn::Result<Layout> {
    match (graph, layout) {
        (_, Some(json)) => Layout::from_json(json, "the model's layout"),
        (Some(g), None) => Layout::parse(g),
        (None, None) => Ok(Layout::bimacs()),
    }
}

/// Every sequence of a file the CLI reads (.json, .npz, .npy with `labels` beside it,
/// .safetensors, .bvh resampled to `fps`) in a layout: (name, motion (1, C, T, V, 1), labels (T,) or None, image
/// (1, 3, Ti, H, W) or None). With `frames`, a sequence whose file names its camera frames
/// (`color_path`) gets them loaded at 1 fps, as `mmgcn segment` loads them for MMGCN.
#[pyfunction]
#[pyo3(signature = (path, graph=None, layout=None, labels=None, frames=false, fps=None))]
fn read_sequences<'py>(
    py: Python<'py>,
    path: std::path::PathBuf,
    graph: Option<&str>,
    layout: Option<&str>,
    labels: Option<std::path::PathBuf>,
    frames: bool,
    fps: Option<f64>,
) -> PyResult<Vec<SequenceArrays<'py>>> {
    let seqs = py
        .detach(|| -> mmgcn::Result<_> {
            let layout = layout_of(graph, layout)?;
            let mut seqs =
                mmgcn::io::sequences::read_sequences(&path, &layout, labels.as_deref(), fps)?;
            if frames {
                for seq in seqs.iter_mut().filter(|s| s.image.is_none()) {
                    if !seq.frame_files.is_empty() {
                        let t = seq.motion.shape()[2];
                        let picked = mmgcn::io::frames::select_frames(&seq.frame_files, 0, t)?;
                        seq.image = Some(mmgcn::io::frames::load_frames(&picked, None)?);
                    }
                }
            }
            Ok(seqs)
        })
        .map_err(py_err)?;
    seqs.into_iter()
        .map(|s| {
            let labels = s.labels.map(|l| l.into_pyarray(py));
            let image = s.image.map(|i| to_numpy(py, i)).transpose()?;
            Ok((s.name, to_numpy(py, s.motion)?, labels, image))
        })
        .collect()
}

/// A built-in layout's (or a layout file's) JSON, checked.
#[pyfunction]
fn layout_json(name_or_file: &str) -> PyResult<String> {
    Layout::parse(name_or_file)
        .map(|l| l.to_json())
        .map_err(py_err)
}

/// Every wgpu adapter this machine has: name, backend, device type, driver.
#[pyfunction]
fn adapters(py: Python<'_>) -> PyResult<Bound<'_, PyList>> {
    let list = PyList::empty(py);
    for a in py.detach(Context::list_adapters) {
        let d = PyDict::new(py);
        d.set_item("name", a.name)?;
        d.set_item("backend", format!("{:?}", a.backend))?;
        d.set_item("device_type", format!("{:?}", a.device_type))?;
        d.set_item("driver", a.driver)?;
        d.set_item("driver_info", a.driver_info)?;
        list.append(d)?;
    }
    Ok(list)
}

/// The built-in demo checkpoint's bytes (a TFGCN at widths / 8 trained on generated scenes).
#[pyfunction]
fn demo_weights(py: Python<'_>) -> Bound<'_, PyBytes> {
    PyBytes::new(py, DEMO_WEIGHTS)
}

/// The built-in demo scene (bimacs layout): motion (1, 3, T, 26, 1) float32 and labels (T,) int64.
#[pyfunction]
fn demo_scene(py: Python<'_>) -> PyResult<Scene<'_>> {
    scene_arrays(py, mmgcn::scenes::demo_scene())
}

fn scene_arrays(py: Python<'_>, s: mmgcn::io::sequences::Sequence) -> PyResult<Scene<'_>> {
    let labels = s.labels.unwrap_or_default();
    Ok((to_numpy(py, s.motion)?, labels.into_pyarray(py)))
}

/// The generated scene of `seed`: motion (1, 3, T, 26, 1) float32 and labels (T,) int64.
#[pyfunction]
fn scene(py: Python<'_>, seed: u64) -> PyResult<Scene<'_>> {
    scene_arrays(py, mmgcn::scenes::scene(seed))
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<NativeModel>()?;
    m.add_class::<NativeSegmenter>()?;
    m.add_function(wrap_pyfunction!(metrics, m)?)?;
    m.add_function(wrap_pyfunction!(label_segments, m)?)?;
    m.add_function(wrap_pyfunction!(adapters, m)?)?;
    m.add_function(wrap_pyfunction!(demo_weights, m)?)?;
    m.add_function(wrap_pyfunction!(demo_scene, m)?)?;
    m.add_function(wrap_pyfunction!(scene, m)?)?;
    m.add_function(wrap_pyfunction!(layout_json, m)?)?;
    m.add_function(wrap_pyfunction!(read_sequences, m)?)?;
    m.add("CLASS_NAMES", Layout::bimacs().classes().to_vec())?;
    add_exceptions(m)?;
    Ok(())
}
