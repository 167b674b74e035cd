//! The tuning cache file: tuned tile choices (and `--device auto`'s measured choices) kept
//! between runs, one JSON file under the user's cache folder. Each entry says the adapter,
//! driver, kernel family, storage precision and kernel-source hash it was measured for;
//! `mmgcn::backend::tune` (the `gpu` feature) decides which entries a context may take.
//!
//! ```json
//! {"format": "mmgcn-tune-cache 1",
//!  "entries": [{"adapter": "llvmpipe (LLVM 15.0.6, 256 bits)", "backend": "Vulkan",
//!               "driver": "llvmpipe", "driver_info": "Mesa 22.3.6 (LLVM 15.0.6)",
//!               "kernels": "blocked", "precision": "f32", "kernel_hash": "9f2c...",
//!               "key": "pointwise_conv c64 d64 n4096", "candidate": "blocked 4x4",
//!               "seconds": 0.0012, "default_seconds": 0.0015}]}
//! ```

use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::error::{Error, Result};

/// The `format` field of the files this version reads and writes.
pub const FORMAT: &str = "mmgcn-tune-cache 1";

/// The variable that names the cache file (overriding the cache folder).
pub const PATH_ENV: &str = "MMGCN_TUNE_CACHE";

/// One kept choice.
#[derive(Clone, Debug, PartialEq)]
pub struct CacheEntry {
    pub adapter: String,
    pub backend: String,
    pub driver: String,
    pub driver_info: String,
    pub kernels: String,
    pub precision: String,
    pub kernel_hash: String,
    pub key: String,
    pub candidate: String,
    pub seconds: f64,
    pub default_seconds: f64,
}

/// What reading the file found.
#[derive(Debug, PartialEq)]
pub enum CacheRead {
    /// No file (nothing to say).
    Missing,
    /// A file that is not a tuning cache of this format: why (corrupt, foreign, unreadable).
    Refused(String),
    /// Its entries, and how many entries were malformed (and dropped).
    Entries(Vec<CacheEntry>, usize),
}

/// The cache file: `MMGCN_TUNE_CACHE`, else `$XDG_CACHE_HOME/mmgcn/tune.json`, else
/// `$HOME/.cache/mmgcn/tune.json`; None where none of those is set (then nothing is kept).
pub fn default_path() -> Option<PathBuf> {
    let var = |name: &str| std::env::var_os(name).filter(|v| !v.is_empty());
    if let Some(path) = var(PATH_ENV) {
        return Some(path.into());
    }
    let base = var("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| var("HOME").map(|h| PathBuf::from(h).join(".cache")))?;
    Some(base.join("mmgcn").join("tune.json"))
}

/// Reads the cache at `path`.
pub fn read(path: &Path) -> CacheRead {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return CacheRead::Missing,
        Err(e) => return CacheRead::Refused(format!("it cannot be read: {e}")),
    };
    let value: Value = match serde_json::from_slice(&bytes) {
        Ok(v) => v,
        Err(e) => return CacheRead::Refused(format!("it is corrupt (not JSON: {e})")),
    };
    match value.get("format").and_then(Value::as_str) {
        Some(FORMAT) => {}
        Some(other) => {
            return CacheRead::Refused(format!(
                "it is of another format ({other:?}; this version reads {FORMAT:?})"
            ));
        }
        None => {
            return CacheRead::Refused(format!(
                "it is not a tuning cache (expected a \"format\": {FORMAT:?} field)"
            ));
        }
    }
    let Some(list) = value.get("entries").and_then(Value::as_array) else {
        return CacheRead::Refused("it is corrupt (expected an \"entries\" list)".into());
    };
    let entries: Vec<CacheEntry> = list.iter().filter_map(entry_of).collect();
    let bad = list.len() - entries.len();
    CacheRead::Entries(entries, bad)
}

fn entry_of(v: &Value) -> Option<CacheEntry> {
    let s = |k: &str| v.get(k)?.as_str().map(str::to_owned);
    let f = |k: &str| v.get(k)?.as_f64().filter(|x| x.is_finite() && *x >= 0.0);
    Some(CacheEntry {
        adapter: s("adapter")?,
        backend: s("backend")?,
        driver: s("driver")?,
        driver_info: s("driver_info")?,
        kernels: s("kernels")?,
        precision: s("precision")?,
        kernel_hash: s("kernel_hash")?,
        key: s("key")?,
        candidate: s("candidate")?,
        seconds: f("seconds")?,
        default_seconds: f("default_seconds")?,
    })
}

impl CacheEntry {
    /// Whether `other` is a choice for the same adapter, family, precision and key (one
    /// replaces the other).
    pub fn same_slot(&self, other: &CacheEntry) -> bool {
        (
            &self.adapter,
            &self.backend,
            &self.kernels,
            &self.precision,
            &self.key,
        ) == (
            &other.adapter,
            &other.backend,
            &other.kernels,
            &other.precision,
            &other.key,
        )
    }

