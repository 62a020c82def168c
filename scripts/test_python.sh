#!/usr/bin/env bash
# The Python package's check: formatting and clippy of crates/unioma-py (its own cargo
# workspace, so the root `cargo clippy` does not see it), then the abi3 wheel built with maturin
# into the venv crates/unioma-py/.venv (pinned in crates/unioma-py/requirements-test.txt,
# installed from PyPI when missing or changed), installed, and pytest run on it.
# UNIOMA_PY_NO_TORCH=1: no torch in the venv (the unioma.torch tests skip).
# UNIOMA_PY_SKIP_TESTS=1: build and install only (bench/compare_python.sh).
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
  printf '%s' "$want" > "$venv/.unioma-reqs"
fi
export PYO3_PYTHON="$PWD/$venv/bin/python"
cargo fmt --manifest-path "$py/Cargo.toml" -- --check
cargo clippy --manifest-path "$py/Cargo.toml" --all-targets --release --locked -- -D warnings
rm -rf "$py/dist"
"$venv/bin/maturin" build --release --locked --quiet -m "$py/Cargo.toml" -i "$venv/bin/python" --out "$py/dist" >&2
"$venv/bin/pip" install -q --disable-pip-version-check --no-deps --force-reinstall "$py"/dist/unioma-*.whl
[ "${UNIOMA_PY_SKIP_TESTS:-0}" = 1 ] && exit 0
# Run from the tests folder so that the installed wheel, not the source tree, is imported.
set +e
(cd "$py/tests" && "$PWD/../.venv/bin/python" -m pytest -q -p no:cacheprovider .)
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "pytest collected no tests in $py/tests" >&2
  exit 1
fi
exit "$rc"
