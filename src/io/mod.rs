//! The file readers and writers: sequences (the authors' JSON, NumPy .npz, safetensors),
//! camera frames (PNG, JPEG), .npz writing, and the atomic write every output goes through.
//! Checkpoints are read by [`crate::weights`].

pub mod frames;
pub mod npz;
pub mod sequences;

use std::path::Path;

use crate::error::{Error, Result};

/// Writes `bytes` beside `path` and renames the file into place, so a failure leaves no
/// half-written file. Every file the crate and its CLI write goes through here.
pub fn write_atomic(path: impl AsRef<Path>, bytes: &[u8]) -> Result<()> {
    let path = path.as_ref();
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".partial");
    let tmp = std::path::PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io(e)
    })
}
