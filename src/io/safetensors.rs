//! Weights trained in PyTorch, read from safetensors under the authors' state-dict names.
//!
//! [`WeightFile`] reads a file's header and checks every tensor once (f32, f16, bf16 and f64
//! tensors; `num_batches_tracked` counters are recognised and set aside), then decodes a tensor
//! only when it is asked for: a file opened from disk holds its header and an open handle, not
//! its values, so loading a model holds one tensor at a time beside the executor's copies
//! rather than the whole checkpoint. Every value is kept exactly: f16 and bf16 widen to f32
//! exactly, and f64 tensors give their f64 values. A model's loader reads it through a
//! [`WeightReader`], in f64 (so the load-time folding of BatchNorm rounds nothing the
//! reference keeps), which records every problem it meets (a missing name, a wrong shape)
//! instead of stopping at the first, and at [`WeightReader::finish`] adds every name nothing
//! used and returns them all as one [`Error::Weights`].

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::fs::File;
use std::path::Path;
use std::sync::Arc;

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

/// One stored tensor, decoded: its values as f32 (exact unless it was stored in f64), and the
/// f64 values of an f64 tensor.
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

/// What the header says of one tensor: its dtype and shape, and where its bytes lie.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StoredInfo {
    pub dtype: StoredDtype,
    pub shape: Vec<usize>,
    /// Byte offset of the values from the start of the file, and their byte length.
    span: (u64, usize),
}

impl StoredInfo {
    /// Number of values.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// Where a file's tensor bytes are read from.
#[derive(Clone, Debug)]
enum Source {
    /// The whole file in memory (parsed from bytes).
    Bytes(Arc<Vec<u8>>),
    /// An open file on disk, read tensor by tensor.
    Disk(Arc<File>),
}

/// Bytes read from disk per step: a multiple of every element size, small enough that
/// decoding a tensor holds nothing beside its values.
const CHUNK: usize = 1 << 16;

impl Source {
    /// Calls `each` on the bytes of `span` in order, in pieces that each end on an element
    /// boundary (`CHUNK` bytes from disk, the whole span from memory).
    fn for_each_chunk(
        &self,
        (offset, len): (u64, usize),
        mut each: impl FnMut(&[u8]),
    ) -> std::io::Result<()> {
        match self {
            Self::Bytes(bytes) => {
                let start = offset as usize;
                each(&bytes[start..start + len]);
            }
            Self::Disk(file) => {
                let mut buf = vec![0u8; CHUNK.min(len)];
                let mut done = 0;
                while done < len {
                    let piece = &mut buf[..CHUNK.min(len - done)];
                    read_exact_at(file, piece, offset + done as u64)?;
                    each(piece);
                    done += piece.len();
                }
            }
        }
        Ok(())
    }
}

#[cfg(unix)]
fn read_exact_at(file: &File, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
    std::os::unix::fs::FileExt::read_exact_at(file, buf, offset)
}

#[cfg(windows)]
fn read_exact_at(file: &File, mut buf: &mut [u8], mut offset: u64) -> std::io::Result<()> {
    use std::os::windows::fs::FileExt;
    while !buf.is_empty() {
        match file.seek_read(buf, offset)? {
            0 => return Err(std::io::ErrorKind::UnexpectedEof.into()),
            n => {
                buf = &mut buf[n..];
                offset += n as u64;
            }
        }
    }
    Ok(())
}

#[cfg(not(any(unix, windows)))]
fn read_exact_at(file: &File, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
    use std::io::{Read, Seek, SeekFrom};
    let mut file = file;
    file.seek(SeekFrom::Start(offset))?;
    file.read_exact(buf)
}

/// A safetensors checkpoint: its header read and every tensor checked, values decoded on
/// request.
#[derive(Clone, Debug)]
pub struct WeightFile {
    origin: String,
    source: Source,
    tensors: BTreeMap<String, StoredInfo>,
    /// Names that carry no weight (`*.num_batches_tracked`), kept to say they were seen.
    counters: Vec<String>,
    metadata: BTreeMap<String, String>,
}

impl StoredDtype {
    fn of(dtype: safetensors::Dtype) -> Option<Self> {
        use safetensors::Dtype as D;
        Some(match dtype {
            D::F32 => Self::F32,
            D::F16 => Self::F16,
            D::BF16 => Self::BF16,
            D::F64 => Self::F64,
            _ => return None,
        })
    }

