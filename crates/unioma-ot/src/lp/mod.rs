//! Exact linear programs over couplings: the network simplex for general marginals and an
//! assignment solver for `n` against `n` uniform points. Frank–Wolfe calls these once per
//! iteration through a `CouplingLp`, which keeps both warm.

mod assignment;
mod network_simplex;

pub use assignment::{Assignment, Start};
pub use network_simplex::NetworkSimplex;

use ndarray::{Array2, ArrayView1, ArrayView2};

use crate::error::{OtError, Result};
use crate::validate;

/// A vertex of the transport polytope, as its non-zero cells `(row, col, mass)`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SparsePlan {
    /// Rows of the coupling.
    pub n1: usize,
    /// Columns of the coupling.
    pub n2: usize,
    /// Non-zero cells.
    pub cells: Vec<(usize, usize, f64)>,
}

impl SparsePlan {
    /// The plan `P_sigma / n` of a permutation.
    pub fn from_permutation(sigma: &[usize]) -> Self {
        let n = sigma.len();
        let m = 1.0 / n as f64;
        SparsePlan {
            n1: n,
            n2: n,
            cells: sigma.iter().enumerate().map(|(i, &j)| (i, j, m)).collect(),
        }
    }

    /// `<self, x>` for a row-major `n1×n2` matrix.
    pub fn inner(&self, x: &[f64]) -> f64 {
        self.cells
            .iter()
            .map(|&(i, j, f)| f * x[i * self.n2 + j])
            .sum()
    }

    /// Dense row-major copy.
    pub fn to_dense(&self) -> Vec<f64> {
        let mut t = vec![0.0; self.n1 * self.n2];
        for &(i, j, f) in &self.cells {
            t[i * self.n2 + j] += f;
        }
        t
    }
}

/// Whether every mass equals `1/n` to round-off.
pub(crate) fn is_uniform(p: &[f64]) -> bool {
    let m = 1.0 / p.len() as f64;
    p.iter()
        .all(|&x| (x - m).abs() <= 1e-14 * m.max(1e-300) + 1e-300)
}

/// The LP step of Frank–Wolfe, warm across calls with the same marginals.
#[derive(Debug, Default, Clone)]
pub(crate) struct CouplingLp {
    assignment: Assignment,
    simplex: NetworkSimplex,
}

impl CouplingLp {
    /// Minimises `<cost, G>` over couplings of `a` and `b`, warm as `start` says (the network
    /// simplex reuses its basis for any warm start).
    pub(crate) fn solve(&mut self, a: &[f64], b: &[f64], cost: &[f64], start: Start) -> SparsePlan {
        let warm = start != Start::Cold;
        let (n1, n2) = (a.len(), b.len());
        if n1 == n2 && is_uniform(a) && is_uniform(b) {
            let sigma = self.assignment.solve(cost, n1, start);
            return SparsePlan::from_permutation(sigma);
        }
        if !warm {
            self.simplex.reset();
        }
        self.simplex.solve(a, b, cost);
        self.simplex_plan(n1, n2)
    }

    /// The optimal plan of a rank-one cost `-x_i y_j`: the comonotone coupling, by sorting.
    pub(crate) fn solve_rank_one(
        &mut self,
        a: &[f64],
        b: &[f64],
        x: &[f64],
        y: &[f64],
    ) -> SparsePlan {
        let (n1, n2) = (a.len(), b.len());
        let mut rows: Vec<usize> = (0..n1).collect();
        let mut cols: Vec<usize> = (0..n2).collect();
        rows.sort_by(|&i, &k| x[k].total_cmp(&x[i]));
        cols.sort_by(|&j, &l| y[l].total_cmp(&y[j]));
        if n1 == n2 && is_uniform(a) && is_uniform(b) {
            let mut sigma = vec![0; n1];
            for (r, c) in rows.iter().zip(&cols) {
                sigma[*r] = *c;
            }
            self.assignment.reset();
            return SparsePlan::from_permutation(&sigma);
        }
        self.simplex.set_northwest_basis(a, b, &rows, &cols);
        self.simplex_plan(n1, n2)
    }

    fn simplex_plan(&self, n1: usize, n2: usize) -> SparsePlan {
        let mut cells = Vec::with_capacity(n1 + n2);
        self.simplex.for_each_cell(|i, j, f| {
            if f > 0.0 {
                cells.push((i, j, f));
            }
        });
        SparsePlan { n1, n2, cells }
    }
}

/// Exact optimal transport: `min <M, T>` over couplings of `a` and `b` (uniform when `None`).
/// Returns the optimal plan and its cost.
///
/// ```
/// use ndarray::array;
/// let m = array![[0.0, 1.0], [1.0, 0.0]];
/// let (plan, cost) = unioma_ot::lp::exact_ot(None, None, m.view()).unwrap();
/// assert_eq!(cost, 0.0);
/// assert_eq!(plan[[0, 0]], 0.5);
/// ```
pub fn exact_ot(
    a: Option<ArrayView1<'_, f64>>,
    b: Option<ArrayView1<'_, f64>>,
    cost: ArrayView2<'_, f64>,
) -> Result<(Array2<f64>, f64)> {
    let (n1, n2) = cost.dim();
    if n1 == 0 || n2 == 0 {
        return Err(OtError::Empty { name: "M" });
    }
    let m = validate::finite_matrix("M", cost)?;
    let a = validate::marginal("a", a, n1, "rows of M")?;
    let b = validate::marginal("b", b, n2, "columns of M")?;
    let mut lp = CouplingLp::default();
    let plan = lp.solve(&a, &b, &m, Start::Cold);
    let value = plan.inner(&m);
    let dense = Array2::from_shape_vec((n1, n2), plan.to_dense()).expect("shape n1×n2");
    Ok((dense, value))
}
