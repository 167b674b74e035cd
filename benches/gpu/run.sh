#!/usr/bin/env bash
# The real-GPU check, from any copy of the checkout on a bare GPU machine: no toolchain, no
# network, python3 (with PyTorch where there is one). It reads what benches/gpu/prepare.sh
# put in gpu-travel/ (or $TRAVEL) and builds nothing:
#   1. the Vulkan loader: when the machine has no libvulkan.so.1 it unpacks the carried
#      Debian packages, and points VK_DRIVER_FILES at NVIDIA's ICD when none is registered;
#   2. `mmgcn info` for the chosen adapter (subgroup sizes, cooperative matrices, limits);
#   3. per kernel family (FAMILIES: tiled blocked coop; coop runs its self-check against tiled
#      first and says the outcome, and is left out, said, where the adapter reports no
#      cooperative matrices) and storage (PRECISIONS: f32 f16):
#      `mmgcn check` (every kernel at the models' sizes against the reference) and each
#      carried golden case through `mmgcn forward` (logits against the float64 ones under the
#      golden tests' bound: exit 1 beyond it); a case listed but missing is a failed step;
#   4. tuning (`mmgcn tune` per timed family and precision: every tile candidate checked,
#      then timed; the models' forwards at the rule's tiles against the tuned ones per model
#      and N), then whole-model throughput (`mmgcn bench`: PGCN, TFGCN, MMGCN at T = 120, N = 1, 8, 32,
#      MMGCN with 4 frames of 480x640, seeded full-width weights), each cell first checked
#      against the carried f64 reference logits (first, last and a seeded interior window
#      of each batch); on the f32 run, PyTorch CUDA eager on the same weights and inputs
#      (f32 with TF32 off, TF32, f16 autocast), each checked the same way;
#   5. one summary table, and every step's output and exit code in $OUT/gpu_bench.json.
# Exit 1 if any step failed; it ends within DEADLINE seconds (360: 4 minutes of a 10-minute
# call spare). DEVICE, MODELS, T, BATCHES, IMAGE, FAMILIES, PRECISIONS, THROUGHPUT_FAMILIES and
# TORCH (0: no PyTorch) narrow it; the CI smoke test runs DEVICE=fallback MODELS=pgcn T=24
# BATCHES=1 FAMILIES=tiled PRECISIONS=f32.
set -uo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$ROOT"

TRAVEL="${TRAVEL:-$ROOT/gpu-travel}"
# What the reference logits were computed for, unless the environment says otherwise.
if [[ -f "$TRAVEL/config" ]]; then
  while IFS='=' read -r key value; do
    [[ "$key" =~ ^[A-Z]+$ && -z "${!key:-}" ]] && export "$key=$value"
  done <"$TRAVEL/config"
fi
OUT_DIR="${OUT:-/tmp/mmgcn_gpu_out}"
mkdir -p "$OUT_DIR"
DEVICE="${DEVICE:-gpu}"
MODELS="${MODELS:-pgcn,tfgcn,mmgcn}"
T="${T:-120}"
BATCHES="${BATCHES:-1,8,32}"
IMAGE="${IMAGE:-480x640}"
FAMILIES="${FAMILIES:-tiled blocked coop}"
PRECISIONS="${PRECISIONS:-f32 f16}"
# Timed: the GPU families among FAMILIES (so FAMILIES=tiled times tiled alone).
THROUGHPUT_FAMILIES="${THROUGHPUT_FAMILIES:-$(for f in $FAMILIES; do [[ $f == blocked ]] || printf '%s ' "$f"; done)}"
TORCH="${TORCH:-1}"
# What step 4a tunes: the models other than MMGCN among MODELS, at the batches up to 8.
TUNE_MODELS="${TUNE_MODELS:-$(echo "$MODELS" | tr ',' '\n' | grep -v '^mmgcn$' | paste -sd, -)}"
TUNE_BATCHES="${TUNE_BATCHES:-$(echo "$BATCHES" | tr ',' '\n' | awk '$1 <= 8' | paste -sd, -)}"
TUNE_BATCHES="${TUNE_BATCHES:-1}"
TUNE_RUNS="${TUNE_RUNS:-5}"
TUNE_T="${TUNE_T:-$T}"
# TUNE=0 skips step 4a (the benches then run the rule's tiles).
TUNE="${TUNE:-1}"
LOG="$(mktemp -d)"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
STARTED=$(date +%s)

