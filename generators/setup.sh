#!/usr/bin/env bash
# Creates generators/.venv with the pinned packages of the MuJoCo generators and prints its
# Python. robosuite is installed without its dependencies: only its arm models are used.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
py="$here/.venv/bin/python"
if ! "$py" -c "import mujoco, h5py, safetensors, tqdm, scipy, importlib.util as u; assert u.find_spec('robosuite')" 2>/dev/null; then
  [ -x "$py" ] || python3 -m venv "$here/.venv"
  "$here/.venv/bin/pip" install -q -r "$here/requirements.txt" >&2
  "$here/.venv/bin/pip" install -q --no-deps robosuite==1.5.1 >&2
fi
echo "$py"
