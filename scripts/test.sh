#!/usr/bin/env bash
# The project's test command: dependencies of the tests, formatting, lints, then every test
# (optimised build, one tree). The HDF5 readers and the wgpu backend are opt-in features; the
# tests build both, run everything on the CPU, then the trainer's tests and a CLI run on wgpu
# over Mesa's software Vulkan device (lavapipe).
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/test_deps.sh
# The generators' own physics checks (Python, in their venv).
(cd generators && MUJOCO_GL=egl .venv/bin/python -m unittest discover -s tests)
features="unioma-cli/hdf5 unioma-cli/gpu"
# Mesa's Vulkan loader asks for a runtime dir even without a display.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
cargo fmt --all -- --check
cargo clippy --all-targets --release --features "$features" -- -D warnings
# The default build (no gpu feature: the README's first command) has its own cfg branches.
cargo clippy --all-targets --release -p unioma-train -p unioma-cli -- -D warnings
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
# The Python package: its crate's fmt and clippy, the wheel, pytest (its own venv).
./scripts/test_python.sh
