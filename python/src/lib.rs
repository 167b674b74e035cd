//! `mmgcn._native`: the Rust library behind the `mmgcn` Python package (`pysrc/mmgcn`).
//! C-contiguous NumPy float32 arrays in (copied once into a host tensor; the Python wrapper
//! converts other layouts and dtypes first) and out; every library error becomes a Python
//! exception with the library's message (`ValueError` for bad input and checkpoints,
//! `RuntimeError` for devices and limits); forwards run with the GIL released.

use std::sync::Mutex;

use mmgcn::backend::{Cpu, Executor, Gpu, Opened, Reference};
use mmgcn::backend::Backend;
use mmgcn::device::{Context, DeviceOptions, KernelChoice, Precision};
use mmgcn::layout::Layout;
use mmgcn::metrics::{Report, Variant, segments};
use mmgcn::model::{DEMO_WEIGHTS, Model};
use mmgcn::segmenter::{self, Windows};
use mmgcn::weights::WeightFile;
use mmgcn::{Error, HostTensor};
use numpy::{
    IntoPyArray, PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};

/// The library's error as the Python exception a caller expects.
fn py_err(e: Error) -> PyErr {
    match e {
        Error::NoAdapter { .. }
        | Error::AdapterNotFound { .. }
        | Error::RequestDevice { .. }
        | Error::Gpu { .. }
        | Error::Limit { .. } => PyRuntimeError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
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

/// A loaded model on one executor (one per Python object, never moved in a hot path: boxing
/// the larger variant buys nothing).
#[allow(clippy::large_enum_variant)]
enum Loaded {
    Gpu(Gpu, Model<Gpu>),
    Cpu(Cpu, Model<Cpu>),
    Reference(Reference, Model<Reference>),
}

/// Runs `$body` with `$b` the executor and `$m` the model of a [`Loaded`].
macro_rules! with_model {
    ($loaded:expr, ($b:ident, $m:ident) => $body:expr) => {
        match $loaded {
            Loaded::Gpu($b, $m) => $body,
            Loaded::Cpu($b, $m) => $body,
            Loaded::Reference($b, $m) => $body,
        }
    };
}

/// A PGCN, TFGCN or MMGCN checkpoint under the authors' names, loaded on an executor.
#[pyclass(module = "mmgcn._native", frozen)]
struct NativeModel {
    loaded: Loaded,
    device: String,
}

#[pymethods]
impl NativeModel {
    #[new]
    #[pyo3(signature = (weights, device="auto", threads=None, kernels="auto", precision="f32", graph=None))]
    fn new(
        weights: &Bound<'_, PyAny>,
        device: &str,
        threads: Option<usize>,
        kernels: &str,
        precision: &str,
        graph: Option<&str>,
    ) -> PyResult<Self> {
        let options = DeviceOptions {
            kernels: KernelChoice::parse(kernels).map_err(py_err)?,
            precision: Precision::parse(precision).map_err(py_err)?,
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
        let (opened, said) = Executor::parse(device, threads)
            .and_then(|e| e.open_with(options))
            .map_err(py_err)?;
        let given = graph.map(Layout::parse).transpose().map_err(py_err)?;
        let layout = Some(Layout::for_checkpoint(&file, given.as_ref()).map_err(py_err)?);
        let layout = layout.as_ref();
        let loaded = match opened {
            Opened::Gpu(b, _) => Loaded::Gpu(
                b.clone(),
                Model::load(&file, &b, layout, None).map_err(py_err)?,
            ),
            Opened::Cpu(b) => Loaded::Cpu(
                b.clone(),
                Model::load(&file, &b, layout, None).map_err(py_err)?,
            ),
            Opened::Reference(b) => {
                Loaded::Reference(b, Model::load(&file, &b, layout, None).map_err(py_err)?)
            }
        };
        Ok(Self {
            loaded,
            device: said,
        })
    }

    #[getter]
    fn kind(&self) -> String {
        with_model!(&self.loaded, (_b, m) => m.kind().to_string())
    }

    #[getter]
    fn classes(&self) -> usize {
        with_model!(&self.loaded, (_b, m) => m.classes())
    }

    #[getter]
    fn nodes(&self) -> usize {
        with_model!(&self.loaded, (_b, m) => m.nodes())
    }

    #[getter]
    fn channels(&self) -> usize {
        with_model!(&self.loaded, (_b, m) => m.channels())
    }

    #[getter]
    fn class_names(&self) -> Vec<String> {
        with_model!(&self.loaded, (_b, m) => m.layout().classes().to_vec())
    }

    #[getter]
    fn node_names(&self) -> Vec<String> {
        with_model!(&self.loaded, (_b, m) => m.layout().nodes().to_vec())
    }

    #[getter]
    fn layout(&self) -> String {
        with_model!(&self.loaded, (_b, m) => m.layout().to_json())
    }

    #[getter]
    fn takes_images(&self) -> bool {
        with_model!(&self.loaded, (_b, m) => m.takes_images())
    }

    #[getter]
    fn device(&self) -> String {
        self.device.clone()
    }

    #[getter]
    fn precision(&self) -> String {
        with_model!(&self.loaded, (b, _m) => b.precision().to_string())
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
            .detach(|| {
                with_model!(&self.loaded, (b, m) => m.run(b, &motion, image.as_ref()))
            })
            .map_err(py_err)?;
        to_numpy(py, logits)
    }

    /// One sequence (1, C, T, V, 1) as windows -> mean logits (1, classes, T).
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
                let run = |w: Windows| {
                    with_model!(&self.loaded, (b, m) => {
                        segmenter::segment_windowed(b, m, &motion, image.as_ref(), w, batch)
                    })
                };
                if window == 0 {
                    with_model!(&self.loaded, (b, m) => m.run(b, &motion, image.as_ref()))
                } else {
                    Windows::new(window, hop).and_then(run)
                }
            })
            .map_err(py_err)?;
        to_numpy(py, logits)
    }
}

