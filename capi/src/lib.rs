//! The C ABI of mmgcn: a thin layer over [`mmgcn::session`], the same calls the Python
//! package makes. Opaque handles are made through out-pointers and freed by their `*_free`;
//! every call returns an [`MmgcnStatus`], with the message of the calling thread's last
//! failure from [`mmgcn_last_error`]; no panic crosses the boundary (it becomes
//! `MMGCN_STATUS_INTERNAL`). The header (`include/mmgcn.h`) is generated from this file by
//! cbindgen; a test fails when the committed one differs.

#![allow(clippy::missing_safety_doc)] // each function's contract is in its doc (the header's)

use std::cell::RefCell;
use std::ffi::{CStr, CString, c_char};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use mmgcn::backend::CpuKernels;
use mmgcn::device::{KernelChoice, Precision};
use mmgcn::error::LimitKind;
use mmgcn::io::safetensors::WeightFile;
use mmgcn::io::sequences::{Sequence, read_sequences};
use mmgcn::layout::Layout;
use mmgcn::metrics::segments;
use mmgcn::model::DEMO_WEIGHTS;
use mmgcn::segmenter::{self, Provisional, Windows};
use mmgcn::session::{Session, SessionOptions, SessionSegmenter};
use mmgcn::{Error, HostTensor};

/// What a call did. Every function that can fail returns one; on anything but
/// `MMGCN_STATUS_OK`, `mmgcn_last_error()` gives the message and no out-pointer was written.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MmgcnStatus {
    Ok = 0,
    /// A null pointer where one is required, a buffer of the wrong size, a string that is not
    /// UTF-8, an option's value not among those it takes, an index out of range.
    InvalidArgument = 1,
    /// Input the library refused: a missing or unreadable file, a truncated or foreign
    /// checkpoint, a tensor of the wrong shape for the model, a NaN or infinite value.
    BadInput = 2,
    /// No adapter, a device that could not be opened or was lost, a failed GPU submission.
    DeviceError = 3,
    /// Work over a device limit (a storage binding, a workgroup count).
    Limit = 4,
    /// A bug in the library (a panic caught at the boundary).
    Internal = 5,
}

/// Which error the last failed call met, one value per kind of the library's error (a limit
/// by which limit), for callers that branch on more than the [`MmgcnStatus`]: each kind
/// belongs to exactly one status ([`mmgcn_error_kind_status`]).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MmgcnErrorKind {
    /// The last call succeeded (or no call has failed on this thread).
    None = 0,
    /// An argument the caller passed (status `MMGCN_STATUS_INVALID_ARGUMENT`).
    Argument = 1,
    /// An op parameter out of range (`MMGCN_STATUS_INVALID_ARGUMENT`).
    Param = 2,
    /// A tensor of the wrong shape (`MMGCN_STATUS_BAD_INPUT`).
    Shape = 3,
    /// A file that could not be read or written (`MMGCN_STATUS_BAD_INPUT`).
    Io = 4,
    /// A checkpoint that does not hold the model's weights (`MMGCN_STATUS_BAD_INPUT`).
    Weights = 5,
    /// Any other input refused, with what was expected (`MMGCN_STATUS_BAD_INPUT`).
    Invalid = 6,
    /// No wgpu adapter at all (`MMGCN_STATUS_DEVICE_ERROR`).
    NoAdapter = 7,
    /// No adapter of the name asked for (`MMGCN_STATUS_DEVICE_ERROR`).
    AdapterNotFound = 8,
    /// The adapter would not open a device (`MMGCN_STATUS_DEVICE_ERROR`).
    RequestDevice = 9,
    /// The device failed or was lost (`MMGCN_STATUS_DEVICE_ERROR`).
    Gpu = 10,
    /// One tensor over a storage binding's limit (`MMGCN_STATUS_LIMIT`).
    LimitStorageBinding = 11,
    /// A buffer over the device's largest (`MMGCN_STATUS_LIMIT`).
    LimitBuffer = 12,
    /// A workgroup's size, memory or count (`MMGCN_STATUS_LIMIT`).
    LimitWorkgroup = 13,
    /// The fallback adapter's loop budget (`MMGCN_STATUS_LIMIT`).
    LimitLoopBudget = 14,
    /// A size the kernels take as a 32-bit integer (`MMGCN_STATUS_LIMIT`).
    LimitU32 = 15,
    /// The host's memory (`MMGCN_STATUS_LIMIT`).
    LimitHostMemory = 16,
    /// A bug in the library (`MMGCN_STATUS_INTERNAL`).
    Internal = 17,
}

impl MmgcnErrorKind {
    fn of(e: &Error) -> Self {
        match e {
            Error::NoAdapter { .. } => Self::NoAdapter,
            Error::AdapterNotFound { .. } => Self::AdapterNotFound,
            Error::RequestDevice { .. } => Self::RequestDevice,
            Error::Shape { .. } => Self::Shape,
            Error::Param { .. } => Self::Param,
            Error::Limit { kind, .. } => match kind {
                LimitKind::StorageBinding => Self::LimitStorageBinding,
                LimitKind::Buffer => Self::LimitBuffer,
                LimitKind::Workgroup => Self::LimitWorkgroup,
                LimitKind::LoopBudget => Self::LimitLoopBudget,
                LimitKind::U32 => Self::LimitU32,
                LimitKind::HostMemory => Self::LimitHostMemory,
            },
            Error::Gpu { .. } => Self::Gpu,
            Error::Io { .. } => Self::Io,
            Error::Weights { .. } => Self::Weights,
            Error::Invalid { .. } => Self::Invalid,
        }
    }

