//! Stage 2: each modality's GW term `d_m = GW(C*, K_z^m)` at a fixed coupling, its value and
//! gradient on the host in closed form, and the term in the autodiff graph.

use burn::tensor::Tensor;
use ndarray::Array2;
use rayon::prelude::*;

use super::couplings::{pairing_columns, pairing_coupling, uneven_rows, Plan};
use super::embedding::{kernel_of, unit_kernel};
use super::StructureOptions;
use crate::config::{CouplingInit, Couplings};
use crate::error::{Result, TrainError};
use crate::host::{constant, values};
use unioma_kernels::embedding::pairing_term_of_unit_rows;

/// The GW terms `d_m` (one scalar tensor each) of the embedding kernels of unit-row embeddings
/// `zn` against `C*`, with the couplings held fixed: [`detach`], [`host_terms`] on `pool` (else
/// the caller's rayon pool), then [`graph_terms`]. The trainer runs the three apart, the host
/// work beside the objective's loss.
pub fn gw_terms(
    cstar: &Array2<f64>,
    zn: &[Tensor<2>],
    rows: &[Vec<usize>],
    opts: &StructureOptions,
    pool: Option<&rayon::ThreadPool>,
) -> Result<GwTerms> {
    let hosts = detach(zn);
    let host = match pool {
        Some(p) => p.install(|| host_terms(cstar, &hosts, rows, opts))?,
        None => host_terms(cstar, &hosts, rows, opts)?,
    };
    Ok(GwTerms {
        terms: graph_terms(zn, &host),
        values: host.iter().map(|h| h.value).collect(),
    })
}

/// The embeddings' values on the host, `(rows, dim)` each.
pub fn detach(zn: &[Tensor<2>]) -> Vec<Array2<f64>> {
    zn.iter().map(detach_one).collect()
}

/// One modality's embeddings on the host, `(rows, dim)`.
pub fn detach_one(z: &Tensor<2>) -> Array2<f64> {
    let [m, d] = z.dims();
    Array2::from_shape_vec((m, d), values(z.clone().detach())).expect("(rows, dim) data")
}

/// Each modality's GW term against `C*` ([`host_term`]), on rayon's threads.
pub(super) fn host_terms(
    cstar: &Array2<f64>,
    zn: &[Array2<f64>],
    rows: &[Vec<usize>],
    opts: &StructureOptions,
) -> Result<Vec<HostTerm>> {
    zn.par_iter()
        .zip(rows.par_iter())
        .enumerate()
        .map(|(m, (z, r))| host_term(cstar, z, r, opts).map_err(|e| ot_error(m, e)))
        .collect()
}

