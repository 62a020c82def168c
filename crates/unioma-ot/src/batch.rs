//! Many independent GW problems (plain, fused or semi-relaxed) at once, spread over rayon's
//! threads with one reusable solver (scratch and warm LP state) per worker.

use ndarray::{ArrayView1, ArrayView2};
use rayon::prelude::*;

use crate::error::Result;
use crate::fused::FusedGwResult;
use crate::gw::{GwOptions, GwResult, GwSolver};
use crate::semirelaxed::SemirelaxedGwResult;

/// One problem of a batch (uniform marginals where `None`, start `p qᵀ` where `init` is `None`).
#[derive(Debug, Clone, Copy)]
pub struct GwProblem<'a> {
    /// First structure.
    pub c1: ArrayView2<'a, f64>,
    /// Second structure.
    pub c2: ArrayView2<'a, f64>,
    /// Marginal of `c1`.
    pub p: Option<ArrayView1<'a, f64>>,
    /// Marginal of `c2`.
    pub q: Option<ArrayView1<'a, f64>>,
    /// Start coupling.
    pub init: Option<ArrayView2<'a, f64>>,
}

impl<'a> GwProblem<'a> {
    /// A problem with uniform marginals and the default start.
    pub fn new(c1: ArrayView2<'a, f64>, c2: ArrayView2<'a, f64>) -> Self {
        GwProblem {
            c1,
            c2,
            p: None,
            q: None,
            init: None,
        }
    }
}

/// Solves every problem; results are in input order, each its own `Result`.
///
/// ```
/// use ndarray::array;
/// use unioma_ot::{solve_batch, GwOptions, GwProblem};
/// let c = array![[0.0, 1.0], [1.0, 0.0]];
/// let batch = vec![GwProblem::new(c.view(), c.view()); 4];
/// let out = solve_batch(&batch, &GwOptions::default());
/// assert!(out.iter().all(|r| r.as_ref().unwrap().value.abs() < 1e-12));
/// ```
pub fn solve_batch(problems: &[GwProblem<'_>], opts: &GwOptions) -> Vec<Result<GwResult>> {
    problems
        .par_iter()
        .map_init(GwSolver::new, |solver, pb| {
            solver.solve(pb.c1, pb.c2, pb.p, pb.q, pb.init, opts)
        })
        .collect()
}

/// One fused GW problem of a batch: `(1 - alpha) <M, T> + alpha GW(T)` (see
/// [`crate::fused_gromov_wasserstein`]).
#[derive(Debug, Clone, Copy)]
pub struct FusedGwProblem<'a> {
    /// Feature cost, rows of `c1` by rows of `c2`.
    pub m: ArrayView2<'a, f64>,
    /// First structure.
    pub c1: ArrayView2<'a, f64>,
    /// Second structure.
    pub c2: ArrayView2<'a, f64>,
    /// Marginal of `c1` (uniform when `None`).
    pub p: Option<ArrayView1<'a, f64>>,
    /// Marginal of `c2` (uniform when `None`).
    pub q: Option<ArrayView1<'a, f64>>,
    /// Weight of the GW term, in `[0, 1]`.
    pub alpha: f64,
    /// Start coupling (`p qᵀ` when `None`).
    pub init: Option<ArrayView2<'a, f64>>,
}

impl<'a> FusedGwProblem<'a> {
    /// A problem with uniform marginals and the default start.
    pub fn new(
        m: ArrayView2<'a, f64>,
        c1: ArrayView2<'a, f64>,
        c2: ArrayView2<'a, f64>,
        alpha: f64,
    ) -> Self {
        FusedGwProblem {
            m,
            c1,
            c2,
            p: None,
            q: None,
            alpha,
            init: None,
        }
    }
}

/// Solves every fused problem across rayon's threads; results in input order.
///
/// ```
/// use ndarray::array;
/// use unioma_ot::{solve_fused_batch, FusedGwProblem, GwOptions};
/// let c = array![[0.0, 1.0], [1.0, 0.0]];
/// let m = array![[0.0, 1.0], [1.0, 0.0]];
/// let batch: Vec<_> = [0.0, 0.5, 1.0]
///     .map(|alpha| FusedGwProblem::new(m.view(), c.view(), c.view(), alpha))
///     .to_vec();
/// let out = solve_fused_batch(&batch, &GwOptions::default());
/// assert!(out.iter().all(|r| r.as_ref().unwrap().value.abs() < 1e-12));
/// ```
pub fn solve_fused_batch(
    problems: &[FusedGwProblem<'_>],
    opts: &GwOptions,
) -> Vec<Result<FusedGwResult>> {
    problems
        .par_iter()
        .map_init(GwSolver::new, |solver, pb| {
            solver.solve_fused(pb.m, pb.c1, pb.c2, pb.p, pb.q, pb.alpha, pb.init, opts)
        })
        .collect()
}

/// One semi-relaxed GW problem of a batch, fused when `m` is given (see
/// [`crate::semirelaxed_gromov_wasserstein`]).
#[derive(Debug, Clone, Copy)]
pub struct SemirelaxedProblem<'a> {
    /// Feature cost, rows of `c1` by rows of `c2`, for the fused problem.
    pub m: Option<ArrayView2<'a, f64>>,
    /// First structure.
    pub c1: ArrayView2<'a, f64>,
    /// Second structure.
    pub c2: ArrayView2<'a, f64>,
    /// Marginal of `c1` (uniform when `None`); the second marginal is free.
    pub p: Option<ArrayView1<'a, f64>>,
    /// Weight of the GW term when fused, in `[0, 1]` (ignored without `m`).
    pub alpha: f64,
    /// Start plan with row sums `p` (`p 1ᵀ / n2` when `None`).
    pub init: Option<ArrayView2<'a, f64>>,
}

impl<'a> SemirelaxedProblem<'a> {
    /// A plain semi-relaxed problem with uniform `p` and the default start.
    pub fn new(c1: ArrayView2<'a, f64>, c2: ArrayView2<'a, f64>) -> Self {
        SemirelaxedProblem {
            m: None,
            c1,
            c2,
            p: None,
            alpha: 1.0,
            init: None,
        }
    }
}

/// Solves every semi-relaxed problem across rayon's threads; results in input order.
///
/// ```
/// use ndarray::array;
/// use unioma_ot::{solve_semirelaxed_batch, GwOptions, SemirelaxedProblem};
/// let c = array![[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]];
/// let batch = vec![SemirelaxedProblem::new(c.view(), c.view()); 3];
/// let out = solve_semirelaxed_batch(&batch, &GwOptions::default());
/// assert!(out.iter().all(|r| (r.as_ref().unwrap().q.sum() - 1.0).abs() < 1e-12));
/// ```
pub fn solve_semirelaxed_batch(
    problems: &[SemirelaxedProblem<'_>],
    opts: &GwOptions,
) -> Vec<Result<SemirelaxedGwResult>> {
    problems
        .par_iter()
        .map_init(GwSolver::new, |solver, pb| match pb.m {
            Some(m) => {
                solver.solve_semirelaxed_fused(m, pb.c1, pb.c2, pb.p, pb.alpha, pb.init, opts)
            }
            None => solver.solve_semirelaxed(pb.c1, pb.c2, pb.p, pb.init, opts),
        })
        .collect()
}
