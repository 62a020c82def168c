//! Training of modality encoders with a contrastive objective and, optionally, the UniOMA
//! structural term `alpha * sum_m lambda_m GW(C*, K_z^m)` (Algorithm 1 of the paper).
//!
//! Built on burn (`flex` CPU backend by default; `tch` and `wgpu` as build features), the GW
//! core (`unioma-ot`), the kernels (`unioma-kernels`) and the data layer (`unioma-data`).

pub mod augment;
pub mod bench;
pub mod config;
pub mod encoders;
pub mod error;
pub mod model;
pub mod objectives;
pub mod structure;
pub mod trainer;

pub use config::TrainConfig;
pub use error::{Result, TrainError};
