#!/usr/bin/env bash
# Runs the parity suite (every kernel-parity, property and golden-fixture test, on the test
# adapter, the CPU executor and, for the golden fixtures, the reference) N times in a row from binaries built once, and reports failures and time per run:
# a check for flaky tests. A failure keeps its log as parity-run-K.log and is not retried.
#
#   tools/repeat_parity.sh [N=20]    (MMGCN_FIXTURES and XDG_RUNTIME_DIR as for cargo test)
set -euo pipefail
cd "$(dirname "$0")/.."
runs="${1:-20}"
suites=(kernel_parity graph_parity volume_parity kernel_properties golden_model golden_encoder)
export CI="${CI:-true}"
args=()
for s in "${suites[@]}"; do args+=(--test "$s"); done
cargo test --release "${args[@]}" --no-run 2>&1 | tail -1
# The test binaries, newest of each name.
bins=()
for s in "${suites[@]}"; do
  bins+=("$(ls -t target/release/deps/"$s"-* | grep -v '\.d$' | head -1)")
done
failures=0
start=$(date +%s)
for k in $(seq 1 "$runs"); do
  t0=$(date +%s)
  ok=1
  for b in "${bins[@]}"; do
    if ! "$b" -q >"parity-run-$k.log" 2>&1; then
      ok=0
      echo "run $k: $(basename "$b") FAILED (log: parity-run-$k.log)"
      break
    fi
  done
  if [ "$ok" = 1 ]; then rm -f "parity-run-$k.log"; else failures=$((failures + 1)); fi
  echo "run $k: $(( $(date +%s) - t0 )) s"
done
echo "$runs runs, $failures failed, $(( $(date +%s) - start )) s in all"
[ "$failures" = 0 ]
