//! A context's tuned choices: which of a kernel's candidate tilings to run for a class of
//! shapes, measured on this adapter (`mmgcn tune`, or the first time a shape is met) or read
//! from the tuning cache. The device layer only keeps them; the GPU executor's `tune` module
//! declares the candidates, measures them and reads and writes the cache file.

use std::collections::BTreeMap;
use std::fmt;
use std::path::PathBuf;
use std::sync::{Mutex, OnceLock, RwLock};

use super::env::parse_env;
use crate::error::{Error, Result};

/// Whether a context may use and make tuned choices (`MMGCN_TUNE`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TuneMode {
    /// Neither read the cache nor tune: every kernel at its rule's tiling.
    Off,
    /// Take the cache's choices for this adapter, driver and kernels; never tune.
    #[default]
    Cached,
    /// As `Cached`, and tune a tunable op the first time a context meets a shape class the
    /// cache has no choice for (the forward waits for it), writing the cache.
    OnFirstUse,
}

impl TuneMode {
    pub const ENV: &'static str = "MMGCN_TUNE";

    /// `off`, `cached` or `on-first-use` (any case).
    pub fn parse(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "off" => Ok(Self::Off),
            "cached" => Ok(Self::Cached),
            "on-first-use" | "on_first_use" => Ok(Self::OnFirstUse),
            _ => Err(Error::Invalid {
                what: "tuning mode".into(),
                message: format!("expected off, cached or on-first-use, found {s:?}"),
            }),
        }
    }

    /// `MMGCN_TUNE` when set and not empty, else `cached`; an error naming the variable when
    /// it is not a mode.
    pub fn from_env() -> Result<Self> {
        Ok(parse_env(Self::ENV, Self::parse)?.unwrap_or_default())
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Off => "off",
            Self::Cached => "cached",
            Self::OnFirstUse => "on-first-use",
        }
    }
}

impl fmt::Display for TuneMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Where a choice came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChoiceSource {
    /// Read from the tuning cache when the context started.
    Cache,
    /// Measured by this context.
    Measured,
}

/// One tuned choice: the candidate's label, and what it and the rule's default took.
#[derive(Clone, Debug, PartialEq)]
pub struct TunedChoice {
    pub candidate: String,
    pub source: ChoiceSource,
    pub seconds: f64,
    pub default_seconds: f64,
}

/// A context's tuned choices by key (`op class`), its mode, and the notes its cache raised.
#[derive(Debug, Default)]
pub struct TunedChoices {
    mode: RwLock<TuneMode>,
    choices: RwLock<BTreeMap<String, TunedChoice>>,
    /// Set once the cache has been read into this context (or skipped, when off).
    loaded: OnceLock<()>,
    /// What reading the cache said (a stale, corrupt or foreign file), once each.
    warnings: Mutex<Vec<String>>,
    /// The cache file this context reads and writes, once decided (None: no file).
    path: OnceLock<Option<PathBuf>>,
}

impl TunedChoices {
    pub fn new(mode: TuneMode) -> Self {
        Self {
            mode: RwLock::new(mode),
            ..Default::default()
        }
    }

    pub fn mode(&self) -> TuneMode {
        *self.mode.read().unwrap_or_else(|e| e.into_inner())
    }

    pub fn set_mode(&self, mode: TuneMode) {
        *self.mode.write().unwrap_or_else(|e| e.into_inner()) = mode;
    }

    /// The choice for `key`, unless the mode is off.
    pub fn get(&self, key: &str) -> Option<TunedChoice> {
        if self.mode() == TuneMode::Off {
            return None;
        }
        let choices = self.choices.read().unwrap_or_else(|e| e.into_inner());
        choices.get(key).cloned()
    }

    pub fn insert(&self, key: String, choice: TunedChoice) {
        let mut choices = self.choices.write().unwrap_or_else(|e| e.into_inner());
        choices.insert(key, choice);
    }

    /// Every choice, by key.
    pub fn all(&self) -> Vec<(String, TunedChoice)> {
        let choices = self.choices.read().unwrap_or_else(|e| e.into_inner());
        choices
            .iter()
            .map(|(k, c)| (k.clone(), c.clone()))
            .collect()
    }

    /// Makes `path` this context's cache file (None: none), before its executor first reads
    /// it; false when it was already decided.
    pub fn set_cache_path(&self, path: Option<PathBuf>) -> bool {
        self.path.set(path).is_ok()
    }

    /// This context's cache file: the one set, else `default` (decided once).
    pub fn cache_path_or(&self, default: impl FnOnce() -> Option<PathBuf>) -> Option<PathBuf> {
        self.path.get_or_init(default).clone()
    }

    /// Runs `load` once per context (the cache read); later calls do nothing.
    pub fn load_once(&self, load: impl FnOnce()) {
        self.loaded.get_or_init(load);
    }

    /// Keeps a warning (and prints it to stderr, once per context).
    pub fn warn(&self, message: String) {
        eprintln!("warning: {message}");
        self.warnings
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(message);
    }

    pub fn warnings(&self) -> Vec<String> {
        self.warnings
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_parse_and_refuse() {
        assert_eq!(
            TuneMode::parse(" On-First-Use").unwrap(),
            TuneMode::OnFirstUse
        );
        assert_eq!(TuneMode::parse("off").unwrap(), TuneMode::Off);
        let e = TuneMode::parse("sometimes").unwrap_err().to_string();
        assert!(
            e.contains("off, cached or on-first-use") && e.contains("sometimes"),
            "{e}"
        );
    }

    #[test]
    fn off_hides_every_choice() {
        let t = TunedChoices::new(TuneMode::Cached);
        let c = TunedChoice {
            candidate: "tiled 8x8".into(),
            source: ChoiceSource::Cache,
            seconds: 1.0,
            default_seconds: 2.0,
        };
        t.insert("k".into(), c.clone());
        assert_eq!(t.get("k"), Some(c));
        t.set_mode(TuneMode::Off);
        assert_eq!(t.get("k"), None);
    }
}
