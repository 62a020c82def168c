//! Training of modality encoders with a contrastive objective and, optionally, the UniOMA
//! structural term `alpha * sum_m lambda_m GW(C*, K_z^m)` (Algorithm 1; `docs/method.md`).
//!
//! Built on burn (`flex` CPU backend by default; libtorch, wgpu and CUDA as build features), the GW
//! core (`unioma-ot`), the kernels (`unioma-kernels`) and the data layer (`unioma-data`).
//!
//! The modules, bottom up: [`config`] (every key, its docs and default), [`device`],
//! [`host`] (values to and from a device), [`conv`], [`encoders`], [`fusion`] and [`model`],
//! [`objectives`] (the contrastive losses, and loading a config against them), [`structure`]
//! (the GW term), [`loss`] (one batch's loss) and [`trainer`] (the loop).
//!
//! One batch, file by file: [`trainer`] draws it and runs the step;
//! [`structure::StructureOptions::stage1`] builds the input kernels and their barycenter `C*`
//! on a second thread while [`loss::BatchLoss::forward`] runs the encoders ([`model`],
//! [`encoders`]); then each modality's GW term on the host
//! ([`structure::StructureOptions::host_term`]: `K_z^m`, the coupling, value and gradient) runs
//! on a thread of its own while the objective ([`objectives`]) builds its loss, and
//! [`structure::graph_terms`] adds the GW term to the graph; the trainer then steps AdamW.
//!
//! A program that embeds the trainer on Linux should keep glibc's malloc from returning the
//! step's large tensors to the kernel, as the `unioma` binary does (`M_MMAP_THRESHOLD` 32 MiB,
//! `M_TRIM_THRESHOLD` 1 GiB, or the same as `MALLOC_*_` variables): with glibc's defaults, page
//! faults were 25-30 % of the flex step (BENCHMARKS.md, "Training step").

#![forbid(unsafe_code)]

pub mod augment;
pub mod config;
pub mod conv;
pub mod device;
pub mod encoders;
pub mod error;
pub mod fusion;
pub mod host;
pub mod loss;
pub mod model;
pub mod objectives;
pub mod quiet;
pub mod structure;
pub mod trainer;

pub use config::TrainConfig;
pub use error::{Result, TrainError};
