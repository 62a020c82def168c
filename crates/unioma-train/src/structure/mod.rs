//! The UniOMA structural term (`docs/method.md`), by stage:
//!
//! - [`features`]: each modality's per-sample input features and the input kernel `K_x` of a
//!   batch's rows;
//! - [`consensus`](StructureOptions::stage1): stage 1, the weighted GW barycenter `C*` of the
//!   input kernels;
//! - the couplings held for the term (the pairing of samples, or solved plans);
//! - the term: the embedding kernels `K_z^m` of the encoders' detached embeddings,
//!   `d_m = sum(C*² p pᵀ) + sum(K_z² q qᵀ) - 2 sum(K_z ⊙ T_mᵀ C* T_m)` with `T_m` held fixed,
//!   and its gradient with respect to the embeddings in closed form ([`gw_terms`]).
//!
//! The loss uses [`StructureOptions::stage1`], [`StructureOptions::host_term`],
//! [`graph_terms`] and [`detach_one`]; the rest is this module's own.

mod consensus;
mod couplings;
mod embedding;
pub mod features;
mod term;
#[cfg(test)]
mod tests;

pub use consensus::Stage1;
pub use couplings::pairing_coupling;
pub use embedding::embedding_kernel;
pub use features::{
    input_kernels, split_rows, FeatureMap, FeatureOptions, InputFeatures, InputKernel,
    PRECOMPUTE_MAX_ROWS,
};
pub use term::{detach, detach_one, graph_terms, gw_terms, ot_error, GwTerms, HostTerm};

use ndarray::Array2;
use unioma_data::ModalitySpec;
use unioma_ot::GwOptions;

use crate::config::StructureConfig;
use crate::error::Result;

/// The `[structure]` settings of a run, and where stage 1 runs.
#[derive(Debug, Clone)]
pub struct StructureOptions {
    /// Kernels, couplings and solver caps.
    pub config: StructureConfig,
    /// Stage 1's modalities (input kernels, barycenter solves) on rayon's threads; else one
    /// after the other on the calling thread. Same results either way.
    pub parallel: bool,
}

impl StructureOptions {
    /// The settings of a `[structure]` config, stage 1 in parallel.
    pub fn of(config: &StructureConfig) -> Self {
        StructureOptions {
            config: config.clone(),
            parallel: true,
        }
    }

    /// Stage 1 of a batch: each modality's input kernel at its rows, and their barycenter at
    /// weights `lambda`.
    pub fn stage1(
        &self,
        features: &[InputFeatures],
        specs: &[ModalitySpec],
        batch: &unioma_data::Batch,
        lambda: &[f64],
    ) -> Result<Stage1> {
        consensus::stage1(features, specs, self, batch, lambda)
    }

    /// The consensus `C*` (`size x size`) of `kernels` with weights `lambda`; modality m's
    /// kernel is at batch positions `rows[m]`.
    pub fn consensus(
        &self,
        kernels: &[Array2<f64>],
        rows: &[Vec<usize>],
        lambda: &[f64],
        size: usize,
    ) -> Result<Array2<f64>> {
        consensus::consensus(kernels, rows, lambda, size, self)
    }

    /// One modality's GW term against `C*` and its gradient ([`term::host_term`]).
    pub fn host_term(
        &self,
        cstar: &Array2<f64>,
        zn: &Array2<f64>,
        rows: &[usize],
    ) -> std::result::Result<HostTerm, unioma_ot::OtError> {
        term::host_term(cstar, zn, rows, self)
    }

    fn gw_options(&self) -> GwOptions {
        GwOptions {
            max_iter: self.config.gw_max_iter,
            symmetry: unioma_ot::Symmetry::Symmetric,
            ..GwOptions::default()
        }
    }
}
