//! Progress bars for the long subcommands (indicatif), on stderr: drawn only where stderr is
//! a terminal and `--quiet` was not given, so pipes, logs and CI see none. What a subcommand
//! prints while a bar is drawn goes through [`Progress::suspend`], so no line tears it.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};

use indicatif::{ProgressBar, ProgressStyle};

static QUIET: AtomicBool = AtomicBool::new(false);

/// `--quiet`: no bars for the rest of the run.
pub fn set_quiet(quiet: bool) {
    QUIET.store(quiet, Ordering::Relaxed);
}

/// A bar of `len` steps, or nothing where bars are off.
pub struct Progress(Option<ProgressBar>);

impl Progress {
    /// `what` before the bar, `unit` after the count ("scenes", "frames").
    pub fn new(what: &str, len: usize, unit: &str) -> Self {
        if QUIET.load(Ordering::Relaxed) || len == 0 || !std::io::stderr().is_terminal() {
            return Self(None);
        }
        let template = format!(
            "{{prefix}} [{{bar:32}}] {{human_pos}}/{{human_len}} {unit} ({{elapsed}} elapsed, {{eta}} left)"
        );
        let style = ProgressStyle::with_template(&template)
            .expect("a fixed, valid template")
            .progress_chars("=> ");
        let bar = ProgressBar::new(len as u64).with_style(style);
        bar.set_prefix(what.to_string());
        Self(Some(bar))
    }

    /// `n` more steps done.
    pub fn inc(&self, n: usize) {
        if let Some(bar) = &self.0 {
            bar.inc(n as u64);
        }
    }

    /// Runs `f` (which prints) with the bar cleared, then draws it again.
    pub fn suspend<R>(&self, f: impl FnOnce() -> R) -> R {
        match &self.0 {
            Some(bar) => bar.suspend(f),
            None => f(),
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        if let Some(bar) = &self.0 {
            bar.finish_and_clear();
        }
    }
}
