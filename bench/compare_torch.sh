#!/usr/bin/env bash
# One UniOMA training step (Pairwise + GW, M = 3, batch 128) in unioma against the same model
# and step in PyTorch + POT, on the same data and machine; prints step times and the ratio.
# Series use the RBF input kernel on both sides (the reference TCK is far too slow for a step).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="$root/bench/.venv-torch"
if ! "$venv/bin/python" -c "import torch, ot, safetensors" 2>/dev/null; then
  [ -x "$venv/bin/python" ] || python3 -m venv "$venv"
  "$venv/bin/pip" install -q numpy==2.4.6 pot==0.9.7.post1 safetensors==0.7.0 torch==2.15.0 >&2
fi
cd "$root"
cargo build --release -q -p unioma-cli
out="$root/bench/out"
mkdir -p "$out"
./target/release/unioma data generate push-builtin --samples 1500 --out "$out/push" >/dev/null
./target/release/unioma bench train --methods pairwise,pairwise+gw --modalities 3 --batch 128 --steps 10 \
  --samples 1500 --set structure.series_kernel=rbf --json-out "$out/unioma_step.json"
"$venv/bin/python" "$root/bench/torch_step.py" "$out/push/train.safetensors" 128 10 > "$out/torch_step.json"
python3 - "$out/unioma_step.json" "$out/torch_step.json" <<'PY'
import json, sys
ours = {r["method"]: r["seconds"]["total"] for r in json.load(open(sys.argv[1]))}
ref = json.load(open(sys.argv[2]))
print(f"PyTorch {ref['torch']} ({ref['threads']} threads) + POT {ref['pot']}, batch {ref['batch']}")
for m in ["pairwise", "pairwise+gw"]:
    t = ref[m]["total"]
    print(f"{m:<12} PyTorch+POT {1e3 * t:8.1f} ms   unioma {1e3 * ours[m]:8.1f} ms   ratio {t / ours[m]:5.2f}x")
print("PyTorch+POT phases (ms):", {k: round(1e3 * v, 1) for k, v in ref["pairwise+gw"].items()})
PY
