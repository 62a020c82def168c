#!/usr/bin/env bash
# Creates bench/.venv with the pinned peers the comparisons use (POT; the reference TCK),
# and prints its Python.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
if ! "$here/.venv/bin/python" -c "import ot, tck" 2>/dev/null; then
  [ -x "$here/.venv/bin/python" ] || python3 -m venv "$here/.venv"
  "$here/.venv/bin/pip" install -q numpy==2.4.6 pot==0.9.7.post1 tck==1.0.0 >&2
fi
echo "$here/.venv/bin/python"