fail() { echo "run.sh: $*" >&2; exit 2; }

# The CLI: $MMGCN_BIN, else the carried one (unpacked), else a build in this checkout.
MMGCN="${MMGCN_BIN:-}"
if [[ -z "$MMGCN" && -f "$TRAVEL/bin/mmgcn.xz" ]]; then
  MMGCN="$LOG/mmgcn"
  python3 -c 'import lzma, sys; open(sys.argv[2], "wb").write(lzma.open(sys.argv[1]).read())' \
    "$TRAVEL/bin/mmgcn.xz" "$MMGCN" && chmod +x "$MMGCN"
fi
MMGCN="${MMGCN:-$ROOT/target/release/mmgcn}"
[[ -x "$MMGCN" ]] || fail "no mmgcn binary: run benches/gpu/prepare.sh first (or set MMGCN_BIN)"
[[ -f "$TRAVEL/reference.safetensors" ]] \
  || fail "no $TRAVEL/reference.safetensors: run benches/gpu/prepare.sh first"

# 1. The Vulkan loader and a driver.
if [[ "$DEVICE" != cpu ]] && ! ldconfig -p 2>/dev/null | grep -q 'libvulkan.so.1 '; then
  if ls "$TRAVEL"/debs/*.deb >/dev/null 2>&1; then
    for f in "$TRAVEL"/debs/*.deb; do dpkg -x "$f" /; done
    ldconfig
  fi
fi
if ! ls /usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json >/dev/null 2>&1; then
  for icd in /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json /usr/share/nvidia/nvidia_icd.json; do
    [[ -f "$icd" ]] && export VK_DRIVER_FILES="${VK_DRIVER_FILES:-$icd}" && break
  done
  egl=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
  [[ -f "$egl" ]] && export __EGL_VENDOR_LIBRARY_FILENAMES="${__EGL_VENDOR_LIBRARY_FILENAMES:-$egl}"
fi
vulkan="loader: $(ldconfig -p 2>/dev/null | grep -q 'libvulkan.so.1 ' && echo libvulkan.so.1 || echo missing)"
vulkan="$vulkan; ICDs: $(ls /usr/share/vulkan/icd.d /etc/vulkan/icd.d 2>/dev/null | tr '\n' ' ')"
vulkan="$vulkan; VK_DRIVER_FILES=${VK_DRIVER_FILES:-}"
echo "vulkan: $vulkan"
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader 2>/dev/null | sed 's/^/nvidia-smi: /'

# The whole run ends within DEADLINE seconds (a lent machine's minutes are counted): each
# step gets what is left, at most 420 s, and one that finds none left fails as not run.
DEADLINE="${DEADLINE:-360}"
step() { # name, command...: runs it, keeps its output and exit code
  local name="$1"; shift
  local left=$(( DEADLINE - ($(date +%s) - STARTED) ))
  (( left > 420 )) && left=420
  if (( left < 5 )); then
    missing "$name" "not run: the run's DEADLINE of $DEADLINE s was spent"
    return
  fi
  echo "== $name ($(( $(date +%s) - STARTED )) s): ${*##*/}"
  timeout "$left" "$@" >"$LOG/$name.txt" 2>&1
  echo $? >"$LOG/$name.rc"
  tail -n 3 "$LOG/$name.txt"
}
missing() { # name, what: a failed step without a command
  echo "$2" >"$LOG/$1.txt"
  echo 1 >"$LOG/$1.rc"
  echo "== $1: FAILED: $2"
}

# 2 and 3.
step info "$MMGCN" info --device "$DEVICE"
# The coop family needs cooperative matrices: on an adapter that reports none it is left out,
# and said, rather than failed (asking `--kernels coop` of it is an error by design).
if grep -q "cooperative matrices: none reported" "$LOG/info.txt" 2>/dev/null; then
  case " $FAMILIES $THROUGHPUT_FAMILIES " in
    *" coop "*) echo "coop: left out, the adapter reports no cooperative matrices" ;;
  esac
  FAMILIES="$(for f in $FAMILIES; do [[ $f == coop ]] || printf '%s ' "$f"; done)"
  THROUGHPUT_FAMILIES="$(for f in $THROUGHPUT_FAMILIES; do [[ $f == coop ]] || printf '%s ' "$f"; done)"