/// One modality's GW term `d_m` against `C*` and its gradient with respect to the unit-row
/// embeddings `zn` (host values): `K_z^m` from `zn`, the coupling solved (exact GW, started from
/// the pairing of samples with [`CouplingInit::Pairing`], else from `p qᵀ`) or held at the
/// pairing, then the value and `∂d_m/∂zn_m` in closed form with the coupling held. `rows` are
/// the modality's batch positions.
pub(super) fn host_term(
    cstar: &Array2<f64>,
    zn: &Array2<f64>,
    rows: &[usize],
    opts: &StructureOptions,
) -> std::result::Result<HostTerm, unioma_ot::OtError> {
    let n = cstar.nrows();
    let identity = rows.len() == n && rows.iter().enumerate().all(|(i, &r)| i == r);
    if matches!(opts.config.couplings, Couplings::Pairing) && identity && zn.nrows() == n {
        // Every sample of the batch: the pairing's term from the kernel's upper triangles. What
        // it refuses (a non-finite C*) goes the general way below, as before.
        let kernel = kernel_of(
            opts.config.embedding_kernel,
            opts.config.embedding_gamma_max,
        );
        if let Ok((value, grad)) = pairing_term_of_unit_rows(cstar.view(), zn.view(), kernel) {
            return Ok(HostTerm::at(zn, value, grad));
        }
    }
    let k = unit_kernel(
        zn.view(),
        opts.config.embedding_kernel,
        opts.config.embedding_gamma_max,
    );
    // The value is the solver's for solved couplings; at the held pairing it follows from
    // `Tᵀ C* T` below.
    let (plan, value) = match opts.config.couplings {
        Couplings::Solved { start } => {
            let start = match start {
                CouplingInit::Pairing => pairing_coupling(n, rows),
                CouplingInit::Product => None,
            };
            let r = unioma_ot::gromov_wasserstein_from(
                cstar.view(),
                k.kernel().view(),
                None,
                None,
                start.as_ref().map(|s| s.view()),
                &opts.gw_options(),
            )?;
            (Plan::of(r.plan), Some(r.value))
        }
        Couplings::Pairing => {
            let col = pairing_columns(n, rows)
                .ok_or_else(|| uneven_rows(n, rows.len(), "structure.couplings"))?;
            let (mass, cols) = (vec![1.0 / n as f64; n], rows.len());
            (Plan::Assigned { col, mass, cols }, None)
        }
    };
    let kz = k.kernel();
    let q = 1.0 / kz.nrows() as f64;
    let pull = plan.pull_back(cstar);
    // Square loss at a plan with marginals p, q: sum C*² p p + sum K² q q - 2 <K, G>.
    let value = value.unwrap_or_else(|| {
        let c_term: f64 = cstar.iter().map(|c| c * c).sum::<f64>() / (n * n) as f64;
        let kk: f64 = kz.iter().map(|v| v * v).sum();
        let kg: f64 = kz.iter().zip(pull.iter()).map(|(a, b)| a * b).sum();
        c_term + q * q * kk - 2.0 * kg
    });
    let grad = k.gradient(zn.view(), &pull, &vec![q; kz.nrows()]);
    Ok(HostTerm::at(zn, value, grad))
}

/// `d_m + <zn_m - zn_m⁰, ∂d_m/∂zn_m>` per modality in the graph (`zn_m⁰` the values the host
/// terms were computed from): the value `d_m` and the gradient of the kernel built in the graph,
/// with one product per modality instead of that kernel's `N x N` ops forward and back, and
/// only `N x d` values crossing the device boundary each way.
pub fn graph_terms(zn: &[Tensor<2>], host: &[HostTerm]) -> Vec<Tensor<1>> {
    zn.iter()
        .zip(host)
        .map(|(z, h)| {
            let grad = constant(h.grad.iter().copied().collect(), z.dims(), z);
            (z.clone() * grad).sum().add_scalar(h.offset)
        })
        .collect()
}

/// One modality's GW term computed on the host ([`host_terms`]).
#[derive(Debug, Clone)]
pub struct HostTerm {
    /// `d_m`.
    pub value: f64,
    /// `∂d_m/∂zn_m`, `(rows, dim)`.
    pub grad: Array2<f64>,
    /// `d_m - <zn_m⁰, ∂d_m/∂zn_m>`: what [`graph_terms`] adds so its value is `d_m`.
    pub offset: f64,
}

impl HostTerm {
    /// The term of value `d_m` and gradient `grad` at the unit-row embeddings `zn` (`zn_m⁰`).
    fn at(zn: &Array2<f64>, value: f64, grad: Array2<f64>) -> Self {
        let offset = value - (zn * &grad).sum();
        HostTerm {
            value,
            grad,
            offset,
        }
    }
}

/// A failed GW term of modality `m`.
pub fn ot_error(m: usize, source: unioma_ot::OtError) -> TrainError {
    TrainError::Ot {
        stage: format!("GW coupling of modality {m}"),
        source,
    }
}

/// What [`gw_terms`] returns.
pub struct GwTerms {
    /// `d_m` per modality, in the graph (couplings held fixed).
    pub terms: Vec<Tensor<1>>,
    /// The value of each `d_m`, computed on the host in f64 (the graph's equals it to the
    /// device's rounding).
    pub values: Vec<f64>,
}
