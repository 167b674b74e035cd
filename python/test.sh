#!/usr/bin/env bash
# Builds the Python package from source into a fresh virtual environment and runs its tests
# (README's test command runs this after the Rust tests; CI runs that command).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(dirname "$here")"
venv="$(mktemp -d)/venv"
python3 -m venv "$venv"
# The Rust build shares the workspace's target folder, so dependencies built for the Rust tests
# are reused.
export CARGO_TARGET_DIR="$root/target"
"$venv/bin/pip" install --quiet --upgrade pip
"$venv/bin/pip" install --quiet "$here[test]"
# `forward` is compared with the CLI's output on the same input.
cargo build --release --quiet --bin mmgcn --manifest-path "$root/Cargo.toml"
export MMGCN_BIN="$root/target/release/mmgcn"
cd "$here"
"$venv/bin/python" -m pytest -q tests
