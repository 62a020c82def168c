//! Many independent GW problems at once, spread over rayon's threads with one reusable
//! solver (scratch and warm LP state) per worker.

use ndarray::{ArrayView1, ArrayView2};
use rayon::prelude::*;

use crate::error::Result;
use crate::gw::{GwOptions, GwResult, GwSolver};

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
