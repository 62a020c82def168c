#!/usr/bin/env bash
# The project's test command: formatting, lints, then every test (optimised build, one tree).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all -- --check
cargo clippy --all-targets --release -- -D warnings
cargo test --release
