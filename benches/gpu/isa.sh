#!/usr/bin/env bash
# Every pipeline the models create, compiled by a real GPU compiler without a GPU: Mesa's RADV
# driver over Mesa's amdgpu no-op DRM shim opens a Vulkan device for an AMD chip that is not
# there, and its ACO compiler turns each pipeline into that chip's machine code and prints
# its statistics (RADV_DEBUG=shaderstats). Dispatches complete without running: a compiler,
# not an executor.
#
#   benches/gpu/isa.sh [TARGET...]      # default: navi31 gfx1150 navi21 vega10
#   benches/gpu/isa.sh --fetch          # only fetch and unpack the packages (.ci/run does)
#
# It fetches Mesa 25.0.7 and libdrm 2.4.123 from Debian's bookworm-backports with apt-get
# download, through a sources list and package lists of its own (the machine's apt sources,
# its installed Mesa and its lavapipe stay as they are), unpacks them with dpkg-deb into
# $RADV_DIR (default target/radv, ignored by git) once, then for each target runs
# `mmgcn kernels --compile` (every pipeline of PGCN, TFGCN and MMGCN 480x640 at N = 1, 8 and 32,
# the tiled, blocked and (where the target reports cooperative matrices: navi31, gfx1150) coop
# families, f32 and f16) and prints one row per pipeline (benches/gpu/isa_table.py).
# Exits 1 when a pipeline of the tiled or coop family spills or uses scratch on any target, or when a
# pipeline is left without statistics; 2 when the packages cannot be had.
#   LOGS=DIR     where the drivers' logs go, one <target>.log each (default $RADV_DIR; two
#                runs at once need two folders)
#   ASM=1        also keep the disassembly (RADV_DEBUG=...,asm) in the logs (the coop
#                family's is always kept: the table checks it holds v_wmma instructions)
#   LIMITS       the device limits (`mmgcn --limits`: adapter, the default, or h100, which
#                also checks every pipeline against an NVIDIA H100's limits)
#   MODELS, N    narrow what is compiled (`mmgcn kernels --model`, `--n`; N defaults to
#                1,8,32; under the binding cap `mmgcn kernels` sets, 32 windows run in the
#                groups 8 do, so N=1,8 creates the same pipelines in less time)
#   MMGCN_BIN    the CLI to run (default: cargo builds it and says where)
#   JSON=FILE    also write the rows as JSON
set -euo pipefail
cd "$(dirname "$0")/../.."

