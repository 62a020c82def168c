#!/usr/bin/env bash
# The Python package's test venv, crates/unioma-py/.venv: the pinned peers of
# crates/unioma-py/requirements-test.txt from PyPI, installed when the venv is missing or the
# pins changed (a no-op otherwise). UNIOMA_PY_NO_TORCH=1: without torch.
set -euo pipefail
cd "$(dirname "$0")/.."
py=crates/unioma-py
venv="$py/.venv"
reqs="$py/requirements-test.txt"
want="$(cat "$reqs")"
if [ "${UNIOMA_PY_NO_TORCH:-0}" = 1 ]; then
  want="$(grep -v '^torch' "$reqs")"
fi
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$venv/.unioma-reqs" 2>/dev/null)" != "$want" ]; then
  echo "setting up $venv (pip, PyPI)" >&2
  [ -x "$venv/bin/python" ] || python3 -m venv "$venv"
  "$venv/bin/pip" install -q --disable-pip-version-check $(grep -v '^#' <<<"$want") >&2
  # Written last: a run cut short installs again next time.
  printf '%s' "$want" > "$venv/.unioma-reqs"
fi
