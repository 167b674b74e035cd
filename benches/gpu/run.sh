#!/usr/bin/env bash
# The prepared real-GPU benchmark (issue 15). Builds nothing: it runs release binaries built
# beforehand on any machine (`cargo build --release && cargo bench --bench whole_model
# --no-run`), so it can be carried to a GPU machine with no toolchain or network. It
#   1. checks for the Vulkan loader (libvulkan.so.1) and an ICD, and says what is missing;
#   2. prints `mmgcn info` for the chosen adapter (its kernel family, features, limits);
#   3. per kernel family (gpu, cpu) and storage precision (f32, f16): `mmgcn check` (every
#      kernel at the models' sizes against the reference) and the golden fixtures through
#      `mmgcn forward` (logits against the stored ones, with how many frames keep their
#      argmax; PyTorch's own f32 error beside each in its JSON);
#   4. whole-model throughput, PGCN and TFGCN at T = 120 and MMGCN at 480x640 with 4 frames,
#      N = 1, 8, 32, f32 and f16 side by side (`whole_model --backend gpu,gpu-f16`), the GPU
#      family (THROUGHPUT_FAMILIES adds cpu); every cell is first checked against the f64
#      reference on window 0 (`--check first`: one reference forward per model, about
#      15 + 50 + 100 s of one CPU core, shared by both precisions, every N and step 5);
#   5. where python3 has PyTorch with CUDA and AUTHORS names a checkout of the authors'
#      repository (xh20/GCN-HAU), the same models in PyTorch CUDA eager on the same card, in
#      step 4's table (`whole_model --backend gpu,gpu-f16,torch`, baseline.py under
#      MMGCN_TORCH_DEVICE=cuda), its logits checked the same way;
# and writes everything to one JSON, $OUT/gpu_bench.json (or $1); exit 1 if any step failed. Meant to finish in 8 minutes
# on an H100; `MODELS`, `BATCHES`, `FAMILIES`, `PRECISIONS` and `DEVICE` narrow or redirect it (a
# smoke test on lavapipe: DEVICE=fallback MODELS=pgcn BATCHES=1 FAMILIES=gpu benches/gpu/run.sh).
set -uo pipefail
cd "$(dirname "$0")/../.."

OUT_JSON="${1:-${OUT:-/tmp}/gpu_bench.json}"
DEVICE="${DEVICE:-gpu}"
MODELS="${MODELS:-pgcn,tfgcn,mmgcn}"
BATCHES="${BATCHES:-1,8,32}"
FAMILIES="${FAMILIES:-gpu cpu}"
PRECISIONS="${PRECISIONS:-f32 f16}"
# The bench's executors: `gpu` (f32) and, with f16 asked for, `gpu-f16` beside it.
GPU_BACKENDS="gpu"
[[ " $PRECISIONS " == *" f16 "* ]] && GPU_BACKENDS="gpu,gpu-f16"
# Throughput for the GPU family only by default (the cpu family is lavapipe's; its parity is
# step 3): each family timed costs one reference forward per model, 15 + 50 + 100 s.
THROUGHPUT_FAMILIES="${THROUGHPUT_FAMILIES:-gpu}"
MMGCN="${MMGCN_BIN:-target/release/mmgcn}"
BENCH="${WHOLE_MODEL_BIN:-$(ls -t target/release/deps/whole_model-* 2>/dev/null | grep -v '\.d$' | head -1)}"
FIXTURES="${MMGCN_FIXTURES:-../shared/fixtures}"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
LOG="$(mktemp -d)"

for exe in "$MMGCN" "$BENCH"; do
  if [[ ! -x "$exe" ]]; then
    echo "run.sh: no prebuilt binary at '$exe': build it first (see the header)" >&2
    exit 2
  fi
done

# 1. The Vulkan loader and an ICD (NVIDIA's driver ships nvidia_icd.json).
vulkan="loader: $(ldconfig -p 2>/dev/null | grep -q 'libvulkan.so.1 ' && echo libvulkan.so.1 || echo missing)"
vulkan="$vulkan; ICDs: $(ls /usr/share/vulkan/icd.d /etc/vulkan/icd.d 2>/dev/null | tr '\n' ' ')"
echo "vulkan: $vulkan"

step() { # name, command...: runs it, keeps its output and exit code
  local name="$1"; shift
  echo "== $name: $*"
  timeout 300 "$@" >"$LOG/$name.txt" 2>&1
  echo $? >"$LOG/$name.rc"
  tail -n 4 "$LOG/$name.txt"
}

# Whether PyTorch CUDA eager runs beside the GPU family (step 5).
torch_cuda="no AUTHORS checkout given"
TORCH_ARGS=()
if [[ -n "${AUTHORS:-}" ]]; then
  if python3 -c 'import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)' 2>/dev/null; then
    torch_cuda="measured"
    TORCH_ARGS=(--python python3 --authors "$AUTHORS")
  else
    torch_cuda="python3 has no PyTorch with CUDA"
  fi
fi

step info "$MMGCN" info --device "$DEVICE"
for family in $FAMILIES; do
  for precision in $PRECISIONS; do
    step "check_${family}_$precision" "$MMGCN" check --device "$DEVICE" --kernels "$family" \
      --precision "$precision"
    for case in pgcn_full_T64 tfgcn_full_T64 mmgcn_reduced_T90; do
      [[ -f "$FIXTURES/$case.weights.safetensors" ]] || continue
      step "golden_${family}_${precision}_$case" "$MMGCN" forward --device "$DEVICE" \
        --kernels "$family" --precision "$precision" --repeat 5 \
        --weights "$FIXTURES/$case.weights.safetensors" --input "$FIXTURES/$case.io.safetensors"
    done
  done
done

# 4 and 5. Every timed cell is checked: `--check first` compares window 0 of every batch size
# with one reference forward per model (window 0's input is the same at every N), so the
# throughput of both precisions and PyTorch CUDA's share that one check.
export MMGCN_ADAPTER="$DEVICE"
for family in $THROUGHPUT_FAMILIES; do
  backends="$GPU_BACKENDS"
  extra=()
  if [[ "$family" == gpu && ${#TORCH_ARGS[@]} -gt 0 ]]; then
    backends="$GPU_BACKENDS,torch"
    extra=("${TORCH_ARGS[@]}")
  fi
  for model in ${MODELS//,/ }; do
    MMGCN_KERNELS="$family" MMGCN_TORCH_DEVICE=cuda step "throughput_${family}_$model" \
      "$BENCH" --model "$model" --t 120 --n "$BATCHES" --backend "$backends" --check first \
      --runs 5 "${extra[@]}"
  done
done
unset MMGCN_ADAPTER

# One JSON: every step's command output and exit code, and what is not measured yet.
python3 - "$LOG" "$OUT_JSON" "$vulkan" "$torch_cuda" <<'PY'
import json, pathlib, sys
log, out, vulkan, torch_cuda = pathlib.Path(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
steps = {}
for txt in sorted(log.glob("*.txt")):
    rc = (log / (txt.stem + ".rc")).read_text().strip()
    steps[txt.stem] = {"exit_code": int(rc), "output": txt.read_text()}
doc = {
    "vulkan": vulkan,
    "steps": steps,
    "pytorch_cuda": torch_cuda,
}
pathlib.Path(out).write_text(json.dumps(doc, indent=1))
failed = [name for name, s in steps.items() if s["exit_code"] != 0]
print(f"wrote {out}: {len(steps)} steps, {len(failed)} failed {failed}")
sys.exit(1 if failed else 0)
PY
