#!/usr/bin/env bash
# POT against unioma through Python (bench/python_vs_pot.py): builds the wheel into the
# Python test venv (scripts/test_python.sh creates it) and runs the comparison.
set -euo pipefail
cd "$(dirname "$0")/.."
UNIOMA_PY_SKIP_TESTS=1 ./scripts/test_python.sh
exec crates/unioma-py/.venv/bin/python bench/python_vs_pot.py "$@"
