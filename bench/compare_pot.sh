#!/usr/bin/env bash
# POT against unioma on the same inputs in one run, single-threaded: exact GW over
# N = 64..512 and a 3-input barycenter at N = 128 (5 outer iterations).
set -euo pipefail
cd "$(dirname "$0")/.."
py="$(bench/setup_pot.sh)"
cargo build --release -q -p unioma-cli
./target/release/unioma bench gw --sizes "${SIZES:-64,128,256,512}" --repeats "${REPEATS:-5}" --pot "$py" "$@"
./target/release/unioma bench barycenter --n 128 --inputs 3 --outer 5 --pot "$py"