    fn status(self) -> MmgcnStatus {
        match self {
            Self::None => MmgcnStatus::Ok,
            Self::Argument | Self::Param => MmgcnStatus::InvalidArgument,
            Self::Shape | Self::Io | Self::Weights | Self::Invalid => MmgcnStatus::BadInput,
            Self::NoAdapter | Self::AdapterNotFound | Self::RequestDevice | Self::Gpu => {
                MmgcnStatus::DeviceError
            }
            Self::LimitStorageBinding
            | Self::LimitBuffer
            | Self::LimitWorkgroup
            | Self::LimitLoopBudget
            | Self::LimitU32
            | Self::LimitHostMemory => MmgcnStatus::Limit,
            Self::Internal => MmgcnStatus::Internal,
        }
    }
}

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
    static LAST_KIND: std::cell::Cell<MmgcnErrorKind> =
        const { std::cell::Cell::new(MmgcnErrorKind::None) };
}

/// A failure inside a call: its kind (which gives the status it returns) and its message.
struct Failure(MmgcnErrorKind, String);

type Outcome = std::result::Result<(), Failure>;

impl From<Error> for Failure {
    fn from(e: Error) -> Self {
        Failure(MmgcnErrorKind::of(&e), e.to_string())
    }
}

/// A library error about a value the caller passed (an option's name): invalid argument,
/// whatever its kind inside the library.
fn argument(e: Error) -> Failure {
    Failure(MmgcnErrorKind::Argument, e.to_string())
}

fn invalid(message: impl Into<String>) -> Failure {
    Failure(MmgcnErrorKind::Argument, message.into())
}

fn set_last_error(kind: MmgcnErrorKind, message: &str) {
    LAST_KIND.with(|k| k.set(kind));
    // A message with an interior NUL is cut there rather than lost.
    let bytes = message.split('\0').next().unwrap_or_default();
    let text = CString::new(bytes).unwrap_or_default();
    LAST_ERROR.with(|e| *e.borrow_mut() = text);
}

/// Runs `body`, turning its failure or panic into a status and the thread's last error.
fn call(body: impl FnOnce() -> Outcome) -> MmgcnStatus {
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(Ok(())) => MmgcnStatus::Ok,
        Ok(Err(Failure(kind, message))) => {
            set_last_error(kind, &message);
            kind.status()
        }
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a panic without a message".into());
            let message = format!("internal error (please report it): {what}");
            set_last_error(MmgcnErrorKind::Internal, &message);
            MmgcnStatus::Internal
        }
    }
}

/// `ptr` as a reference, or an invalid-argument failure naming `what`.
unsafe fn deref<'a, T>(ptr: *const T, what: &str) -> std::result::Result<&'a T, Failure> {
    unsafe { ptr.as_ref() }
        .ok_or_else(|| invalid(format!("{what}: expected a pointer; found NULL")))
}

unsafe fn deref_mut<'a, T>(ptr: *mut T, what: &str) -> std::result::Result<&'a mut T, Failure> {
    unsafe { ptr.as_mut() }
        .ok_or_else(|| invalid(format!("{what}: expected a pointer; found NULL")))
}

/// Writes `value` through the out-pointer `out`.
unsafe fn put<T>(out: *mut T, what: &str, value: T) -> Outcome {
    *unsafe { deref_mut(out, what) }? = value;
    Ok(())
}

/// A NUL-terminated UTF-8 string argument.
unsafe fn text<'a>(ptr: *const c_char, what: &str) -> std::result::Result<&'a str, Failure> {
    if ptr.is_null() {
        return Err(invalid(format!("{what}: expected a string; found NULL")));
    }
    unsafe { CStr::from_ptr(ptr) }
        .to_str()
        .map_err(|e| invalid(format!("{what}: expected UTF-8; {e}")))
}

/// A slice from a pointer and a length (a null pointer is allowed for length 0 only).
unsafe fn slice<'a, T>(
    ptr: *const T,
    len: usize,
    what: &str,
) -> std::result::Result<&'a [T], Failure> {
    if len == 0 {
        return Ok(&[]);
    }
    if ptr.is_null() {
        return Err(invalid(format!(
            "{what}: expected {len} values; found NULL"
        )));
    }
    Ok(unsafe { std::slice::from_raw_parts(ptr, len) })
}

unsafe fn slice_mut<'a, T>(
    ptr: *mut T,
    len: usize,
    what: &str,
) -> std::result::Result<&'a mut [T], Failure> {
    if len == 0 {
        return Ok(&mut []);
    }
    if ptr.is_null() {
        return Err(invalid(format!(
            "{what}: expected room for {len} values; found NULL"
        )));
    }
    Ok(unsafe { std::slice::from_raw_parts_mut(ptr, len) })
}

fn c_string(s: &str) -> CString {
    CString::new(s.replace('\0', " ")).unwrap_or_default()
}

