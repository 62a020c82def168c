#!/usr/bin/env bash
# The Python package's check: formatting of crates/unioma-py (its own cargo workspace, so the
# root's checks do not see it), then the abi3 wheel built with maturin (clippy linting the crate
# as it builds) into the venv crates/unioma-py/.venv (scripts/python_venv.sh: pinned in
# crates/unioma-py/requirements-test.txt, from PyPI when missing or changed), installed, and
# pytest run on it.
# UNIOMA_PY_NO_TORCH=1: no torch in the venv (the unioma.torch tests skip).
# UNIOMA_PY_SKIP_TESTS=1: build and install only (bench/compare_python.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
py=crates/unioma-py
venv="$py/.venv"
./scripts/python_venv.sh
export PYO3_PYTHON="$PWD/$venv/bin/python"
cargo fmt --manifest-path "$py/Cargo.toml" -- --check
# The wheel's build lints the crate (its only target) with clippy, -D warnings.
source scripts/lint_in_build.sh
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