fi
CASES="$(cat "$TRAVEL/golden/CASES" 2>/dev/null) ${EXTRA_CASES:-}"
for family in $FAMILIES; do
  for precision in $PRECISIONS; do
    step "check_${family}_$precision" "$MMGCN" check --device "$DEVICE" --kernels "$family" \
      --precision "$precision"
    for case in $CASES; do
      dir="$TRAVEL/golden"
      [[ -f "$dir/$case.weights.safetensors" ]] || dir="$ROOT/tests/fixtures/tiny"
      [[ -f "$dir/$case.weights.safetensors" ]] || dir="$ROOT/tests/fixtures/variants"
      name="golden_${family}_${precision}_$case"
      if [[ ! -f "$dir/$case.weights.safetensors" || ! -f "$dir/$case.io.safetensors" ]]; then
        missing "$name" "golden case $case is listed but not carried"
        continue
      fi
      step "$name" "$MMGCN" forward --device "$DEVICE" --kernels "$family" \
        --precision "$precision" --weights "$dir/$case.weights.safetensors" \
        --input "$dir/$case.io.safetensors"
    done
  done
done

# 4a. Tuning, before any timing: `mmgcn tune` per timed family and precision measures every
# tile candidate of TUNE_MODELS' convs at T and TUNE_BATCHES (each checked against the f64
# reference on its first and last sample first) and ends with the models' forwards at the
# rule's tiles against the tuned ones, per model and N. Its choices go to the run's own
# cache, which the benches below then read. MMGCN is left out by default: its 480x640 image
# encoder's reference takes minutes per shape (`mmgcn tune --model mmgcn` tunes it apart).
export MMGCN_TUNE_CACHE="$LOG/tune.json"
[[ -z "$TUNE_MODELS" ]] && TUNE=0 && echo "tuning: skipped (no model but MMGCN asked for)"
[[ "$TUNE" == 0 ]] && echo "tuning: skipped (TUNE=0)"
for family in $( [[ "$TUNE" == 0 ]] || echo "$THROUGHPUT_FAMILIES" ); do
  for precision in $PRECISIONS; do
    step "tune_${family}_$precision" "$MMGCN" tune --device "$DEVICE" --kernels "$family" \
      --precision "$precision" --model "$TUNE_MODELS" --t "$TUNE_T" --n "$TUNE_BATCHES" \
      --image "$IMAGE" --runs "$TUNE_RUNS"
  done
done

# 4b. Throughput, every cell checked against the carried reference logits.
torch_args=()
torch_state="not asked for (TORCH=0)"
if [[ "$TORCH" != 0 ]]; then
  if python3 -c 'import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)' 2>/dev/null; then
    torch_state="PyTorch CUDA eager"
    torch_args=(--torch-script "$ROOT/benches/pytorch/baseline.py" --torch-device cuda)
  else
    torch_state="python3 has no PyTorch with CUDA: not measured"
  fi
fi
echo "pytorch: $torch_state"
for family in $THROUGHPUT_FAMILIES; do
  for precision in $PRECISIONS; do
    extra=()
    [[ "$precision" == f32 ]] && extra=("${torch_args[@]}")
    name="bench_${family}_$precision"
    step "$name" "$MMGCN" bench --device "$DEVICE" --kernels "$family" --precision "$precision" \
      --model "$MODELS" --t "$T" --n "$BATCHES" --image "$IMAGE" --runs 5 \
      --reference "$TRAVEL/reference.safetensors" --json "$LOG/$name.json" "${extra[@]}"
  done
done

# 5. The summary and the JSON.
python3 "$ROOT/benches/gpu/summary.py" "$LOG" "$OUT_DIR/gpu_bench.json" "$vulkan" "$torch_state" \
  "$(( $(date +%s) - STARTED ))"