/// A message for the calling thread's last failed call (empty when none has failed). It stays
/// valid until the next call on this thread fails; copy it to keep it.
#[unsafe(no_mangle)]
pub extern "C" fn mmgcn_last_error() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}

/// The kind of the error the last failed call on this thread met (`MMGCN_ERROR_KIND_NONE`
/// before any failure); a successful call leaves it as it was, like `mmgcn_last_error`.
#[unsafe(no_mangle)]
pub extern "C" fn mmgcn_last_error_kind() -> MmgcnErrorKind {
    LAST_KIND.with(|k| k.get())
}

/// The status a call returns for an error of `kind`.
#[unsafe(no_mangle)]
pub extern "C" fn mmgcn_error_kind_status(kind: MmgcnErrorKind) -> MmgcnStatus {
    kind.status()
}

/// The library's version, e.g. "0.1.0" (static storage).
#[unsafe(no_mangle)]
pub extern "C" fn mmgcn_version() -> *const c_char {
    static VERSION: &CStr =
        match CStr::from_bytes_with_nul(concat!(env!("CARGO_PKG_VERSION"), "\0").as_bytes()) {
            Ok(v) => v,
            Err(_) => c"unknown",
        };
    VERSION.as_ptr()
}

/// A status's name, e.g. "invalid argument" (static storage).
#[unsafe(no_mangle)]
pub extern "C" fn mmgcn_status_name(status: MmgcnStatus) -> *const c_char {
    match status {
        MmgcnStatus::Ok => c"ok",
        MmgcnStatus::InvalidArgument => c"invalid argument",
        MmgcnStatus::BadInput => c"bad input",
        MmgcnStatus::DeviceError => c"device error",
        MmgcnStatus::Limit => c"limit",
        MmgcnStatus::Internal => c"internal",
    }
    .as_ptr()
}

// ---------------------------------------------------------------------------------------
// Options

/// How to open a model: the device and its settings. Not synchronised: set it from one
/// thread, then share it read-only.
pub struct MmgcnOptions {
    inner: SessionOptions,
}

/// Makes options holding the defaults: device "auto", threads from the machine, kernels
/// "auto", precision "f32", the layout the checkpoint carries (else bimacs).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_options_new(out: *mut *mut MmgcnOptions) -> MmgcnStatus {
    call(|| unsafe {
        // Checked before the box is made: a refused out-pointer must not leak it.
        let out = deref_mut(out, "out")?;
        let options = MmgcnOptions {
            inner: SessionOptions::default(),
        };
        *out = Box::into_raw(Box::new(options));
        Ok(())
    })
}

/// Frees options made by `mmgcn_options_new` (NULL is ignored).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_options_free(options: *mut MmgcnOptions) {
    if !options.is_null() {
        drop(unsafe { Box::from_raw(options) });
    }
}

/// The executor: "auto" (the faster of a hardware GPU and the native CPU executor on the
/// loaded model, measured once and cached; without a GPU the CPU executor), "gpu", "fallback"
/// (the fallback adapter, a CPU one such as lavapipe), "cpu", "reference" (f64 loops), or part of an adapter's name.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_options_set_device(
    options: *mut MmgcnOptions,
    device: *const c_char,
) -> MmgcnStatus {
    call(|| unsafe {
        let o = deref_mut(options, "options")?;
        let device = text(device, "device")?;
        mmgcn::backend::Executor::parse(device, None).map_err(argument)?;
        o.inner.device = device.to_string();
        Ok(())
    })
}

/// The native CPU executor's threads, 1 to 1024; 0 is the default (RAYON_NUM_THREADS, else
/// every core). More is MMGCN_STATUS_INVALID_ARGUMENT, before any thread starts.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_options_set_threads(
    options: *mut MmgcnOptions,
    threads: usize,
) -> MmgcnStatus {
    call(|| unsafe {
        let o = deref_mut(options, "options")?;
        if threads > 0 {
            mmgcn::backend::Cpu::check_threads(threads, "the native CPU executor")
                .map_err(argument)?;
        }
        o.inner.threads = (threads > 0).then_some(threads);
        Ok(())
    })
}

/// A wgpu adapter's kernel family: "auto", "tiled" or "blocked".
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_options_set_kernels(
    options: *mut MmgcnOptions,
    kernels: *const c_char,
) -> MmgcnStatus {
    call(|| unsafe {
        let o = deref_mut(options, "options")?;
        o.inner.device_options.kernels =
            KernelChoice::parse(text(kernels, "kernels")?).map_err(argument)?;
        Ok(())
    })
}

/// The native CPU executor's kernels: "widest" (the widest this CPU has; the default, or
/// MMGCN_CPU_KERNELS; "native" is its old spelling), "avx512", "avx2" or "portable". A level the CPU lacks comes down to
/// the widest it has.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_options_set_cpu_kernels(
    options: *mut MmgcnOptions,
    level: *const c_char,
) -> MmgcnStatus {
    call(|| unsafe {
        let o = deref_mut(options, "options")?;
        o.inner.cpu_kernels = Some(CpuKernels::parse(text(level, "level")?).map_err(argument)?);
        Ok(())
    })
}