/// The streaming Segmenter on one executor.
#[allow(clippy::large_enum_variant)]
enum Streaming {
    Gpu(segmenter::Segmenter<Gpu>),
    Cpu(segmenter::Segmenter<Cpu>),
    Reference(segmenter::Segmenter<Reference>),
}

macro_rules! with_segmenter {
    ($s:expr, $seg:ident => $body:expr) => {
        match $s {
            Streaming::Gpu($seg) => $body,
            Streaming::Cpu($seg) => $body,
            Streaming::Reference($seg) => $body,
        }
    };
}

/// `seg` giving provisional labels too when asked.
fn with<B: mmgcn::backend::Backend + Clone>(
    seg: mmgcn::Result<segmenter::Segmenter<B>>,
    provisional: Option<segmenter::Provisional>,
) -> mmgcn::Result<segmenter::Segmenter<B>> {
    match provisional {
        Some(p) => seg?.with_provisional(p),
        None => seg,
    }
}

#[pyclass(module = "mmgcn._native", frozen)]
struct NativeSegmenter {
    inner: Mutex<Streaming>,
    classes: usize,
    latency: usize,
}

/// A sequence as NumPy: motion (1, C, T, V, 1) and labels (T,).
type Scene<'py> = (Bound<'py, PyArrayDyn<f32>>, Bound<'py, PyArray1<i64>>);

/// (start, labels (K,), scores (K, classes)).
type Labels<'py> = (
    usize,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArrayDyn<f32>>,
);

impl NativeSegmenter {
    fn returned<'py>(&self, py: Python<'py>, done: segmenter::Labels) -> PyResult<Labels<'py>> {
        let frames = done.labels.len();
        let scores = HostTensor::new(vec![frames, self.classes], done.scores);
        Ok((
            done.start,
            done.labels.into_pyarray(py),
            to_numpy(py, scores)?,
        ))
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
        let inner = match &model.loaded {
            Loaded::Gpu(b, m) => {
                Streaming::Gpu(with(segmenter::Segmenter::new(b, m, w), provisional).map_err(py_err)?)
            }
            Loaded::Cpu(b, m) => {
                Streaming::Cpu(with(segmenter::Segmenter::new(b, m, w), provisional).map_err(py_err)?)
            }
            Loaded::Reference(b, m) => {
                Streaming::Reference(with(segmenter::Segmenter::new(b, m, w), provisional).map_err(py_err)?)
            }
        };
        Ok(Self {
            inner: Mutex::new(inner),
            classes: model.classes(),
            latency: window,
        })
    }

    #[getter]
    fn latency_frames(&self) -> usize {
        self.latency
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
        let done = py
            .detach(|| {
                let mut s = self.inner.lock().unwrap_or_else(|e| e.into_inner());
                with_segmenter!(&mut *s, seg => seg.push(&frames, images.as_ref()))
            })
            .map_err(py_err)?;
        Ok((
            self.returned(py, done.finalized)?,
            self.returned(py, done.provisional)?,
        ))
    }

    fn finish<'py>(&self, py: Python<'py>) -> PyResult<Labels<'py>> {
        let done = py
            .detach(|| {
                let mut s = self.inner.lock().unwrap_or_else(|e| e.into_inner());
                with_segmenter!(&mut *s, seg => seg.finish())
            })
            .map_err(py_err)?;
        self.returned(py, done)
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

/// A built-in layout's (or a layout file's) JSON, checked.
#[pyfunction]
fn layout_json(name_or_file: &str) -> PyResult<String> {
    Layout::parse(name_or_file).map(|l| l.to_json()).map_err(py_err)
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
    m.add("CLASS_NAMES", Layout::bimacs().classes().to_vec())?;
    Ok(())
}
