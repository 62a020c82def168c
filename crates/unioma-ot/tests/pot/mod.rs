//! Reading the POT reference cases of `tests/fixtures/pot` (one folder per case, `.npy`
//! arrays and `expected.json`), shared by the test files that compare with POT.

// Each test file uses what it needs of this module.
#![allow(dead_code)]

use std::path::PathBuf;

use ndarray::{Array1, Array2};
use ndarray_npy::read_npy;
use serde_json::Value;

/// The folder of `case`.
pub fn dir(case: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/pot")
        .join(case)
}

/// The matrix `name` of `case`.
pub fn mat(case: &str, name: &str) -> Array2<f64> {
    read_npy(dir(case).join(name)).unwrap_or_else(|e| panic!("{case}/{name}: {e}"))
}

/// The vector `name` of `case`.
pub fn vec1(case: &str, name: &str) -> Array1<f64> {
    read_npy(dir(case).join(name)).unwrap_or_else(|e| panic!("{case}/{name}: {e}"))
}

/// `expected.json` of `case`.
pub fn expected(case: &str) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir(case).join("expected.json")).unwrap())
        .unwrap()
}
