//! Training of modality encoders with a contrastive objective and, optionally, the UniOMA
//! structural term `alpha * sum_m lambda_m GW(C*, K_z^m)` (Algorithm 1; `docs/method.md`).
//!
//! Built on burn (`flex` CPU backend by default; libtorch, wgpu and CUDA as build features), the GW
//! core (`unioma-ot`), the kernels (`unioma-kernels`) and the data layer (`unioma-data`).
//!
//! One batch, file by file: [`trainer`] draws it and runs the step; [`structure::stage1`]
//! builds the input kernels and their barycenter `C*` on a second thread while
//! [`loss::contrastive`] runs the encoders ([`model`], [`encoders`]) and the objective
//! ([`objectives`]); [`loss::add_gw_term`] builds `K_z^m`, solves the couplings
//! ([`structure::gw_terms`]) and adds the GW term; the trainer then steps AdamW.

#![forbid(unsafe_code)]

pub mod augment;
pub mod bench;
pub mod config;
pub mod conv;
pub mod device;
pub mod encoders;
pub mod error;
pub mod loss;
pub mod model;
pub mod objectives;
pub mod structure;
pub mod trainer;

pub use config::TrainConfig;
pub use error::{Result, TrainError};
