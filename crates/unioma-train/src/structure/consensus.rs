//! Stage 1: the consensus `C*` of a batch, the weighted GW barycenter of the input kernels (or
//! their closed-form barycenter at couplings held at the pairing of samples).

use ndarray::{Array2, ArrayView2};
use unioma_data::ModalitySpec;
use unioma_ot::{gw_barycenter_from, BarycenterInput, BarycenterOptions, CouplingStart};

use super::couplings::{held_pairing, pairing_coupling, push_forward};
use super::features::{input_kernels, split_rows, InputFeatures};
use super::StructureOptions;
use crate::config::BarycenterCouplings;
use crate::error::{Result, TrainError};

/// Stage 1: the consensus `C*` (`N x N`) of the input kernels with weights `lambda`; modality
/// m's kernel is at batch positions `rows[m]`. With `barycenter_couplings = solved` the
/// weighted GW barycenter; with `pairing` the barycenter at couplings held at the pairing of
/// samples, which is closed form: `C* = sum_m lambda_m T_m K_m T_mᵀ ⊘ (p pᵀ)`, i.e.
/// `sum_m lambda_m K_m` when every modality has every row.
pub(super) fn consensus(
    kernels: &[Array2<f64>],
    rows: &[Vec<usize>],
    lambda: &[f64],
    size: usize,
    opts: &StructureOptions,
) -> Result<Array2<f64>> {
    if opts.config.barycenter_couplings == BarycenterCouplings::Pairing {
        let mut c = Array2::<f64>::zeros((size, size));
        for ((k, r), l) in kernels.iter().zip(rows).zip(lambda) {
            let t = held_pairing(size, r, "structure.barycenter_couplings").map_err(|source| {
                TrainError::Ot {
                    stage: "barycenter of the input kernels".into(),
                    source,
                }
            })?;
            let n2 = (size * size) as f64;
            c.scaled_add(l * n2, &push_forward(&t, k));
        }
        return Ok(c);
    }
    let inputs: Vec<BarycenterInput<'_>> = kernels
        .iter()
        .map(|k| BarycenterInput {
            c: k.view(),
            p: None,
        })
        .collect();
    // The pairing start where every modality's rows allow one (else `p qᵀ` for that one): the
    // barycenter then only descends from the pairing's objective.
    let starts: Vec<Option<Array2<f64>>> = rows.iter().map(|r| pairing_coupling(size, r)).collect();
    let starts: Vec<Option<ArrayView2<'_, f64>>> = starts
        .iter()
        .map(|s| s.as_ref().map(|s| s.view()))
        .collect();
    let bopts = BarycenterOptions {
        max_iter: opts.config.barycenter_iters,
        gw: opts.gw_options(),
        start: CouplingStart::Warm,
        final_cold_restart: false,
        parallel: opts.parallel,
        ..BarycenterOptions::default()
    };
    let r = gw_barycenter_from(&inputs, lambda, size, None, &starts, &bopts).map_err(|source| {
        TrainError::Ot {
            stage: "barycenter of the input kernels".into(),
            source,
        }
    })?;
    Ok(r.c)
}

/// The result of stage 1 for one batch.
#[derive(Debug, Clone)]
pub struct Stage1 {
    /// The consensus `C*` (`N x N`).
    pub cstar: Array2<f64>,
    /// Seconds spent on the input kernels.
    pub kernel_seconds: f64,
    /// Seconds spent on the barycenter.
    pub barycenter_seconds: f64,
}

/// Stage 1 of a batch: each modality's input kernel at its rows, and their barycenter at
/// weights `lambda`.
pub(super) fn stage1(
    features: &[InputFeatures],
    specs: &[ModalitySpec],
    opts: &StructureOptions,
    batch: &unioma_data::Batch,
    lambda: &[f64],
) -> Result<Stage1> {
    let t0 = std::time::Instant::now();
    let rows = split_rows(specs, batch);
    let feats: Vec<&InputFeatures> = features.iter().collect();
    let kernels = input_kernels(&feats, &rows, opts.parallel)?;
    let t1 = std::time::Instant::now();
    // The barycenter wants batch positions, the kernels split rows.
    let positions: Vec<Vec<usize>> = specs.iter().map(|s| batch.rows[&s.name].clone()).collect();
    let cstar = consensus(&kernels, &positions, lambda, batch.indices.len(), opts)?;
    Ok(Stage1 {
        cstar,
        kernel_seconds: (t1 - t0).as_secs_f64(),
        barycenter_seconds: t1.elapsed().as_secs_f64(),
    })
}
