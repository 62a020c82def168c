#!/usr/bin/env bash
# One UniOMA training step (Pairwise + GW, M = 3, batch 128) in unioma against the same model
# and step in PyTorch + POT, on the same data and machine; prints step times and the ratio.
# Series use the RBF input kernel on both sides (the reference TCK is far too slow for a step),
# and the couplings are solved on both sides (POT's gromov_wasserstein; unioma's default holds
# them at the pairing, which would skip the work the PyTorch side does), as is POT's start of the
# barycenter's couplings (p qᵀ; unioma's default starts them at the pairing).
# UNIOMA_SET="k=v k=v" adds --set overrides on unioma's side (e.g. "structure.prefetch=false").
# COMPARE_LIBTORCH=1 also times unioma on its libtorch backend (optim.device = "libtorch"),
# built against the torch of the same venv. STEPS (default 30) timed steps per cell.
# TORCH_MALLOC=unioma runs the PyTorch side with the glibc malloc settings that the unioma CLI
# sets for itself (crates/unioma-cli/src/allocator.rs), to compare at equal allocator settings.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="$root/bench/.venv-torch"
steps="${STEPS:-30}"
# torch 2.9.0: the libtorch that burn's tch backend (tch 0.22) is built against.
if ! "$venv/bin/python" -c "import torch, ot, safetensors; assert torch.__version__.startswith('2.9.0')" 2>/dev/null; then
  [ -x "$venv/bin/python" ] || python3 -m venv "$venv"
  "$venv/bin/pip" install -q numpy==2.4.6 pot==0.9.7.post1 safetensors==0.7.0 torch==2.9.0 >&2
fi
cd "$root"
cargo build --release -q -p unioma-cli
bins=("flex:cpu:$root/target/release/unioma")
if [ "${COMPARE_LIBTORCH:-0}" = 1 ]; then
  PATH="$venv/bin:$PATH" LIBTORCH_USE_PYTORCH=1 cargo build --release -q -p unioma-cli --features libtorch
  mkdir -p "$root/bench/out"
  cp target/release/unioma "$root/bench/out/unioma-libtorch"
  cargo build --release -q -p unioma-cli
  bins+=("libtorch:libtorch:$root/bench/out/unioma-libtorch")
  export LD_LIBRARY_PATH="$("$venv/bin/python" -c 'import torch, os; print(os.path.dirname(torch.__file__))')/lib"
fi
out="$root/bench/out"
mkdir -p "$out"
sets=()
for kv in ${UNIOMA_SET:-}; do sets+=(--set "$kv"); done
./target/release/unioma data generate push-builtin --samples 1500 --out "$out/push" >/dev/null
rm -f "$out"/unioma_step_*.json
for b in "${bins[@]}"; do
  IFS=: read -r name device bin <<<"$b"
  # One method per invocation, as the PyTorch side times each alone (bench train interleaves
  # the methods it is given, which shares caches between them).
  for method in pairwise pairwise+gw; do
    "$bin" bench train --methods "$method" --modalities 3 --batch 128 --steps "$steps" \
      --samples 1500 --set structure.series_kernel=rbf --set structure.couplings=solved \
      --set optim.device="$device" ${sets[@]+"${sets[@]}"} \
      --json-out "$out/unioma_step_${name}_$method.json" >/dev/null
  done
  python3 -c 'import json, sys; print(json.dumps(json.load(open(sys.argv[1])) + json.load(open(sys.argv[2]))))' \
    "$out/unioma_step_${name}_pairwise.json" "$out/unioma_step_${name}_pairwise+gw.json" > "$out/unioma_step_$name.json"
  rm "$out/unioma_step_${name}_pairwise.json" "$out/unioma_step_${name}_pairwise+gw.json"
done
torch_env=()
if [ "${TORCH_MALLOC:-default}" = unioma ]; then
  torch_env=(MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=1073741824)
fi
env ${torch_env[@]+"${torch_env[@]}"} "$venv/bin/python" "$root/bench/torch_step.py" \
  "$out/push/train.safetensors" 128 "$steps" > "$out/torch_step.json"
python3 - "$out/torch_step.json" "$out"/unioma_step_*.json <<'PY'
import json, os, sys
ref = json.load(open(sys.argv[1]))
malloc = os.environ.get("TORCH_MALLOC", "default")
print(f"PyTorch {ref['torch']} ({ref['threads']} threads, {malloc} malloc) + POT {ref['pot']}, batch {ref['batch']}")
for path in sys.argv[2:]:
    name = os.path.basename(path)[len("unioma_step_"):-len(".json")]
    ours = {r["method"]: r["seconds"]["total"] for r in json.load(open(path))}
    for m in ["pairwise", "pairwise+gw"]:
        t = ref[m]["total"]
        print(f"{m:<12} PyTorch+POT {1e3 * t:8.1f} ms   unioma ({name:<8}) {1e3 * ours[m]:8.1f} ms"
              f"   unioma / PyTorch {ours[m] / t:5.2f}x   PyTorch / unioma {t / ours[m]:5.2f}x")
print("PyTorch+POT phases (ms):", {k: round(1e3 * v, 1) for k, v in ref["pairwise+gw"].items()})
PY
