#!/usr/bin/env bash
# The project's test command: dependencies of the tests, formatting, lints, then every test
# (optimised build, one tree). The HDF5 readers are an opt-in feature; the tests build them.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/test_deps.sh
# The generators' own physics checks (Python, in their venv).
(cd generators && MUJOCO_GL=egl .venv/bin/python -m unittest discover -s tests)
features="unioma-cli/hdf5"
cargo fmt --all -- --check
cargo clippy --all-targets --release --features "$features" -- -D warnings
cargo test --release --features "$features"
# The Python package: its crate's fmt and clippy, the wheel, pytest (its own venv).
./scripts/test_python.sh
