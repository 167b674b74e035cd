//! Writing NumPy `.npz` archives (uncompressed `.npy` entries), the authors' window format:
//! `data` (N, T, V, C) float32, `label` (N, T) int64 and, with camera frames, `path` (N, T)
//! fixed-width unicode strings.

use std::io::{Cursor, Write};
use std::path::Path;

use crate::error::{Error, Result};
use crate::io::write_atomic;

/// One array of an archive: little-endian values of `dtype` ("<f4", "<i8", ...) in C order.
pub struct NpyArray<'a> {
    pub name: &'a str,
    pub dtype: String,
    pub shape: Vec<usize>,
    pub bytes: Vec<u8>,
}

impl<'a> NpyArray<'a> {
    pub fn f32(name: &'a str, shape: Vec<usize>, values: &[f32]) -> Self {
        Self {
            name,
            dtype: "<f4".into(),
            shape,
            bytes: values.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }

    pub fn i64(name: &'a str, shape: Vec<usize>, values: &[i64]) -> Self {
        Self {
            name,
            dtype: "<i8".into(),
            shape,
            bytes: values.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }

    /// Fixed-width unicode strings (`<U{n}`, UTF-32LE, zero padded to the longest), which
    /// NumPy loads without pickling.
    pub fn strings(name: &'a str, shape: Vec<usize>, values: &[String]) -> Self {
        let width = values
            .iter()
            .map(|v| v.chars().count())
            .max()
            .unwrap_or(0)
            .max(1);
        let mut bytes = Vec::with_capacity(4 * width * values.len());
        for v in values {
            let n = v.chars().count();
            bytes.extend(v.chars().flat_map(|c| (c as u32).to_le_bytes()));
            bytes.extend(std::iter::repeat_n(0u8, 4 * (width - n)));
        }
        Self {
            name,
            dtype: format!("<U{width}"),
            shape,
            bytes,
        }
    }

    /// Bytes per element of the dtype.
    fn item_size(&self) -> usize {
        match self.dtype.strip_prefix("<U") {
            Some(n) => 4 * n.parse::<usize>().unwrap_or(0),
            None if self.dtype.ends_with('8') => 8,
            None => 4,
        }
    }

    /// The `.npy` file: magic, version 1.0, a header padded to 64 bytes, then the data.
    pub fn to_npy(&self) -> Vec<u8> {
        let dims: Vec<String> = self.shape.iter().map(|d| d.to_string()).collect();
        let shape = match dims.len() {
            1 => format!("({},)", dims[0]),
            _ => format!("({})", dims.join(", ")),
        };
        let mut header = format!(
            "{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}",
            self.dtype
        );
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(&self.bytes);
        out
    }
}

/// Writes `arrays` to `path` as an `.npz` archive, atomically.
pub fn write_npz(path: impl AsRef<Path>, arrays: &[NpyArray]) -> Result<()> {
    let path = path.as_ref();
    let fail = |e: String| Error::Invalid {
        what: path.display().to_string(),
        message: format!("could not write the npz archive: {e}"),
    };
    let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let opts = zip::write::FileOptions::default()
        .compression_method(zip::CompressionMethod::Stored)
        .large_file(true);
    for a in arrays {
        let expected = a.shape.iter().product::<usize>() * a.item_size();
        if a.bytes.len() != expected {
            return Err(fail(format!(
                "array `{}` has {} bytes for shape {:?} of {}",
                a.name,
                a.bytes.len(),
                a.shape,
                a.dtype
            )));
        }
        zip.start_file(format!("{}.npy", a.name), opts)
            .map_err(|e| fail(e.to_string()))?;
        zip.write_all(&a.to_npy())
            .map_err(|e| fail(e.to_string()))?;
    }
    let bytes = zip.finish().map_err(|e| fail(e.to_string()))?.into_inner();
    write_atomic(path, &bytes)
}