/// A wgpu adapter's storage precision: "f32" or "f16".
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_options_set_precision(
    options: *mut MmgcnOptions,
    precision: *const c_char,
) -> MmgcnStatus {
    call(|| unsafe {
        let o = deref_mut(options, "options")?;
        o.inner.device_options.precision =
            Precision::parse(text(precision, "precision")?).map_err(argument)?;
        Ok(())
    })
}

/// The layout of a checkpoint that carries none: a built-in name ("bimacs", "ikea", "humanoid") or a
/// layout JSON file. A checkpoint that carries another layout is refused at open.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_options_set_layout(
    options: *mut MmgcnOptions,
    layout: *const c_char,
) -> MmgcnStatus {
    call(|| unsafe {
        let o = deref_mut(options, "options")?;
        o.inner.layout = Some(Layout::parse(text(layout, "layout")?)?);
        Ok(())
    })
}

// ---------------------------------------------------------------------------------------
// Models

/// A checkpoint loaded on an executor. Every function taking a `const MmgcnModel *` may be
/// called from several threads at once on one model (forwards on a GPU queue up in turn).
pub struct MmgcnModel {
    session: Session,
    kind: CString,
    device: CString,
    precision: CString,
    layout_json: CString,
    class_names: Vec<CString>,
    node_names: Vec<CString>,
}

impl MmgcnModel {
    fn new(session: Session) -> Self {
        let layout = session.layout();
        Self {
            kind: c_string(&session.kind().to_string()),
            device: c_string(session.device()),
            precision: c_string(&session.precision().to_string()),
            layout_json: c_string(&layout.to_json()),
            class_names: layout.classes().iter().map(|s| c_string(s)).collect(),
            node_names: layout.nodes().iter().map(|s| c_string(s)).collect(),
            session,
        }
    }
}

/// Opens `file` (read only once `out` is known to be writable: a NULL out-pointer is
/// refused before any file is read) and writes the model to `*out`.
unsafe fn open_into(
    file: impl FnOnce() -> mmgcn::Result<WeightFile>,
    options: *const MmgcnOptions,
    out: *mut *mut MmgcnModel,
) -> Outcome {
    unsafe { deref_mut(out, "out") }?;
    let file = file()?;
    let defaults = SessionOptions::default();
    let options = match unsafe { options.as_ref() } {
        Some(o) => &o.inner,
        None => &defaults,
    };
    let model = MmgcnModel::new(Session::open(&file, options)?);
    unsafe { put(out, "out", Box::into_raw(Box::new(model))) }
}

/// Opens the safetensors checkpoint at `path` (the authors' names) with `options` (NULL:
/// the defaults) and writes the model to `*out`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_open(
    path: *const c_char,
    options: *const MmgcnOptions,
    out: *mut *mut MmgcnModel,
) -> MmgcnStatus {
    call(|| unsafe {
        let path = text(path, "path")?;
        open_into(|| WeightFile::open(Path::new(path)), options, out)
    })
}

/// [`mmgcn_model_open`] on a checkpoint's `len` bytes (copied; the caller keeps its buffer).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_open_bytes(
    bytes: *const u8,
    len: usize,
    options: *const MmgcnOptions,
    out: *mut *mut MmgcnModel,
) -> MmgcnStatus {
    call(|| unsafe {
        // NULL is an argument error whatever the length, as every other NULL is.
        if bytes.is_null() {
            return Err(invalid(format!(
                "bytes: expected a checkpoint's {len} bytes; found NULL"
            )));
        }
        let bytes = slice(bytes, len, "bytes")?;
        open_into(
            || WeightFile::from_bytes(bytes, "checkpoint bytes"),
            options,
            out,
        )
    })
}

/// The built-in demo checkpoint (a TFGCN at widths / 8 trained on generated bimacs scenes):
/// its bytes (static storage) for `mmgcn_model_open_bytes`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_demo_weights(bytes: *mut *const u8, len: *mut usize) -> MmgcnStatus {
    call(|| unsafe {
        deref_mut(len, "len")?;
        put(bytes, "bytes", DEMO_WEIGHTS.as_ptr())?;
        put(len, "len", DEMO_WEIGHTS.len())
    })
}

/// Frees a model (NULL is ignored). Segmenters made from it keep working: they hold their
/// own handles to its weights.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_free(model: *mut MmgcnModel) {
    if !model.is_null() {
        let _ = catch_unwind(AssertUnwindSafe(|| drop(unsafe { Box::from_raw(model) })));
    }
}

/// Writes a string owned by the model to `*out` (valid until the model is freed).
unsafe fn model_text(
    model: *const MmgcnModel,
    out: *mut *const c_char,
    pick: impl FnOnce(&MmgcnModel) -> std::result::Result<&CString, Failure>,
) -> MmgcnStatus {
    call(|| unsafe {
        let m = deref(model, "model")?;
        deref_mut(out, "out")?;
        put(out, "out", pick(m)?.as_ptr())
    })
}

/// Name `index` of `names`, or an invalid-argument failure naming the count.
fn nth<'a>(
    names: &'a [CString],
    index: usize,
    what: &str,
) -> std::result::Result<&'a CString, Failure> {
    names.get(index).ok_or_else(|| {
        invalid(format!(
            "index: expected a {what} below {}; found {index}",
            names.len()
        ))
    })
}

