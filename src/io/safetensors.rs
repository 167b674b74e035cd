//! Weights trained in PyTorch, read from safetensors under the authors' state-dict names.
//!
//! [`WeightFile`] parses a file once (f32, f16, bf16 and f64 tensors; `num_batches_tracked`
//! counters are recognised and set aside), keeping every value exactly: f16 and bf16 widen to
//! f32 exactly, and f64 tensors keep their f64 values beside an f32 copy. A model's loader
//! then reads it through a [`WeightReader`], in f64 (so the load-time folding of BatchNorm
//! rounds nothing the reference keeps), which records every problem it meets (a missing name,
//! a wrong shape) instead of stopping at the first, and at [`WeightReader::finish`] adds every
//! name nothing used and returns them all as one [`Error::Weights`].

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::Path;

use mmgcn_reference::{BatchNorm, HostTensor};

pub use crate::error::WeightProblem;
use crate::error::{Error, Result};

/// The storage type a tensor had in the file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum StoredDtype {
    F32,
    F16,
    BF16,
    F64,
}

impl fmt::Display for StoredDtype {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::F32 => "f32",
            Self::F16 => "f16",
            Self::BF16 => "bf16",
            Self::F64 => "f64",
        })
    }
}

/// One stored tensor: its values as f32 (exact unless it was stored in f64), and the f64
/// values of an f64 tensor.
#[derive(Clone, Debug)]
pub struct StoredTensor {
    pub dtype: StoredDtype,
    pub tensor: HostTensor,
    wide: Option<HostTensor<f64>>,
}

impl StoredTensor {
    /// The values exactly as stored, in f64.
    pub fn exact(&self) -> HostTensor<f64> {
        self.wide.clone().unwrap_or_else(|| self.tensor.cast())
    }
}

/// A parsed safetensors checkpoint.
#[derive(Clone, Debug)]
pub struct WeightFile {
    origin: String,
    tensors: BTreeMap<String, StoredTensor>,
    /// Names that carry no weight (`*.num_batches_tracked`), kept to say they were seen.
    counters: Vec<String>,
    metadata: BTreeMap<String, String>,
}

/// A name that is bookkeeping, not a weight: BatchNorm's step counter.
/// A tensor's little-endian bytes as f32 values (and, for f64, its exact values), or None
/// for a dtype a checkpoint may not hold.
fn decode(
    dtype: safetensors::Dtype,
    raw: &[u8],
) -> Option<(StoredDtype, Vec<f32>, Option<Vec<f64>>)> {
    use safetensors::Dtype as D;
    Some(match dtype {
        D::F32 => {
            let values = raw
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]));
            (StoredDtype::F32, values.collect(), None)
        }
        D::F16 => {
            let values = raw
                .chunks_exact(2)
                .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32());
            (StoredDtype::F16, values.collect(), None)
        }
        D::BF16 => {
            let values = raw
                .chunks_exact(2)
                .map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32());
            (StoredDtype::BF16, values.collect(), None)
        }
        D::F64 => {
            let values: Vec<f64> = raw
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().expect("8-byte chunk")))
                .collect();
            let narrow = values.iter().map(|&v| v as f32).collect();
            (StoredDtype::F64, narrow, Some(values))
        }
        _ => return None,
    })
}

fn is_counter(name: &str) -> bool {
    name.ends_with("num_batches_tracked")
}

