#!/usr/bin/env bash
# Builds the Python package's wheel (abi3: one wheel for CPython 3.9+), installs it into a
# fresh virtual environment whose PATH has no cargo or rustc, and runs the package's tests
# there (README's test command runs this after the Rust tests; CI runs that command).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(dirname "$here")"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# The Rust build shares the workspace's target folder, so dependencies built for the Rust tests
# are reused.
export CARGO_TARGET_DIR="$root/target"

# The build side: maturin from PyPI, in its own environment.
python3 -m venv "$work/build"
"$work/build/bin/pip" install --quiet --upgrade pip
"$work/build/bin/pip" install --quiet "maturin>=1.7,<2"
"$work/build/bin/maturin" build --release --quiet --manifest-path "$here/Cargo.toml" --out "$work/dist"
wheel="$(ls "$work"/dist/mmgcn-*.whl)"
case "$wheel" in
  *-cp39-abi3-*) ;;
  *) echo "test.sh: expected an abi3 wheel for CPython 3.9+; built $wheel" >&2; exit 1 ;;
esac
echo "built $(basename "$wheel")"

# `forward` is compared with the CLI's output on the same input.
cargo build --release --quiet --bin mmgcn --manifest-path "$root/Cargo.toml"
export MMGCN_BIN="$root/target/release/mmgcn"

# The user side: a fresh environment, and a PATH without a Rust toolchain, so that the wheel
# cannot fall back to building from source.
python3 -m venv "$work/user"
bare_path="$work/user/bin:/usr/local/bin:/usr/bin:/bin"
if PATH="$bare_path" command -v cargo >/dev/null || PATH="$bare_path" command -v rustc >/dev/null; then
  echo "test.sh: cargo or rustc is on $bare_path; the install would not show a wheel needs no Rust" >&2
  exit 1
fi
PATH="$bare_path" "$work/user/bin/pip" install --quiet --upgrade pip
# With the ray extra (Ray Data, pyarrow): tests/test_ray.py runs a local Ray cluster.
PATH="$bare_path" "$work/user/bin/pip" install --quiet --only-binary=:all: "$wheel[ray]" "pytest>=7"
cd "$here"
PATH="$bare_path" "$work/user/bin/python" -m pytest -q tests