unsafe fn model_count(
    model: *const MmgcnModel,
    out: *mut usize,
    pick: impl FnOnce(&Session) -> usize,
) -> MmgcnStatus {
    call(|| unsafe {
        let m = deref(model, "model")?;
        put(out, "out", pick(&m.session))
    })
}

/// The model's kind: "PGCN", "TFGCN" or "MMGCN".
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_kind(
    model: *const MmgcnModel,
    out: *mut *const c_char,
) -> MmgcnStatus {
    unsafe { model_text(model, out, |m| Ok(&m.kind)) }
}

/// What was opened and why, e.g. "the native CPU executor, 2 threads (the `cpu` device)".
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_device(
    model: *const MmgcnModel,
    out: *mut *const c_char,
) -> MmgcnStatus {
    unsafe { model_text(model, out, |m| Ok(&m.device)) }
}

/// The executor's storage precision: "f32" or "f16" (the reference executor, which
/// computes in f64, says "f32": its outputs are compared as f32's are).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_precision(
    model: *const MmgcnModel,
    out: *mut *const c_char,
) -> MmgcnStatus {
    unsafe { model_text(model, out, |m| Ok(&m.precision)) }
}

/// The model's layout as JSON (nodes, links, coordinates, confidence, classes; the schema of
/// docs/layouts.md).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_layout(
    model: *const MmgcnModel,
    out: *mut *const c_char,
) -> MmgcnStatus {
    unsafe { model_text(model, out, |m| Ok(&m.layout_json)) }
}

/// The name of class `index` (below `mmgcn_model_classes`).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_class_name(
    model: *const MmgcnModel,
    index: usize,
    out: *mut *const c_char,
) -> MmgcnStatus {
    unsafe { model_text(model, out, |m| nth(&m.class_names, index, "class")) }
}

/// The name of graph node `index` (below `mmgcn_model_nodes`).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_node_name(
    model: *const MmgcnModel,
    index: usize,
    out: *mut *const c_char,
) -> MmgcnStatus {
    unsafe { model_text(model, out, |m| nth(&m.node_names, index, "node")) }
}

/// Classes the model scores.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_classes(
    model: *const MmgcnModel,
    out: *mut usize,
) -> MmgcnStatus {
    unsafe { model_count(model, out, Session::classes) }
}

/// Graph nodes (V) of its input.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_nodes(
    model: *const MmgcnModel,
    out: *mut usize,
) -> MmgcnStatus {
    unsafe { model_count(model, out, Session::nodes) }
}

/// Channels per node (C) of its input: the coordinates, and a confidence if the layout has one.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_channels(
    model: *const MmgcnModel,
    out: *mut usize,
) -> MmgcnStatus {
    unsafe { model_count(model, out, Session::channels) }
}

/// Whether its forward takes camera frames as well as motion (MMGCN).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_takes_images(
    model: *const MmgcnModel,
    out: *mut bool,
) -> MmgcnStatus {
    call(|| unsafe {
        let m = deref(model, "model")?;
        put(out, "out", m.session.takes_images())
    })
}

// ---------------------------------------------------------------------------------------
// Tensors in and out

/// A caller-owned float32 tensor, C-contiguous (row-major): `len` values at `data`, of
/// shape `shape[0] x .. x shape[rank - 1]`. `len` must equal the shape's product.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct MmgcnTensor {
    pub data: *const f32,
    pub len: usize,
    pub shape: *const usize,
    pub rank: usize,
}

/// The tensor `t` describes, copied into a host tensor (the host side of an upload).
unsafe fn host(t: *const MmgcnTensor, what: &str) -> std::result::Result<HostTensor, Failure> {
    let t = unsafe { deref(t, what) }?;
    let shape = unsafe { slice(t.shape, t.rank, &format!("{what}.shape")) }?.to_vec();
    let count = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| invalid(format!("{what}: the shape {shape:?} overflows")))?;
    if count != t.len {
        return Err(invalid(format!(
            "{what}: expected len {count} (the product of shape {shape:?}); found {}",
            t.len
        )));
    }
    let data = unsafe { slice(t.data, t.len, &format!("{what}.data")) }?.to_vec();
    Ok(HostTensor::new(shape, data))
}

unsafe fn optional_host(
    t: *const MmgcnTensor,
    what: &str,
) -> std::result::Result<Option<HostTensor>, Failure> {
    if t.is_null() {
        Ok(None)
    } else {
        unsafe { host(t, what) }.map(Some)
    }
}

/// Copies `values` into the caller's buffer of `len` floats, which must be exactly that size.
unsafe fn write_out<T: Copy>(values: &[T], out: *mut T, len: usize, what: &str) -> Outcome {
    if len != values.len() {
        return Err(invalid(format!(
            "{what}: expected a buffer of {} values; found {len}",
            values.len()
        )));
    }
    unsafe { slice_mut(out, len, what) }?.copy_from_slice(values);
    Ok(())
}