impl WeightFile {
    /// Reads and parses `path`.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    /// Parses safetensors bytes; `origin` names them in errors.
    pub fn from_bytes(bytes: &[u8], origin: &str) -> Result<Self> {
        let invalid = |message: String| Error::Invalid {
            what: origin.to_string(),
            message,
        };
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| invalid(format!("not a readable safetensors file: {e}")))?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| invalid(format!("not a readable safetensors file: {e}")))?;
        let metadata = meta
            .metadata()
            .as_ref()
            .map(|m| m.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default();
        let mut tensors = BTreeMap::new();
        let mut counters = Vec::new();
        let mut unsupported = Vec::new();
        for (name, view) in st.iter() {
            if is_counter(name) {
                counters.push(name.to_string());
                continue;
            }
            let Some((dtype, data, wide)) = decode(view.dtype(), view.data()) else {
                unsupported.push(format!("`{name}` is {:?}", view.dtype()));
                continue;
            };
            let tensor = HostTensor::try_new(view.shape().to_vec(), data)
                .map_err(|m| invalid(format!("`{name}`: {m}")))?;
            if let Some(i) = tensor.data().iter().position(|v| !v.is_finite()) {
                return Err(invalid(format!(
                    "`{name}` holds a non-finite value ({}) at flat index {i}",
                    tensor.data()[i]
                )));
            }
            let wide = wide.map(|w| HostTensor::new(view.shape().to_vec(), w));
            tensors.insert(
                name.to_string(),
                StoredTensor {
                    dtype,
                    tensor,
                    wide,
                },
            );
        }
        if !unsupported.is_empty() {
            return Err(invalid(format!(
                "tensors of unsupported dtype (weights must be f32, f16, bf16 or f64): {}",
                unsupported.join(", ")
            )));
        }
        counters.sort();
        Ok(Self {
            origin: origin.to_string(),
            tensors,
            counters,
            metadata,
        })
    }

    /// Where the weights came from (a path), for messages.
    pub fn origin(&self) -> &str {
        &self.origin
    }

    pub fn get(&self, name: &str) -> Option<&StoredTensor> {
        self.tensors.get(name)
    }

    pub fn contains(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    /// Weight names, sorted.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    /// The `num_batches_tracked` names set aside.
    pub fn counters(&self) -> &[String] {
        &self.counters
    }

    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// Number of weight values (counters excluded).
    pub fn parameter_count(&self) -> usize {
        self.tensors.values().map(|t| t.tensor.numel()).sum()
    }

    /// How many tensors were stored in each dtype.
    pub fn dtype_counts(&self) -> BTreeMap<StoredDtype, usize> {
        let mut m = BTreeMap::new();
        for t in self.tensors.values() {
            *m.entry(t.dtype).or_insert(0) += 1;
        }
        m
    }
}

/// Reads a [`WeightFile`] for one model, collecting every problem.
pub struct WeightReader<'a> {
    file: &'a WeightFile,
    used: BTreeSet<String>,
    problems: Vec<WeightProblem>,
}

impl<'a> WeightReader<'a> {
    pub fn new(file: &'a WeightFile) -> Self {
        Self {
            file,
            used: BTreeSet::new(),
            problems: Vec::new(),
        }
    }

