#!/usr/bin/env bash
# The reference TCK (PyPI tck 1.0.0) against unioma on the same complete series in one run:
# N = 500, T = 50, V = 6, reference defaults; plus our timings with 30 % and 50 % missing.
set -euo pipefail
cd "$(dirname "$0")/.."
py="$(bench/setup_pot.sh)"
cargo build --release -q -p unioma-cli
./target/release/unioma bench tck --n "${N:-500}" --t "${T:-50}" --v "${V:-6}" --reference "$py"