/// N x classes x T for motion of `shape` (N, C, T, V, M): the shape checks a forward makes
/// first (rank 5, the layout's channels and nodes, M = 1, N and T at least 1), so that no
/// length is given for a shape the forward then refuses.
fn logits_len(m: &MmgcnModel, shape: &[usize]) -> std::result::Result<usize, Failure> {
    if shape.len() != 5 {
        return Err(invalid(format!(
            "motion shape: expected (N, C, T, V, M), rank 5; found {shape:?}"
        )));
    }
    let [n, _, t, _] = mmgcn::model::check_motion_shape(shape, m.session.layout())?;
    n.checked_mul(t)
        .and_then(|x| x.checked_mul(m.session.classes()))
        .ok_or_else(|| invalid(format!("motion shape {shape:?}: N x T x classes overflows")))
}

/// The length of the logits (N x classes x T) a forward of motion of `motion_shape` (rank
/// `rank`, (N, C, T, V, M)) writes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_logits_len(
    model: *const MmgcnModel,
    motion_shape: *const usize,
    rank: usize,
    out: *mut usize,
) -> MmgcnStatus {
    call(|| unsafe {
        let m = deref(model, "model")?;
        let shape = slice(motion_shape, rank, "motion_shape")?;
        put(out, "out", logits_len(m, shape)?)
    })
}

/// One forward: motion (N, C, T, V, M = 1) and, for MMGCN, images (N, 3, Ti, H, W) (NULL
/// otherwise) -> logits (N, classes, T) into `logits`, which must hold exactly
/// `mmgcn_model_logits_len` floats. Values are checked (shape, node count, finiteness) before
/// anything runs.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_forward(
    model: *const MmgcnModel,
    motion: *const MmgcnTensor,
    images: *const MmgcnTensor,
    logits: *mut f32,
    logits_len: usize,
) -> MmgcnStatus {
    call(|| unsafe {
        let m = deref(model, "model")?;
        let motion = host(motion, "motion")?;
        let images = optional_host(images, "images")?;
        check_logits_len(m, motion.shape(), logits_len)?;
        let out = m.session.forward(&motion, images.as_ref())?;
        write_out(out.data(), logits, logits_len, "logits")
    })
}

/// Refuses a wrong-sized logits buffer before any work, naming the size needed.
fn check_logits_len(m: &MmgcnModel, motion_shape: &[usize], len: usize) -> Outcome {
    let need = logits_len(m, motion_shape)?;
    if need != len {
        return Err(invalid(format!(
            "logits: expected a buffer of {need} values (N x classes x T for motion of shape \
             {motion_shape:?}); found {len}"
        )));
    }
    Ok(())
}

/// Segments one sequence: motion (1, C, T, V, 1), for MMGCN images (1, 3, Ti, H, W) at 1 fps
/// (NULL otherwise), run as windows of `window` frames every `hop` frames, `batch` windows
/// per forward (`window` 0: the whole sequence in one forward). Writes each frame's label
/// (T values) to `labels` and, when `logits` is not NULL, the mean logits (classes x T) to
/// `logits`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_model_segment(
    model: *const MmgcnModel,
    motion: *const MmgcnTensor,
    images: *const MmgcnTensor,
    window: usize,
    hop: usize,
    batch: usize,
    labels: *mut i64,
    labels_len: usize,
    logits: *mut f32,
    logits_len: usize,
) -> MmgcnStatus {
    call(|| unsafe {
        let m = deref(model, "model")?;
        let motion = host(motion, "motion")?;
        let images = optional_host(images, "images")?;
        let windows = (window > 0)
            .then(|| Windows::new(window, hop))
            .transpose()?;
        if let Some(&t) = motion.shape().get(2)
            && t != labels_len
        {
            return Err(invalid(format!(
                "labels: expected a buffer of {t} values (one per frame); found {labels_len}"
            )));
        }
        if !logits.is_null() {
            check_logits_len(m, motion.shape(), logits_len)?;
        }
        let (out, frame_labels) = m
            .session
            .segment(&motion, images.as_ref(), windows, batch)?;
        write_out(&frame_labels, labels, labels_len, "labels")?;
        if !logits.is_null() {
            write_out(out.data(), logits, logits_len, "logits")?;
        }
        Ok(())
    })
}

/// A run of equal labels, frames `start .. end` (end exclusive).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MmgcnSegment {
    pub start: usize,
    pub end: usize,
    pub label: i64,
}

/// The runs of equal labels in `labels` (`len` values). Writes their number to `*count`, and
/// the runs to `segments` when it is not NULL, which must then hold at least `*count` (call
/// once with NULL to learn it).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_label_segments(
    labels: *const i64,
    len: usize,
    out: *mut MmgcnSegment,
    capacity: usize,
    count: *mut usize,
) -> MmgcnStatus {
    call(|| unsafe {
        deref_mut(count, "count")?;
        let runs = segments(slice(labels, len, "labels")?, &[]);
        put(count, "count", runs.len())?;
        if out.is_null() {
            return Ok(());
        }
        if capacity < runs.len() {
            return Err(invalid(format!(
                "segments: expected room for {} segments; found {capacity}",
                runs.len()
            )));
        }
        let dst = slice_mut(out, runs.len(), "segments")?;
        for (d, s) in dst.iter_mut().zip(&runs) {
            *d = MmgcnSegment {
                start: s.start,
                end: s.end,
                label: s.label,
            };
        }
        Ok(())
    })
}