    fn to_json(&self) -> Value {
        json!({
            "adapter": self.adapter, "backend": self.backend, "driver": self.driver,
            "driver_info": self.driver_info, "kernels": self.kernels,
            "precision": self.precision, "kernel_hash": self.kernel_hash, "key": self.key,
            "candidate": self.candidate, "seconds": self.seconds,
            "default_seconds": self.default_seconds,
        })
    }
}

/// Adds `new` to the file at `path` (made, with its folder, when missing; a refused file is
/// replaced), each replacing the entry of its slot; written atomically.
pub fn write_merged(path: &Path, new: &[CacheEntry]) -> Result<()> {
    let mut entries = match read(path) {
        CacheRead::Entries(e, _) => e,
        CacheRead::Missing | CacheRead::Refused(_) => Vec::new(),
    };
    entries.retain(|e| !new.iter().any(|n| n.same_slot(e)));
    entries.extend(new.iter().cloned());
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| Error::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let doc = json!({
        "format": FORMAT,
        "entries": entries.iter().map(CacheEntry::to_json).collect::<Vec<_>>(),
    });
    let text = serde_json::to_string_pretty(&doc).expect("JSON values serialise");
    write_atomic(path, text.as_bytes())
}

/// Writes beside `path` and renames into place, so a failure (or a reader at the same time)
/// never sees half a file; the device layer's own, as it sits below `io`.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(format!(".{}.partial", std::process::id()));
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io(e)
    })
}

/// A stable 64-bit FNV-1a hash of `parts` in order, as 16 hex digits: the kernel sources'
/// hash the entries carry.
pub fn source_hash<'a>(parts: impl IntoIterator<Item = &'a str>) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for part in parts {
        for b in part.bytes().chain([0xff]) {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(key: &str, candidate: &str) -> CacheEntry {
        CacheEntry {
            adapter: "a".into(),
            backend: "Vulkan".into(),
            driver: "d".into(),
            driver_info: "1".into(),
            kernels: "tiled".into(),
            precision: "f32".into(),
            kernel_hash: source_hash(["k"]),
            key: key.into(),
            candidate: candidate.into(),
            seconds: 1e-3,
            default_seconds: 2e-3,
        }
    }

    fn temp(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("mmgcn-tune-cache-{}-{name}", std::process::id()))
    }

    #[test]
    fn round_trips_and_replaces_a_slot() {
        let path = temp("round/tune.json");
        let _ = std::fs::remove_dir_all(path.parent().unwrap());
        assert_eq!(read(&path), CacheRead::Missing);
        write_merged(&path, &[entry("k1", "tiled 8/8"), entry("k2", "coop")]).unwrap();
        write_merged(&path, &[entry("k1", "tiled 16/16")]).unwrap();
        let CacheRead::Entries(e, 0) = read(&path) else {
            panic!("{:?}", read(&path))
        };
        assert_eq!(e, vec![entry("k2", "coop"), entry("k1", "tiled 16/16")]);
        let dir = std::fs::read_dir(path.parent().unwrap()).unwrap();
        assert_eq!(dir.count(), 1, "no partial file is left");
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    #[test]
    fn corrupt_foreign_and_malformed_files_are_refused_or_dropped() {
        let path = temp("bad.json");
        for (bytes, says) in [
            (&b"\x00\x01{not json"[..], "corrupt"),
            (br#"{"format": "mmgcn-tune-cache 1", "entr"#, "corrupt"),
            (br#"{"weights": [1, 2]}"#, "not a tuning cache"),
            (
                br#"{"format": "mmgcn-tune-cache 9", "entries": []}"#,
                "another format",
            ),
        ] {
            std::fs::write(&path, bytes).unwrap();
            match read(&path) {
                CacheRead::Refused(why) => assert!(why.contains(says), "{why}"),
                other => panic!("{other:?}"),
            }
        }
        let mut doc: Value = serde_json::from_str(r#"{"format": "mmgcn-tune-cache 1"}"#).unwrap();
        doc["entries"] = json!([entry("k", "coop").to_json(), {"key": "half an entry"}]);
        std::fs::write(&path, doc.to_string()).unwrap();
        assert_eq!(read(&path), CacheRead::Entries(vec![entry("k", "coop")], 1));
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn the_hash_sees_every_byte_and_the_boundaries() {
        assert_ne!(source_hash(["ab", "c"]), source_hash(["a", "bc"]));
        assert_ne!(source_hash(["x"]), source_hash(["y"]));
        assert_eq!(source_hash(["x"]).len(), 16);
    }
}
