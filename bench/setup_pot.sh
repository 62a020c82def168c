#!/usr/bin/env bash
# Creates bench/.venv with the pinned POT the comparisons use, and prints its Python.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
if [ ! -x "$here/.venv/bin/python" ]; then
  python3 -m venv "$here/.venv"
  "$here/.venv/bin/pip" install -q numpy==2.4.6 pot==0.9.7.post1 >&2
fi
echo "$here/.venv/bin/python"