TARGETS=("$@")
[[ "${1:-}" == --fetch ]] && TARGETS=()
[[ ${#TARGETS[@]} -gt 0 || "${1:-}" == --fetch ]] || TARGETS=(navi31 gfx1150 navi21 vega10)
RADV_DIR="${RADV_DIR:-target/radv}"
MESA=25.0.7-2~bpo12+1
DRM=2.4.123-1~bpo12+1
PACKAGES=(mesa-vulkan-drivers="$MESA" mesa-drm-shim="$MESA" libdrm2="$DRM" libdrm-amdgpu1="$DRM"
  libdrm-intel1="$DRM")

fail() { echo "isa.sh: $*" >&2; exit 2; }

root="$(mkdir -p "$RADV_DIR" && cd "$RADV_DIR" && pwd)"
lib="$root/root/usr/lib/x86_64-linux-gnu"
if [[ ! -f "$lib/libvulkan_radeon.so" || ! -f "$lib/libamdgpu_noop_drm_shim.so" ]]; then
  echo "== fetching ${PACKAGES[*]}"
  echo "   from Debian bookworm-backports into $root (nothing is installed)"
  mkdir -p "$root/lists/partial" "$root/debs"
  echo "deb [signed-by=/usr/share/keyrings/debian-archive-keyring.gpg] http://deb.debian.org/debian bookworm-backports main" \
    >"$root/sources.list"
  apt_opts=(-oAPT::Architecture=amd64 "-oDir::Etc::SourceList=$root/sources.list"
    -oDir::Etc::SourceParts=/dev/null "-oDir::State::Lists=$root/lists"
    -oDebug::NoDropPrivs=1 -oAPT::Sandbox::User=root)
  apt-get "${apt_opts[@]}" update -qq || fail "apt-get update of bookworm-backports failed"
  (cd "$root/debs" && apt-get "${apt_opts[@]}" download "${PACKAGES[@]}") \
    || fail "could not download ${PACKAGES[*]} (is deb.debian.org reachable?)"
  for deb in "$root"/debs/*.deb; do dpkg-deb -x "$deb" "$root/root"; done
  [[ -f "$lib/libvulkan_radeon.so" ]] || fail "the packages hold no libvulkan_radeon.so"
fi
cat >"$root/radeon_icd.json" <<EOF
{"file_format_version": "1.0.1", "ICD": {"library_path": "$lib/libvulkan_radeon.so", "api_version": "1.4.305"}}
EOF

[[ "${1:-}" == --fetch ]] && { echo "fetched into $root"; exit 0; }

# The CLI: $MMGCN_BIN, else cargo's own answer for where it built it (CARGO_TARGET_DIR and
# all).
mmgcn="${MMGCN_BIN:-}"
[[ -n "$mmgcn" ]] || mmgcn="$(cargo build --release --bin mmgcn --message-format=json-render-diagnostics 2>/dev/null \
  | python3 -c 'import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "mmgcn":
        print(m["executable"])' | tail -n 1)"
[[ -x "$mmgcn" ]] || fail "could not build the mmgcn binary"

MODELS="${MODELS:-pgcn,tfgcn,mmgcn}"
N="${N:-1,8,32}"
debug="shaderstats,nocache"
[[ "${ASM:-0}" == 1 ]] && debug="$debug,asm"
[[ "$debug" == *asm* ]] || true
logs=()
logdir="$(mkdir -p "${LOGS:-$root}" && cd "${LOGS:-$root}" && pwd)"
for target in "${TARGETS[@]}"; do
  log="$logdir/$target.log"
  : >"$log"
  echo "== $target: compiling every pipeline (stats in $log)"
  # One process per model and batch (both families, both precisions): the DRM shim's memory
  # (a few GiB) is not all given back when a device is dropped, so one process for all would
  # run out of it.
  for model in ${MODELS//,/ }; do
    for n in ${N//,/ }; do
      env LD_LIBRARY_PATH="$lib" LD_PRELOAD="$lib/libamdgpu_noop_drm_shim.so" \
        VK_ICD_FILENAMES="$root/radeon_icd.json" VK_DRIVER_FILES="$root/radeon_icd.json" \
        NODEVICE_SELECT=1 AMDGPU_GPU_ID="$target" RADV_DEBUG="$debug" \
        XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}" \
        "$mmgcn" kernels --compile --device gpu ${LIMITS:+--limits "$LIMITS"} --model "$model" \
          --n "$n" --families tiled,blocked 2>>"$log" \
        | sed 's/^/   /' \
        || fail "$target: mmgcn kernels --compile --model $model --n $n failed (see $log)"
      # The coop family apart, its disassembly kept: the table checks each pipeline holds
      # matrix instructions (a target without cooperative matrices says it skipped). Its
      # tiles do not depend on N: the first batch size creates every pipeline it has.
      [[ "$n" == "${N%%,*}" ]] || continue
      env LD_LIBRARY_PATH="$lib" LD_PRELOAD="$lib/libamdgpu_noop_drm_shim.so" \
        VK_ICD_FILENAMES="$root/radeon_icd.json" VK_DRIVER_FILES="$root/radeon_icd.json" \
        NODEVICE_SELECT=1 AMDGPU_GPU_ID="$target" RADV_DEBUG="$debug,asm" \
        XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}" \
        "$mmgcn" kernels --compile --device gpu ${LIMITS:+--limits "$LIMITS"} --model "$model" \
          --n "$n" --families coop 2>>"$log" \
        | sed 's/^/   /' \
        || fail "$target: mmgcn kernels --compile --families coop --model $model --n $n failed (see $log)"
    done
  done
  logs+=("$target=$log")
done
python3 benches/gpu/isa_table.py ${JSON:+--json "$JSON"} "${logs[@]}"
