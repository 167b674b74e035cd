//! Settings read from the environment: one parser for every `MMGCN_*` variable, so each
//! refuses a bad value with the same error naming it.

use crate::error::{Error, Result};

/// The environment variable `name` parsed by `parse` when it is set and not empty; an error
/// naming the variable when it does not parse.
pub(crate) fn parse_env<T>(name: &str, parse: fn(&str) -> Result<T>) -> Result<Option<T>> {
    match std::env::var(name) {
        Ok(v) if !v.trim().is_empty() => parse(&v).map(Some).map_err(|e| Error::Invalid {
            what: name.into(),
            message: e.to_string(),
        }),
        _ => Ok(None),
    }
}
