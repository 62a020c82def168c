//! Helpers shared by the end-to-end tests of the binary.
#![allow(dead_code)] // each test file uses a subset

use std::path::Path;
use std::process::{Command, Output};

/// Runs the `unioma` binary with `args` (the MuJoCo generators found in this checkout).
pub fn unioma(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_unioma"))
        .env(
            "UNIOMA_GENERATORS",
            concat!(env!("CARGO_MANIFEST_DIR"), "/../../generators"),
        )
        .args(args)
        .output()
        .expect("run unioma")
}

/// Its stdout, after asserting that it succeeded (stdout and stderr shown otherwise).
pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A path as an argument.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `--set` lines of the tiny training schedule the end-to-end tests share (1 epoch, 400
/// built-in samples, batch 32, RBF for the force series); each test adds its own seed.
#[allow(dead_code)] // not every test file trains
pub const TINY_TRAIN: [&str; 8] = [
    "--set",
    "optim.epochs=1",
    "--set",
    "data.builtin.samples=400",
    "--set",
    "optim.batch_size=32",
    "--set",
    "structure.series_kernel=rbf",
];
