//! Running the `mmgcn` binary from the outside, in a scratch directory of its own.

use std::path::Path;
use std::process::{Command, Output};

/// Runs `mmgcn ARGS` in `cwd` and returns what it printed and its exit status.
pub fn mmgcn(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mmgcn"))
        .args(args)
        .current_dir(cwd)
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .unwrap()
}

/// Runs `mmgcn ARGS` in `cwd`, fails the test (showing both streams) unless it succeeds, and
/// returns what it printed on stdout.
pub fn mmgcn_ok(args: &[&str], cwd: &Path) -> String {
    let out = mmgcn(args, cwd);
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "mmgcn {args:?}: {stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}
