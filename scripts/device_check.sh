#!/usr/bin/env bash
# The GPU check, prepared to run the moment a machine with a GPU (NVIDIA) is at hand, in under
# 10 minutes: detects CUDA and Vulkan, builds (or takes) the GPU binary, runs the trainer's tests
# on the GPU, `unioma bench train` (Pairwise and UniOMA, M = 3..7) on the CPU and on the GPU, and
# the README's main command on the GPU, then writes one JSON of timings.
#   bash scripts/device_check.sh            # writes $OUT/device_check.json (OUT defaults to .)
# UNIOMA_BIN=PATH uses a prebuilt `unioma` (built elsewhere with `--features gpu[,cuda]`):
# for machines without the crate registry, where cargo cannot build. DEVICE_CHECK_QUICK=1
# times M = 3 only on a few samples (a dry run of the script on a CPU machine).
set -uo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-.}"
mkdir -p "$out/device-check"
work="$out/device-check"
start=$(date +%s)
log() { echo "[device_check $(( $(date +%s) - start ))s] $*" >&2; }

# 1. What the machine has.
gpu_name=$(nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>/dev/null | head -1)
has_cuda=no
{ [ -n "$gpu_name" ] && ldconfig -p 2>/dev/null | grep -q libcuda.so; } && has_cuda=yes
has_vulkan=no
vk_device=""
if command -v vulkaninfo >/dev/null 2>&1; then
  vk_device=$(vulkaninfo --summary 2>/dev/null | grep -m1 deviceName | sed 's/.*= //')
  [ -n "$vk_device" ] && has_vulkan=yes
elif ls /usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json >/dev/null 2>&1; then
  has_vulkan=yes
fi
log "GPU: ${gpu_name:-none}; CUDA driver: $has_cuda; Vulkan: $has_vulkan ${vk_device}"

# The cuda feature builds only with the CUDA toolkit (cudarc reads nvcc's and nccl.h's
# versions); a prebuilt UNIOMA_BIN is taken to have it when the driver is there.
features="gpu"
devices=()
if [ "$has_cuda" = yes ] && { command -v nvcc >/dev/null 2>&1 || [ -n "${UNIOMA_BIN:-}" ]; }; then
  features="gpu,cuda"
  devices+=(cuda)
fi
[ "$has_vulkan" = yes ] && devices+=(wgpu)

# 2. The binary.
bin="${UNIOMA_BIN:-}"
build_s=0
if [ -z "$bin" ]; then
  if command -v cargo >/dev/null 2>&1; then
    t0=$(date +%s)
    log "building unioma-cli --features $features"
    if timeout 420 cargo build --release -q -p unioma-cli --features "$features" 2> "$work/build.log"; then
      bin=./target/release/unioma
    else
      log "build failed (see $work/build.log)"
    fi
    build_s=$(( $(date +%s) - t0 ))
  else
    log "no cargo and no UNIOMA_BIN: nothing to run"
  fi
fi

# 3. The trainer's tests on each GPU device (needs cargo; skipped with a prebuilt binary).
tests_json="{}"
if [ -n "$bin" ] && [ -z "${UNIOMA_BIN:-}" ]; then
  parts=()
  for d in "${devices[@]}"; do
    t0=$(date +%s)
    if UNIOMA_TEST_DEVICE=$d timeout 240 cargo test --release -q -p unioma-train --features "${features/gpu/wgpu}" > "$work/tests-$d.log" 2>&1; then r=passed; else r=failed; fi
    parts+=("\"$d\": {\"result\": \"$r\", \"seconds\": $(( $(date +%s) - t0 ))}")
    log "tests on $d: $r"
  done
  tests_json="{$(IFS=,; echo "${parts[*]}")}"
fi

ms=3,4,5,6,7 steps=5 samples=1500 main_sets=()
if [ "${DEVICE_CHECK_QUICK:-0}" = 1 ]; then
  ms=3 steps=2 samples=400 main_sets=(--set data.builtin.samples=400 --set optim.epochs=1)
fi

# 4. Step timings per phase, CPU first (the baseline of the same machine), then each GPU.
bench_json="{}"
if [ -n "$bin" ]; then
  parts=()
  for d in cpu "${devices[@]}"; do
    f="$work/bench-$d.json"
    # One TCK fit per M, shared by the methods and devices.
    if timeout 150 "$bin" bench train --methods pairwise,pairwise+gw --modalities "$ms" --steps "$steps" \
        --samples "$samples" --set optim.device=$d --set "structure.tck_cache=$work/tck-cache" \
        --json-out "$f" > "$work/bench-$d.txt" 2>&1 && [ -s "$f" ]; then
      parts+=("\"$d\": $(cat "$f")")
    else
      parts+=("\"$d\": null")
    fi
    log "bench train on $d done"
  done
  bench_json="{$(IFS=,; echo "${parts[*]}")}"
fi

# 5. The README's main command on each GPU device.
main_json="{}"
if [ -n "$bin" ]; then
  parts=()
  for d in "${devices[@]}"; do
    t0=$(date +%s)
    if timeout 150 "$bin" train --set optim.device=$d --set log.progress=false "${main_sets[@]}" \
        --force --out "$work/run-$d" > "$work/train-$d.log" 2>&1; then r=passed; else r=failed; fi
    parts+=("\"$d\": {\"result\": \"$r\", \"seconds\": $(( $(date +%s) - t0 ))}")
    log "main command on $d: $r"
  done
  main_json="{$(IFS=,; echo "${parts[*]}")}"
fi

cat > "$out/device_check.json" <<EOF
{
  "gpu": "${gpu_name}",
  "cuda_driver": "$has_cuda",
  "vulkan": "$has_vulkan",
  "vulkan_device": "${vk_device}",
  "features": "$features",
  "build_seconds": $build_s,
  "tests": $tests_json,
  "bench_train": $bench_json,
  "main_command": $main_json,
  "total_seconds": $(( $(date +%s) - start ))
}
EOF
log "wrote $out/device_check.json"
