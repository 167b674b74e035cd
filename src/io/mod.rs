//! Every file format the crate reads or writes: checkpoints ([`safetensors`]), sequences (the
//! authors' JSON, NumPy .npy/.npz, safetensors), camera frames (PNG, JPEG), layout JSON,
//! golden fixtures' records, .npz writing, and the atomic write every output goes through.
//! (The tuning cache, read and written by the device layer, is
//! [`crate::device::tune_cache`].)

pub mod bvh;
pub mod frames;
pub mod golden;
pub mod layout_json;
pub mod npz;
pub mod safetensors;
pub mod sequences;

use std::path::Path;

use crate::error::{Error, Result};

/// Ok when [`write_atomic`] could write `path` now: it is not a folder, and a file can be made
/// beside it (the partial file is made and removed). Commands check their outputs with it
/// before the work, so that an unwritable `--output` is said at once, not after the run.
pub fn check_writable(path: impl AsRef<Path>) -> Result<()> {
    let path = path.as_ref();
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    if path.is_dir() {
        return Err(Error::Invalid {
            what: path.display().to_string(),
            message: "is a folder; expected a file to write".into(),
        });
    }
    let tmp = partial(path);
    std::fs::File::create(&tmp).map_err(io)?;
    std::fs::remove_file(&tmp).map_err(io)
}

/// Where [`write_atomic`] writes `path` before renaming it into place.
fn partial(path: &Path) -> std::path::PathBuf {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".partial");
    tmp.into()
}

/// Writes `bytes` beside `path` and renames the file into place, so a failure leaves no
/// half-written file. Every file the crate and its CLI write goes through here.
pub fn write_atomic(path: impl AsRef<Path>, bytes: &[u8]) -> Result<()> {
    let path = path.as_ref();
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let tmp = partial(path);
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io(e)
    })
}