    /// Bytes per value.
    fn size(self) -> usize {
        match self {
            Self::F16 | Self::BF16 => 2,
            Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    /// Appends the exact values of little-endian `raw` (whole values) to `out`.
    fn decode_into(self, raw: &[u8], out: &mut Vec<f64>) {
        match self {
            Self::F32 => out.extend(
                raw.chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64),
            ),
            Self::F16 => out.extend(
                raw.chunks_exact(2)
                    .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f64()),
            ),
            Self::BF16 => out.extend(
                raw.chunks_exact(2)
                    .map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f64()),
            ),
            Self::F64 => out.extend(
                raw.chunks_exact(8)
                    .map(|b| f64::from_le_bytes(b.try_into().expect("8-byte chunk"))),
            ),
        }
    }
}

fn is_counter(name: &str) -> bool {
    name.ends_with("num_batches_tracked")
}

const HEADER_LEN: usize = 8;

impl WeightFile {
    /// Opens `path`, reads its header and checks every tensor's values, holding the file open
    /// (not its values) to decode tensors from when asked.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let io = |source| Error::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = File::open(path).map_err(io)?;
        let meta = file.metadata().map_err(io)?;
        let origin = path.display().to_string();
        if !meta.is_file() {
            // A pipe or process substitution (`<(...)`): no offsets to read from, so its bytes
            // are read whole (a directory's read fails here, naming it).
            let bytes = std::fs::read(path).map_err(io)?;
            return Self::from_bytes(&bytes, &origin);
        }
        let len = meta.len();
        let header = read_header(&file, len).map_err(|e| match e {
            HeaderError::Io(source) => io(source),
            HeaderError::Format(message) => invalid(&origin, message),
        })?;
        Self::parse(&header, len, Source::Disk(Arc::new(file)), &origin)
    }

    /// Parses safetensors bytes; `origin` names them in errors.
    pub fn from_bytes(bytes: &[u8], origin: &str) -> Result<Self> {
        let len = bytes.len() as u64;
        let header = header_of(bytes).map_err(|m| invalid(origin, m))?;
        Self::parse(header, len, Source::Bytes(Arc::new(bytes.to_vec())), origin)
    }

    /// The file from its header JSON (`header`), its length and where its bytes are.
    fn parse(header: &[u8], file_len: u64, source: Source, origin: &str) -> Result<Self> {
        let unreadable =
            |e: &dyn fmt::Display| invalid(origin, format!("not a readable safetensors file: {e}"));
        let text = std::str::from_utf8(header)
            .map_err(|e| unreadable(&safetensors::SafeTensorError::InvalidHeader(e)))?;
        let meta: safetensors::tensor::Metadata = serde_json::from_str(text).map_err(|e| {
            unreadable(&safetensors::SafeTensorError::InvalidHeaderDeserialization(
                e,
            ))
        })?;
        let data_start = (HEADER_LEN + header.len()) as u64;
        let data_len: usize = meta
            .tensors()
            .values()
            .map(|t| t.data_offsets.1)
            .max()
            .unwrap_or(0);
        if data_start + data_len as u64 != file_len {
            return Err(unreadable(
                &safetensors::SafeTensorError::MetadataIncompleteBuffer,
            ));
        }
        let metadata = meta
            .metadata()
            .as_ref()
            .map(|m| m.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default();
        let mut tensors = BTreeMap::new();
        let mut counters = Vec::new();
        let mut unsupported = Vec::new();
        for name in meta.offset_keys() {
            let info = meta.info(&name).expect("a listed name");
            if is_counter(&name) {
                counters.push(name);
                continue;
            }
            let Some(dtype) = StoredDtype::of(info.dtype) else {
                unsupported.push(format!("`{name}` is {:?}", info.dtype));
                continue;
            };
            let (begin, end) = info.data_offsets;
            let span = (data_start + begin as u64, end - begin);
            let shape = info.shape.clone();
            tensors.insert(name, StoredInfo { dtype, shape, span });
        }
        if !unsupported.is_empty() {
            return Err(invalid(
                origin,
                format!(
                    "tensors of unsupported dtype (weights must be f32, f16, bf16 or f64): {}",
                    unsupported.join(", ")
                ),
            ));
        }
        counters.sort();
        let file = Self {
            origin: origin.to_string(),
            source,
            tensors,
            counters,
            metadata,
        };
        file.check_values()?;
        Ok(file)
    }

    /// Every tensor's values finite, checked once in file order, a chunk at a time (nothing
    /// decoded is kept).
    fn check_values(&self) -> Result<()> {
        let mut order: Vec<(&String, &StoredInfo)> = self.tensors.iter().collect();
        order.sort_by_key(|(_, info)| info.span.0);
        let mut values = Vec::with_capacity(CHUNK / 2);
        for (name, info) in order {
            let mut seen = 0;
            let mut bad = None;
            self.read_values(name, |raw| {
                values.clear();
                info.dtype.decode_into(raw, &mut values);
                if bad.is_none()
                    && let Some(i) = values.iter().position(|v| !v.is_finite())
                {
                    bad = Some((seen + i, values[i]));
                }
                seen += values.len();
            })?;
            if let Some((i, v)) = bad {
                return Err(self.non_finite(name, i, v));
            }
        }
        Ok(())
    }

    /// Calls `each` on the bytes of `name`'s values, in order.
    fn read_values(&self, name: &str, each: impl FnMut(&[u8])) -> Result<()> {
        self.source
            .for_each_chunk(self.tensors[name].span, each)
            .map_err(|e| {
                invalid(
                    &self.origin,
                    format!("`{name}`: cannot read its values: {e}"),
                )
            })
    }

    fn non_finite(&self, name: &str, i: usize, v: f64) -> Error {
        invalid(
            &self.origin,
            format!("`{name}` holds a non-finite value ({v}) at flat index {i}"),
        )
    }

    /// The values of `name` as f32 (exact for every dtype but f64), a chunk at a time.
    fn decode_narrow(&self, name: &str) -> Result<HostTensor> {
        let info = &self.tensors[name];
        let mut values = Vec::with_capacity(info.span.1 / info.dtype.size());
        let mut chunk = Vec::with_capacity(CHUNK / 2);
        self.read_values(name, |raw| {
            chunk.clear();
            info.dtype.decode_into(raw, &mut chunk);
            values.extend(chunk.iter().map(|&v| v as f32));
        })?;
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(self.non_finite(name, i, values[i] as f64));
        }
        HostTensor::try_new(info.shape.clone(), values)
            .map_err(|m| invalid(&self.origin, format!("`{name}`: {m}")))
    }

    /// The exact values of `name`; a non-finite value (the file changed since it was opened)
    /// is an error naming the tensor.
    fn decode_wide(&self, name: &str) -> Result<HostTensor<f64>> {
        let info = &self.tensors[name];
        let mut values = Vec::with_capacity(info.span.1 / info.dtype.size());
        self.read_values(name, |raw| info.dtype.decode_into(raw, &mut values))?;
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(self.non_finite(name, i, values[i]));
        }
        HostTensor::try_new(info.shape.clone(), values)
            .map_err(|m| invalid(&self.origin, format!("`{name}`: {m}")))
    }

    /// Where the weights came from (a path), for messages.
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// The dtype and shape of `name`, without reading its values.
    pub fn info(&self, name: &str) -> Option<&StoredInfo> {
        self.tensors.get(name)
    }

    /// The tensor `name` decoded (None when the file holds no such name).
    pub fn get(&self, name: &str) -> Result<Option<StoredTensor>> {
        let Some(info) = self.tensors.get(name) else {
            return Ok(None);
        };
        let (tensor, wide) = match info.dtype {
            StoredDtype::F64 => {
                let exact = self.exact(name)?;
                (exact.cast(), Some(exact))
            }
            // Exact in f32: decoded a chunk at a time, with no whole f64 copy on the way.
            _ => (self.decode_narrow(name)?, None),
        };
        Ok(Some(StoredTensor {
            dtype: info.dtype,
            tensor,
            wide,
        }))
    }

    /// The tensor `name` as f32 values; an error naming it when the file holds no such name.
    pub fn tensor(&self, name: &str) -> Result<HostTensor> {
        self.get(name)?
            .map(|t| t.tensor)
            .ok_or_else(|| invalid(&self.origin, format!("holds no tensor named `{name}`")))
    }

    /// The exact values of `name`, in f64, read straight from the file (no f32 copy).
    pub fn exact(&self, name: &str) -> Result<HostTensor<f64>> {
        if !self.tensors.contains_key(name) {
            return Err(invalid(
                &self.origin,
                format!("holds no tensor named `{name}`"),
            ));
        }
        self.decode_wide(name)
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
        self.tensors.values().map(StoredInfo::numel).sum()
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

fn invalid(origin: &str, message: impl Into<String>) -> Error {
    Error::Invalid {
        what: origin.to_string(),
        message: message.into(),
    }
}

/// Why a header could not be read from disk.
enum HeaderError {
    Io(std::io::Error),
    Format(String),
}

/// The length field's checks, as the safetensors crate makes them, on a file of `file_len`
/// bytes whose first 8 bytes are `prefix`: the header's length.
fn header_len(
    prefix: Option<[u8; HEADER_LEN]>,
    file_len: u64,
) -> std::result::Result<usize, String> {
    use safetensors::SafeTensorError as E;
    let unreadable = |e: E| format!("not a readable safetensors file: {e}");
    let Some(prefix) = prefix else {
        return Err(unreadable(E::HeaderTooSmall));
    };
    let n = u64::from_le_bytes(prefix);
    // The crate's own bound on a header (100 MB).
    if n > 100_000_000 {
        return Err(unreadable(E::HeaderTooLarge));
    }
    if HEADER_LEN as u64 + n > file_len {
        return Err(unreadable(E::InvalidHeaderLength));
    }
    Ok(n as usize)
}

/// The header JSON of a file held in memory.
fn header_of(bytes: &[u8]) -> std::result::Result<&[u8], String> {
    let prefix = bytes
        .get(..HEADER_LEN)
        .map(|p| p.try_into().expect("8 bytes"));
    let n = header_len(prefix, bytes.len() as u64)?;
    Ok(&bytes[HEADER_LEN..HEADER_LEN + n])
}

/// The header JSON of a file on disk of `file_len` bytes.
fn read_header(file: &File, file_len: u64) -> std::result::Result<Vec<u8>, HeaderError> {
    let mut prefix = [0u8; HEADER_LEN];
    let prefix = if file_len >= HEADER_LEN as u64 {
        read_exact_at(file, &mut prefix, 0).map_err(HeaderError::Io)?;
        Some(prefix)
    } else {
        None
    };
    let n = header_len(prefix, file_len).map_err(HeaderError::Format)?;
    let mut header = vec![0u8; n];
    read_exact_at(file, &mut header, HEADER_LEN as u64).map_err(HeaderError::Io)?;
    Ok(header)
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
        match self.file.info(name) {
            Some(t) => Some(t.shape.clone()),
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
        match self.file.info(name) {
            Some(t) if t.shape == expected => match self.file.exact(name) {
                Ok(values) => values,
                Err(e) => {
                    self.invalid(name, e.to_string());
                    HostTensor::zeros(expected.to_vec())
                }
            },
            Some(t) => {
                self.problems.push(WeightProblem::Misshapen {
                    name: name.to_string(),
                    expected: expected.to_vec(),
                    found: t.shape.clone(),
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
                    .info(name)
                    .map(|t| t.shape.clone())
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
