#!/usr/bin/env bash
# The project's test command: dependencies of the tests, formatting, lints, then every test
# (optimised build, one tree). The HDF5 readers and the wgpu backend are opt-in features; the
# tests build both, run everything on the CPU, then the trainer's tests and a CLI run on wgpu
# over Mesa's software Vulkan device (lavapipe).
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/test_deps.sh
# The Python package's venv (torch from PyPI: minutes of download) installs while cargo builds;
# its log is shown if it fails.
py_venv_log="$(mktemp)"
setsid -w ./scripts/python_venv.sh > "$py_venv_log" 2>&1 &
py_venv_pid=$!
clippy_pid=
# Background jobs stop with this script (the venv's whole process group: no pip left writing
# into it).
trap 'kill -- "-$py_venv_pid" 2>/dev/null || true; [ -z "$clippy_pid" ] || kill -- "-$clippy_pid" 2>/dev/null || true' EXIT
# The generators' own physics checks (Python, in their venv).
(cd generators && MUJOCO_GL=egl .venv/bin/python -m unittest discover -s tests)
features="unioma-cli/hdf5 unioma-cli/gpu"
# Mesa's Vulkan loader asks for a runtime dir even without a display.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
cargo fmt --all -- --check
# Clippy on the default build (no gpu or hdf5 feature: the README's first command, with its own
# cfg branches), started before the wrapper below is set, in a target dir of its own so that it
# runs beside the test build: it only checks (the compiler's front end), and fills the core
# that the build's long one-crate stretches (burn's GPU stack) leave idle.
clippy_log="$(mktemp)"
CARGO_TARGET_DIR=target/clippy-default setsid -w cargo clippy --all-targets --release -- -D warnings \
  > "$clippy_log" 2>&1 &
clippy_pid=$!
# Every target built for the tests with clippy linting our crates as they compile (-D warnings).
source scripts/lint_in_build.sh
cargo test --release --features "$features" --all-targets --no-run
if ! wait "$clippy_pid"; then
  cat "$clippy_log" >&2
  echo "cargo clippy --all-targets --release -- -D warnings (default build) failed" >&2
  exit 1
fi
clippy_pid=
rm -f "$clippy_log"
cargo test --release --features "$features"
# The trainer's unit and integration tests again, on wgpu (f32; tolerances in docs/gpu.md). The
# binaries built above already carry wgpu; they run directly, because `cargo test -p unioma-train`
# would unify dependency features differently and rebuild burn's whole stack (~15 min).
mapfile -t trainer_tests < <(cargo test --release --features "$features" --no-run --message-format=json 2>/dev/null \
  | python3 scripts/test_executables.py crates/unioma-train)
[ "${#trainer_tests[@]}" -gt 0 ] || { echo "no test binaries of unioma-train found" >&2; exit 1; }
for exe in "${trainer_tests[@]}"; do
  (cd crates/unioma-train && UNIOMA_TEST_DEVICE=wgpu "$exe")
done
if ! wait "$py_venv_pid"; then
  cat "$py_venv_log" >&2
  echo "scripts/python_venv.sh failed" >&2
  exit 1
fi
rm -f "$py_venv_log"
# The Python package: its crate's fmt and clippy, the wheel, pytest (its own venv).
./scripts/test_python.sh