// ---------------------------------------------------------------------------------------
// Sequence files

/// The sequences of a file (.json, .npz, .npy, .safetensors; what `mmgcn scenes` writes),
/// read in a model's layout. Read-only once made: it may be shared between threads.
pub struct MmgcnSequences {
    sequences: Vec<Sequence>,
    names: Vec<CString>,
}

/// Reads every sequence of the file at `path` in `model`'s layout: the authors' JSON, .npz,
/// .npy, .safetensors, or a .bvh recording (resampled to the layout's `motion_capture.fps`,
/// else kept at its own rate).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_sequences_read(
    path: *const c_char,
    model: *const MmgcnModel,
    out: *mut *mut MmgcnSequences,
) -> MmgcnStatus {
    call(|| unsafe {
        let path = text(path, "path")?;
        let m = deref(model, "model")?;
        deref_mut(out, "out")?;
        let sequences = read_sequences(Path::new(path), m.session.layout(), None, None)?;
        let names = sequences.iter().map(|s| c_string(&s.name)).collect();
        put(
            out,
            "out",
            Box::into_raw(Box::new(MmgcnSequences { sequences, names })),
        )
    })
}

/// Frees sequences (NULL is ignored); views into them end.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_sequences_free(sequences: *mut MmgcnSequences) {
    if !sequences.is_null() {
        drop(unsafe { Box::from_raw(sequences) });
    }
}

/// How many sequences the file held.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_sequences_count(
    sequences: *const MmgcnSequences,
    out: *mut usize,
) -> MmgcnStatus {
    call(|| unsafe { put(out, "out", deref(sequences, "sequences")?.sequences.len()) })
}

unsafe fn sequence<'a>(
    sequences: *const MmgcnSequences,
    index: usize,
) -> std::result::Result<(&'a MmgcnSequences, &'a Sequence), Failure> {
    let s = unsafe { deref(sequences, "sequences") }?;
    let one = s.sequences.get(index).ok_or_else(|| {
        invalid(format!(
            "index: expected a sequence below {}; found {index}",
            s.sequences.len()
        ))
    })?;
    Ok((s, one))
}

fn view(t: &HostTensor) -> MmgcnTensor {
    MmgcnTensor {
        data: t.data().as_ptr(),
        len: t.data().len(),
        shape: t.shape().as_ptr(),
        rank: t.shape().len(),
    }
}

/// Sequence `index`'s motion (1, C, T, V, 1), as a view into `sequences`; its name (where it
/// came from) to `*name` when `name` is not NULL.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_sequences_motion(
    sequences: *const MmgcnSequences,
    index: usize,
    motion: *mut MmgcnTensor,
    name: *mut *const c_char,
) -> MmgcnStatus {
    call(|| unsafe {
        let (all, one) = sequence(sequences, index)?;
        put(motion, "motion", view(&one.motion))?;
        if !name.is_null() {
            put(name, "name", all.names[index].as_ptr())?;
        }
        Ok(())
    })
}

/// Sequence `index`'s camera frames (1, 3, Ti, H, W) when the file holds them: `*has` says
/// whether it did, and `*images` is written only then.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_sequences_images(
    sequences: *const MmgcnSequences,
    index: usize,
    has: *mut bool,
    images: *mut MmgcnTensor,
) -> MmgcnStatus {
    call(|| unsafe {
        let (_, one) = sequence(sequences, index)?;
        deref_mut(images, "images")?;
        put(has, "has", one.image.is_some())?;
        if let Some(i) = &one.image {
            put(images, "images", view(i))?;
        }
        Ok(())
    })
}

/// Sequence `index`'s per-frame ground truth (-1: unlabelled), as a view into `sequences`:
/// `*len` is 0 and `*labels` NULL when the file has none.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_sequences_labels(
    sequences: *const MmgcnSequences,
    index: usize,
    labels: *mut *const i64,
    len: *mut usize,
) -> MmgcnStatus {
    call(|| unsafe {
        let (_, one) = sequence(sequences, index)?;
        deref_mut(labels, "labels")?;
        let got = one.labels.as_deref().unwrap_or_default();
        put(len, "len", got.len())?;
        put(labels, "labels", ptr_or_null(got))
    })
}

// ---------------------------------------------------------------------------------------
// Streaming

/// Provisional labels for frames not yet final: given once `lag` newer frames have arrived
/// (below the window); `every_push` runs a window ending at the newest frame on each push
/// (else only the regular windows give them).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct MmgcnProvisional {
    pub lag: usize,
    pub every_push: bool,
}

/// Labels of frames `start .. start + len`: `labels` (len values) and their mean logits
/// `scores` (len x classes, frame-major). Views into the segmenter, valid until its next
/// push, finish or free.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct MmgcnLabels {
    pub start: usize,
    pub len: usize,
    pub classes: usize,
    pub labels: *const i64,
    pub scores: *const f32,
}

/// Frames pushed as they arrive; labels returned as they become final. One thread at a time
/// may use a segmenter; it may move between threads.
pub struct MmgcnSegmenter {
    inner: SessionSegmenter,
    finalized: segmenter::Labels,
    provisional: segmenter::Labels,
}

