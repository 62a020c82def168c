# Sourced by the test scripts: clippy lints the workspace's own crates while cargo builds them
# for the tests. clippy-driver stands in for rustc on workspace members only (the wrapper that
# `cargo clippy` sets, here with codegen kept), so the dependencies, burn's stack among them, are
# compiled once instead of compiled and also checked. The lints are those of
# `cargo clippy --all-targets -- -D warnings` when the build covers every target.
clippy_driver="$(rustup which clippy-driver 2>/dev/null || command -v clippy-driver || true)"
if [ -z "$clippy_driver" ]; then
  echo "clippy-driver not found: rustup component add clippy" >&2
  exit 1
fi
export RUSTC_WORKSPACE_WRAPPER="$clippy_driver"
# `cargo clippy` passes its arguments to the driver in this variable, separated like this.
export CLIPPY_ARGS="-Dwarnings__CLIPPY_HACKERY__"
# The gate must bite: a needless `return` has to fail, or lints would pass unseen.
lint_probe="$(mktemp -d)"
printf 'fn main() {\n    return;\n}\n' > "$lint_probe/probe.rs"
if "$clippy_driver" rustc --edition 2021 --emit=metadata -o "$lint_probe/probe.rmeta" \
  "$lint_probe/probe.rs" >/dev/null 2>&1; then
  echo "clippy-driver ($clippy_driver) did not deny a lint through CLIPPY_ARGS;" \
    "run cargo clippy --all-targets -- -D warnings instead" >&2
  exit 1
fi
rm -rf "$lint_probe"
