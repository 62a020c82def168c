//! # unioma-kernels
//!
//! The input-space similarity matrices UniOMA builds its structural consensus from, and the
//! metrics that compare two such matrices. No deep-learning dependency.
//!
//! - [`vector`]: RBF (median heuristic, per-dimension standardisation fitted on training data),
//!   cosine and linear kernels, unit-diagonal normalisation;
//! - [`tck`]: the Time Series Cluster Kernel for series with missing values;
//! - [`images`]: pixel features for the image RBF, optionally through a pretrained encoder
//!   read from a local safetensors file;
//! - [`embedding`]: the embedding kernel `K_z` and the GW term against a consensus at a fixed
//!   coupling, with its gradient in closed form;
//! - [`metrics`]: linear CKA, k-NN overlap, GW between kernels, the trace term.
//!
//! Formulas, defaults and the reference test values: `docs/kernels.md` in the repository.
//!
//! ```
//! use ndarray::array;
//! use unioma_kernels::{rbf_kernel, Standardizer};
//! let x = array![[0.0, 10.0], [1.0, 20.0], [2.0, 40.0]];
//! let z = Standardizer::fit(x.view()).unwrap().transform(x.view()).unwrap();
//! let (k, _gamma) = rbf_kernel(z.view(), None).unwrap();
//! assert!(k.diag().iter().all(|&d| d == 1.0));
//! ```

#![forbid(unsafe_code)]

pub mod embedding;
pub mod error;
pub mod images;
pub mod metrics;
pub mod tck;
pub mod vector;

pub use error::{KernelError, Result};
pub use images::{pooled_pixels, MlpEncoder};
pub use metrics::{cka, gw_structure, knn_overlap, trace_term};
pub use tck::{Tck, TckOptions};
pub use vector::{
    cosine_kernel, linear_kernel, median_gamma, rbf_kernel, unit_diagonal, Standardizer,
};