impl MmgcnSegmenter {
    fn labels(&self, which: &segmenter::Labels) -> MmgcnLabels {
        MmgcnLabels {
            start: which.start,
            len: which.labels.len(),
            classes: self.inner.classes(),
            labels: ptr_or_null(&which.labels),
            scores: ptr_or_null(&which.scores),
        }
    }
}

/// The start of `values`, or NULL when there are none (a C reader should see no pointer
/// into an empty vector's dangling address).
fn ptr_or_null<T>(values: &[T]) -> *const T {
    if values.is_empty() {
        std::ptr::null()
    } else {
        values.as_ptr()
    }
}

/// A streaming segmenter over `model` (windows of `window` frames every `hop`), giving
/// provisional labels too when `provisional` is not NULL.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_segmenter_new(
    model: *const MmgcnModel,
    window: usize,
    hop: usize,
    provisional: *const MmgcnProvisional,
    out: *mut *mut MmgcnSegmenter,
) -> MmgcnStatus {
    call(|| unsafe {
        let m = deref(model, "model")?;
        deref_mut(out, "out")?;
        let p = provisional.as_ref().map(|p| Provisional {
            lag: p.lag,
            every_push: p.every_push,
        });
        let inner = m.session.segmenter(Windows::new(window, hop)?, p)?;
        let seg = MmgcnSegmenter {
            inner,
            finalized: Default::default(),
            provisional: Default::default(),
        };
        put(out, "out", Box::into_raw(Box::new(seg)))
    })
}

/// Frees a segmenter (NULL is ignored); its label views end.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_segmenter_free(segmenter: *mut MmgcnSegmenter) {
    if !segmenter.is_null() {
        let _ = catch_unwind(AssertUnwindSafe(|| {
            drop(unsafe { Box::from_raw(segmenter) })
        }));
    }
}

/// Frames from a frame's arrival to its final label (the window).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_segmenter_latency_frames(
    segmenter: *const MmgcnSegmenter,
    out: *mut usize,
) -> MmgcnStatus {
    call(|| unsafe {
        put(
            out,
            "out",
            deref(segmenter, "segmenter")?.inner.latency_frames(),
        )
    })
}

/// Pushes `frames` (F, C, V) and, for MMGCN, the 1 fps images that arrived with them
/// (I, 3, H, W; image i of the stream is frame 15 + 30 i), NULL otherwise. Writes the labels
/// that became final to `*finalized` and, when provisional labels are on and `provisional`
/// is not NULL, the provisional ones to `*provisional`. A bad frame or image is an error
/// naming its index, and nothing of that push is kept. A push after
/// `mmgcn_segmenter_finish` starts a new stream: its first frame is frame 0 again.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_segmenter_push(
    segmenter: *mut MmgcnSegmenter,
    frames: *const MmgcnTensor,
    images: *const MmgcnTensor,
    finalized: *mut MmgcnLabels,
    provisional: *mut MmgcnLabels,
) -> MmgcnStatus {
    call(|| unsafe {
        let s = deref_mut(segmenter, "segmenter")?;
        deref_mut(finalized, "finalized")?;
        let frames = host(frames, "frames")?;
        let images = optional_host(images, "images")?;
        let pushed = s.inner.push(&frames, images.as_ref())?;
        s.finalized = pushed.finalized;
        s.provisional = pushed.provisional;
        put(finalized, "finalized", s.labels(&s.finalized))?;
        if !provisional.is_null() {
            put(provisional, "provisional", s.labels(&s.provisional))?;
        }
        Ok(())
    })
}

/// Ends the stream: the labels of every frame not yet returned, to `*out`. The segmenter is
/// then as new: the next push starts another stream at frame 0 (so one segmenter serves
/// stream after stream).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mmgcn_segmenter_finish(
    segmenter: *mut MmgcnSegmenter,
    out: *mut MmgcnLabels,
) -> MmgcnStatus {
    call(|| unsafe {
        let s = deref_mut(segmenter, "segmenter")?;
        deref_mut(out, "out")?;
        s.finalized = s.inner.finish()?;
        s.provisional = Default::default();
        put(out, "out", s.labels(&s.finalized))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_becomes_an_internal_status_with_its_message() {
        let status = call(|| panic!("boom at the boundary"));
        assert_eq!(status, MmgcnStatus::Internal);
        let msg = unsafe { CStr::from_ptr(mmgcn_last_error()) }
            .to_str()
            .unwrap();
        assert!(msg.contains("boom at the boundary"), "{msg}");
        // The next failure replaces it; success leaves it.
        assert_eq!(call(|| Ok(())), MmgcnStatus::Ok);
        assert_eq!(
            call(|| Err(invalid("second"))),
            MmgcnStatus::InvalidArgument
        );
        let msg = unsafe { CStr::from_ptr(mmgcn_last_error()) }
            .to_str()
            .unwrap();
        assert_eq!(msg, "second");
    }

    #[test]
    fn a_message_with_a_nul_is_cut_there() {
        set_last_error(MmgcnErrorKind::Invalid, "before\0after");
        let msg = unsafe { CStr::from_ptr(mmgcn_last_error()) }
            .to_str()
            .unwrap();
        assert_eq!(msg, "before");
    }
}
