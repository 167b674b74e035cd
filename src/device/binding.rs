//! A dispatch's storage bindings, and the one precision they must share.

use super::pipeline::Kernel;
use super::precision::Precision;
use crate::error::{Error, Result};

/// One storage binding of a dispatch: a buffer, the bytes bound from its start, and the
/// precision of the tensor it holds (`None` for words that are no tensor's: the unused
/// binding, the poison fill, a kernel's fixed-f32 input).
#[derive(Clone, Copy, Debug)]
pub struct Binding<'a> {
    pub buffer: &'a wgpu::Buffer,
    /// Where the bound range starts (a multiple of the adapter's storage offset alignment).
    pub offset: u64,
    pub bytes: u64,
    pub precision: Option<Precision>,
}

impl<'a> Binding<'a> {
    /// A binding of raw words, whatever the precision the kernel runs in.
    pub fn raw(buffer: &'a wgpu::Buffer, bytes: u64) -> Self {
        Self {
            buffer,
            offset: 0,
            bytes,
            precision: None,
        }
    }
}

/// The one precision of the tensors among `storage`, `None` when none is a tensor; an error
/// naming the kernel when they differ (an op must not read an f32 tensor as f16).
pub(super) fn binding_precision(
    kernel: &Kernel,
    storage: &[Binding<'_>],
) -> Result<Option<Precision>> {
    let mut found: Option<Precision> = None;
    for p in storage.iter().filter_map(|b| b.precision) {
        match found {
            Some(q) if q != p => {
                return Err(Error::Invalid {
                    what: kernel.file(),
                    message: format!(
                        "expected every tensor bound in one precision; found {q} and {p} (an f32 \
                         input in an f16 context must be converted first: BackendImpl::to_storage)"
                    ),
                });
            }
            _ => found = Some(p),
        }
    }
    Ok(found)
}