    pub fn file(&self) -> &'a WeightFile {
        self.file
    }

    pub fn contains(&self, name: &str) -> bool {
        self.file.contains(name)
    }

    /// The stored shape of `name`, to read widths from; a missing name is recorded.
    pub fn shape(&mut self, name: &str, expected: &str) -> Option<Vec<usize>> {
        match self.file.get(name) {
            Some(t) => Some(t.tensor.shape().to_vec()),
            None => {
                self.missing(name, expected);
                None
            }
        }
    }

    fn missing(&mut self, name: &str, expected: &str) {
        if !self
            .problems
            .iter()
            .any(|p| matches!(p, WeightProblem::Missing { name: n, .. } if n == name))
        {
            self.problems.push(WeightProblem::Missing {
                name: name.to_string(),
                expected: expected.to_string(),
            });
        }
    }

    /// The tensor `name`, which must have shape `expected`. A missing or misshapen tensor is
    /// recorded and a zero placeholder of the expected shape returned so that loading goes on
    /// and finds the other problems; [`finish`](Self::finish) then fails, so the placeholder is
    /// never run. The values are the stored ones exactly, in f64.
    pub fn tensor(&mut self, name: &str, expected: &[usize]) -> HostTensor<f64> {
        self.used.insert(name.to_string());
        match self.file.get(name) {
            Some(t) if t.tensor.shape() == expected => t.exact(),
            Some(t) => {
                self.problems.push(WeightProblem::Misshapen {
                    name: name.to_string(),
                    expected: expected.to_vec(),
                    found: t.tensor.shape().to_vec(),
                });
                HostTensor::zeros(expected.to_vec())
            }
            None => {
                self.missing(name, &format!("shape {expected:?}"));
                HostTensor::zeros(expected.to_vec())
            }
        }
    }

    /// The tensor `name` reshaped to `shape` (a conv weight (Cout, Cin, K, 1) read as
    /// (Cout, Cin, K), say); `stored` is the shape the file must hold.
    pub fn tensor_as(&mut self, name: &str, stored: &[usize], shape: &[usize]) -> HostTensor<f64> {
        let t = self.tensor(name, stored);
        t.reshape(shape)
            .expect("same element count by construction")
    }

    /// An eval-mode BatchNorm (`weight`, `bias`, `running_mean`, `running_var`, eps 1e-5) of
    /// `channels` channels under `prefix`.
    pub fn batch_norm(&mut self, prefix: &str, channels: usize) -> BatchNorm {
        let mut part = |p: &str| {
            self.tensor(&format!("{prefix}.{p}"), &[channels])
                .into_data()
        };
        let bn = BatchNorm {
            weight: part("weight"),
            bias: part("bias"),
            running_mean: part("running_mean"),
            running_var: part("running_var"),
            eps: 1e-5,
        };
        // The same check the folding applies, recorded here once with the tensor's name.
        if let Err(e) = crate::ops::normalization::batch_norm_affine(&bn) {
            self.invalid(&format!("{prefix}.running_var"), e.to_string());
        }
        bn
    }

    /// Records a problem with a value.
    pub fn invalid(&mut self, name: &str, message: impl Into<String>) {
        self.problems.push(WeightProblem::Invalid {
            name: name.to_string(),
            message: message.into(),
        });
    }

    /// Marks every name under `prefix.` as read: for a block that could not be built because
    /// a name it needs is missing (already recorded), so its other names are not also
    /// reported as unused.
    pub fn skip_prefix(&mut self, prefix: &str) {
        let dotted = format!("{prefix}.");
        for name in self.file.names().filter(|n| n.starts_with(&dotted)) {
            self.used.insert(name.to_string());
        }
    }

    /// Problems so far.
    pub fn problems(&self) -> &[WeightProblem] {
        &self.problems
    }

    /// Ok when every needed name was present with its shape and every stored name was used;
    /// otherwise all problems at once.
    pub fn finish(self) -> Result<()> {
        self.finish_within(|_| true)
    }

    /// As [`finish`](Self::finish), with unused names reported only where `scope` holds (for
    /// loading part of a checkpoint).
    pub fn finish_within(mut self, scope: impl Fn(&str) -> bool) -> Result<()> {
        for name in self.file.names() {
            if scope(name) && !self.used.contains(name) {
                let shape = self
                    .file
                    .get(name)
                    .map(|t| t.tensor.shape().to_vec())
                    .unwrap_or_default();
                self.problems.push(WeightProblem::Unused {
                    name: name.to_string(),
                    shape,
                });
            }
        }
        if self.problems.is_empty() {
            Ok(())
        } else {
            Err(Error::Weights {
                origin: self.file.origin.clone(),
                problems: self.problems,
            })
        }
    }
}

/// Writes `tensors` as float32 safetensors to `path`, with `metadata` in the header. The file
/// is written beside `path` and renamed into place, so a failure leaves no half-written file.
pub fn save_f32(
    path: impl AsRef<Path>,
    tensors: &[(&str, &HostTensor)],
    metadata: &BTreeMap<String, String>,
) -> Result<()> {
    let path = path.as_ref();
    let out = f32_bytes(tensors, metadata).map_err(|e| match e {
        Error::Invalid { what, message } => Error::Invalid {
            what: format!("{}: {what}", path.display()),
            message,
        },
        other => other,
    })?;
    crate::io::write_atomic(path, &out)
}

/// `tensors` as the bytes of a float32 safetensors file, with `metadata` in the header.
pub fn f32_bytes(
    tensors: &[(&str, &HostTensor)],
    metadata: &BTreeMap<String, String>,
) -> Result<Vec<u8>> {
    let mut views = Vec::with_capacity(tensors.len());
    for (name, t) in tensors {
        let data: &[u8] = bytemuck::cast_slice(t.data());
        let view =
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, t.shape().to_vec(), data)
                .map_err(|e| Error::Invalid {
                    what: format!("tensor `{name}`"),
                    message: e.to_string(),
                })?;
        views.push((*name, view));
    }
    let meta = (!metadata.is_empty()).then(|| metadata.clone().into_iter().collect());
    safetensors::serialize(views, meta).map_err(|e| Error::Invalid {
        what: "safetensors".into(),
        message: format!("could not serialise: {e}"),
    })
}
