//! Semi-relaxed Gromov–Wasserstein (Vincent-Cuaz et al. 2022): only the first marginal is
//! fixed, `srGW = min_{T >= 0, T 1 = p} sum L(C1_ik, C2_jl) T_ij T_kl`, and the plan's column
//! sums `q_T = Tᵀ 1` are part of the answer (a soft clustering of the first structure onto the
//! second's points).
//!
//! With `q_T` free the objective is `pᵀ f1(C1) p + q_Tᵀ f2(C2) q_T - <T, H1 T H2ᵀ>`. The
//! conditional gradient ([`semirelaxed_gromov_wasserstein`], POT's
//! `semirelaxed_gromov_wasserstein`) then solves each linear step row by row in closed form
//! (row `i` puts its mass `p_i` on its cheapest column), and its exact line search gains the
//! marginal term's quadratic `q_Dᵀ f2(C2) q_D`. The entropic version
//! ([`entropic_semirelaxed_gromov_wasserstein`]) is POT's mirror descent
//! `T <- diag(p / (K 1)) K`, `K = T ⊙ exp(-∇/epsilon)`, run in the log domain.

use ndarray::{Array1, Array2, ArrayView1, ArrayView2};

use crate::error::{OtError, Result};
use crate::fused::{scale_cost, structure_scale};
use crate::gw::{
    col_sums, quad_form, GwOptions, GwSolver, Objective, Relaxed, Structures, Symmetry,
};
use crate::linalg::dot;
use crate::loss::Loss;
use crate::validate;

/// Outcome of a semi-relaxed GW solve.
#[derive(Debug, Clone, PartialEq)]
pub struct SemirelaxedGwResult {
    /// `srGW(T)` at the returned plan; for the fused problem `(1 - alpha) <M, T> + alpha
    /// srGW(T)` (POT's `semirelaxed_gromov_wasserstein2` and
    /// `semirelaxed_fused_gromov_wasserstein2`). Entropic solves report it without the
    /// entropy.
    pub value: f64,
    /// `<M, T>` (0 without `M`).
    pub linear_term: f64,
    /// `srGW(T)`: the GW objective with the plan's own second marginal.
    pub gw_term: f64,
    /// The plan, `n1×n2`, with row sums `p`.
    pub plan: Array2<f64>,
    /// The plan's column sums: the second marginal the solve chose.
    pub q: Array1<f64>,
    /// Iterations run.
    pub iterations: usize,
    /// Whether a stopping tolerance was met before the iteration cap.
    pub converged: bool,
}

/// A validated semi-relaxed problem: the structures (whose `q` is the start plan's column
/// sums), the marginal term's parts and the start plan (`None`: `p 1ᵀ / n2`).
struct Prepared {
    s: Structures,
    relaxed: Relaxed,
    init: Option<Vec<f64>>,
}

fn prepare(
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    p: Option<ArrayView1<'_, f64>>,
    init: Option<ArrayView2<'_, f64>>,
    loss: Loss,
    symmetry: Symmetry,
) -> Result<Prepared> {
    let (c1, n1) = validate::square_matrix("C1", c1)?;
    let (c2, n2) = validate::square_matrix("C2", c2)?;
    let p = validate::marginal("p", p, n1, "C1")?;
    let (init, q0) = match init {
        None => (None, vec![1.0 / n2 as f64; n2]),
        Some(t0) => {
            if t0.dim() != (n1, n2) {
                return Err(OtError::InvalidOption {
                    name: "init",
                    reason: format!(
                        "plan has shape {:?}, expected ({n1}, {n2}) (C1 rows × C2 rows)",
                        t0.dim()
                    ),
                });
            }
            let t0: Vec<f64> = t0.iter().copied().collect();
            validate::plan_rows(&t0, &p, n2, 1e-8)?;
            let q0 = col_sums(&t0, n1, n2);
            (Some(t0), q0)
        }
    };
    let f2: Vec<f64> = c2.iter().map(|&b| loss.f2(b)).collect();
    let c0_1 = quad_form(&c1, n1, &p, |a| loss.f1(a));
    // Checks the loss's domain and symmetry; its `c0` (with the start's `q`) goes unused.
    let s = Structures::new(c1, n1, c2, n2, p, q0, loss, symmetry)?;
    Ok(Prepared {
        s,
        relaxed: Relaxed { f2, c0_1 },
        init,
    })
}

impl GwSolver {
    /// Solves semi-relaxed GW between `(C1, p)` (uniform `p` when `None`) and `C2`, from
    /// `p 1ᵀ / n2` or from `init` (any plan with row sums `p`).
    ///
    /// When the points of `C2` are interchangeable every column of the first gradient ties
    /// and `p 1ᵀ / n2` is stationary (POT stops there too); a start that leans breaks the tie.
    ///
    /// ```
    /// use ndarray::array;
    /// use unioma_ot::{GwOptions, GwSolver};
    /// // Two tight pairs of points onto a two-point structure: each pair goes to one point.
    /// let c1 = array![[0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 1.0, 1.0], [1.0, 1.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]];
    /// let c2 = array![[0.0, 1.0], [1.0, 0.0]];
    /// let lean = array![[0.15, 0.1], [0.15, 0.1], [0.1, 0.15], [0.1, 0.15]];
    /// let mut solver = GwSolver::new();
    /// let r = solver
    ///     .solve_semirelaxed(c1.view(), c2.view(), None, Some(lean.view()), &GwOptions::default())
    ///     .unwrap();
    /// assert!(r.value.abs() < 1e-12);
    /// assert!((r.q[0] - 0.5).abs() < 1e-12 && (r.q[1] - 0.5).abs() < 1e-12);
    /// ```
    pub fn solve_semirelaxed(
        &mut self,
        c1: ArrayView2<'_, f64>,
        c2: ArrayView2<'_, f64>,
        p: Option<ArrayView1<'_, f64>>,
        init: Option<ArrayView2<'_, f64>>,
        opts: &GwOptions,
    ) -> Result<SemirelaxedGwResult> {
        self.semirelaxed(None, c1, c2, p, 1.0, init, opts)
    }

    /// Solves fused semi-relaxed GW, `(1 - alpha) <M, T> + alpha srGW(T)` over the plans with
    /// row sums `p` (POT's `semirelaxed_fused_gromov_wasserstein`); `M` is `n1×n2`, `alpha`
    /// in `[0, 1]`.
    #[allow(clippy::too_many_arguments)]
    pub fn solve_semirelaxed_fused(
        &mut self,
        m: ArrayView2<'_, f64>,
        c1: ArrayView2<'_, f64>,
        c2: ArrayView2<'_, f64>,
        p: Option<ArrayView1<'_, f64>>,
        alpha: f64,
        init: Option<ArrayView2<'_, f64>>,
        opts: &GwOptions,
    ) -> Result<SemirelaxedGwResult> {
        self.semirelaxed(Some(m), c1, c2, p, alpha, init, opts)
    }

    #[allow(clippy::too_many_arguments)]
    fn semirelaxed(
        &mut self,
        m: Option<ArrayView2<'_, f64>>,
        c1: ArrayView2<'_, f64>,
        c2: ArrayView2<'_, f64>,
        p: Option<ArrayView1<'_, f64>>,
        alpha: f64,
        init: Option<ArrayView2<'_, f64>>,
        opts: &GwOptions,
    ) -> Result<SemirelaxedGwResult> {
        opts.check()?;
        validate::alpha(alpha)?;
        let (sc, k) = structure_scale(c1, c2, opts.loss);
        let pr = if sc == 1.0 {
            prepare(c1, c2, p, init, opts.loss, opts.symmetry)?
        } else {
            let (a, b) = (c1.mapv(|v| v / sc), c2.mapv(|v| v / sc));
            prepare(a.view(), b.view(), p, init, opts.loss, opts.symmetry)?
        };
        let (n1, n2) = (pr.s.n1, pr.s.n2);
        let m_orig = m
            .map(|m| validate::cost_matrix("M", m, n1, n2))
            .transpose()?;
        let mut m_solve = m_orig.clone();
        if let Some(ms) = m_solve.as_mut().filter(|_| sc != 1.0) {
            scale_cost(ms, sc, opts.loss)?;
        }
        let obj = Objective {
            fused: m_solve
                .as_deref()
                .filter(|_| alpha < 1.0)
                .map(|ms| (ms, alpha)),
            relaxed: Some(&pr.relaxed),
        };
        let r = self.run(&pr.s, obj, pr.init.as_deref(), None, opts);
        let gw_term = r.gw * k;
        let (linear_term, value) = match &m_orig {
            Some(m) => {
                let lin = dot(&r.plan, m);
                (lin, alpha * gw_term + (1.0 - alpha) * lin)
            }
            None => (0.0, gw_term),
        };
        finish(
            value,
            linear_term,
            gw_term,
            r.plan,
            n1,
            n2,
            r.iterations,
            r.converged,
        )
    }
}

/// The result, refused when its value is not finite.
#[allow(clippy::too_many_arguments)]
fn finish(
    value: f64,
    linear_term: f64,
    gw_term: f64,
    plan: Vec<f64>,
    n1: usize,
    n2: usize,
    iterations: usize,
    converged: bool,
) -> Result<SemirelaxedGwResult> {
    if !value.is_finite() {
        return Err(OtError::Numerical {
            stage: "semi-relaxed GW",
            reason: format!(
                "the value is {value} (GW term {gw_term:e}, feature term {linear_term:e}); rescale M or C1 and C2"
            ),
        });
    }
    let q = Array1::from(col_sums(&plan, n1, n2));
    Ok(SemirelaxedGwResult {
        value,
        linear_term,
        gw_term,
        plan: Array2::from_shape_vec((n1, n2), plan).expect("n1×n2 plan"),
        q,
        iterations,
        converged,
    })
}

/// Semi-relaxed GW between `(C1, p)` (uniform `p` when `None`) and `C2` by conditional
/// gradient from `p 1ᵀ / n2` (POT's `semirelaxed_gromov_wasserstein` with its defaults;
/// square and KL losses). The problem's optimum is at most exact GW's for any second
/// marginal, but the conditional gradient finds a local optimum (often a collapse onto few
/// columns): started from a GW plan ([`semirelaxed_gromov_wasserstein_from`]) it ends at most
/// at that plan's value.
///
/// ```
/// use ndarray::{array, Array2, Axis};
/// use unioma_ot::{gw_value, semirelaxed_gromov_wasserstein, GwOptions, Loss};
/// let c1 = array![[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]];
/// let c2 = array![[0.0, 1.0, 3.0], [1.0, 0.0, 2.5], [3.0, 2.5, 0.0]];
/// let r = semirelaxed_gromov_wasserstein(c1.view(), c2.view(), None, &GwOptions::default()).unwrap();
/// // Rows carry p; the columns carry the q the solve chose.
/// assert!(r.plan.sum_axis(Axis(1)).iter().all(|v| (v - 1.0 / 3.0).abs() < 1e-12));
/// assert!((r.q.sum() - 1.0).abs() < 1e-12);
/// let start = Array2::from_elem((3, 3), 1.0 / 9.0);
/// assert!(r.value <= gw_value(c1.view(), c2.view(), start.view(), Loss::Square).unwrap());
/// ```
pub fn semirelaxed_gromov_wasserstein(
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    p: Option<ArrayView1<'_, f64>>,
    opts: &GwOptions,
) -> Result<SemirelaxedGwResult> {
    semirelaxed_gromov_wasserstein_from(c1, c2, p, None, opts)
}

/// [`semirelaxed_gromov_wasserstein`] from the plan `init` (row sums `p`; `p 1ᵀ / n2` when
/// `None`).
///
/// ```
/// use ndarray::array;
/// use unioma_ot::{gromov_wasserstein, semirelaxed_gromov_wasserstein_from, GwOptions};
/// let c1 = array![[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]];
/// let c2 = array![[0.0, 1.0, 3.0], [1.0, 0.0, 2.5], [3.0, 2.5, 0.0]];
/// let opts = GwOptions::default();
/// let gw = gromov_wasserstein(c1.view(), c2.view(), None, None, &opts).unwrap();
/// let sr = semirelaxed_gromov_wasserstein_from(c1.view(), c2.view(), None, Some(gw.plan.view()), &opts)
///     .unwrap();
/// assert!(sr.value <= gw.value + 1e-12);
/// ```
pub fn semirelaxed_gromov_wasserstein_from(
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    p: Option<ArrayView1<'_, f64>>,
    init: Option<ArrayView2<'_, f64>>,
    opts: &GwOptions,
) -> Result<SemirelaxedGwResult> {
    crate::gw::with_thread_solver(c1.nrows() * c2.nrows(), |solver| {
        solver.solve_semirelaxed(c1, c2, p, init, opts)
    })
}

/// Fused semi-relaxed GW, `(1 - alpha) <M, T> + alpha srGW(T)`, from `p 1ᵀ / n2` (see
/// [`GwSolver::solve_semirelaxed_fused`]). At `alpha = 0` each row goes to its cheapest
/// column of `M`.
///
/// ```
/// use ndarray::array;
/// use unioma_ot::{semirelaxed_fused_gromov_wasserstein, GwOptions};
/// let c = array![[0.0, 1.0], [1.0, 0.0]];
/// let m = array![[3.0, 1.0], [2.0, 5.0]];
/// let r = semirelaxed_fused_gromov_wasserstein(m.view(), c.view(), c.view(), None, 0.0, &GwOptions::default()).unwrap();
/// assert!((r.value - 0.5 * (1.0 + 2.0)).abs() < 1e-12);
/// ```
pub fn semirelaxed_fused_gromov_wasserstein(
    m: ArrayView2<'_, f64>,
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    p: Option<ArrayView1<'_, f64>>,
    alpha: f64,
    opts: &GwOptions,
) -> Result<SemirelaxedGwResult> {
    crate::gw::with_thread_solver(c1.nrows() * c2.nrows(), |solver| {
        solver.solve_semirelaxed_fused(m, c1, c2, p, alpha, None, opts)
    })
}

/// Options of the entropic semi-relaxed solver; defaults are POT's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SemirelaxedEntropicOptions {
    /// Step size of the mirror descent (POT's `epsilon`), > 0.
    pub epsilon: f64,
    /// Element loss.
    pub loss: Loss,
    /// Symmetry handling.
    pub symmetry: Symmetry,
    /// Iteration cap.
    pub max_iter: usize,
    /// Stop when `||T - T_prev||_F` falls below this (tested every tenth iteration, as POT).
    pub tol: f64,
}

impl Default for SemirelaxedEntropicOptions {
    fn default() -> Self {
        SemirelaxedEntropicOptions {
            epsilon: 0.1,
            loss: Loss::Square,
            symmetry: Symmetry::Auto,
            max_iter: 10_000,
            tol: 1e-9,
        }
    }
}

/// Entropic semi-relaxed GW between `(C1, p)` and `C2` by POT's mirror descent
/// (`entropic_semirelaxed_gromov_wasserstein`): `T <- diag(p / (K 1)) K` with
/// `K = T ⊙ exp(-∇srGW(T) / epsilon)`, from `p 1ᵀ / n2` or `init`. Each row is normalised in
/// the log domain, so small `epsilon` does not underflow the kernel. `value` is `srGW(T)`
/// without an entropy term.
///
/// ```
/// use ndarray::{array, Array2, Axis};
/// use unioma_ot::*;
/// let c1 = array![[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]];
/// let c2 = array![[0.0, 1.0, 3.0], [1.0, 0.0, 2.5], [3.0, 2.5, 0.0]];
/// let opts = SemirelaxedEntropicOptions { epsilon: 0.1, max_iter: 500, ..Default::default() };
/// let r = entropic_semirelaxed_gromov_wasserstein(c1.view(), c2.view(), None, None, &opts).unwrap();
/// assert!(r.plan.sum_axis(Axis(1)).iter().all(|v| (v - 1.0 / 3.0).abs() < 1e-12));
/// let start = Array2::from_elem((3, 3), 1.0 / 9.0);
/// assert!(r.value < gw_value(c1.view(), c2.view(), start.view(), Loss::Square).unwrap());
/// ```
pub fn entropic_semirelaxed_gromov_wasserstein(
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    p: Option<ArrayView1<'_, f64>>,
    init: Option<ArrayView2<'_, f64>>,
    opts: &SemirelaxedEntropicOptions,
) -> Result<SemirelaxedGwResult> {
    entropic(None, c1, c2, p, 1.0, init, opts)
}

/// The fused version of [`entropic_semirelaxed_gromov_wasserstein`]: the gradient is
/// `alpha ∇srGW(T) + (1 - alpha) M` (POT's `entropic_semirelaxed_fused_gromov_wasserstein`);
/// `value` is `(1 - alpha) <M, T> + alpha srGW(T)`.
#[allow(clippy::too_many_arguments)]
pub fn entropic_semirelaxed_fused_gromov_wasserstein(
    m: ArrayView2<'_, f64>,
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    p: Option<ArrayView1<'_, f64>>,
    alpha: f64,
    init: Option<ArrayView2<'_, f64>>,
    opts: &SemirelaxedEntropicOptions,
) -> Result<SemirelaxedGwResult> {
    entropic(Some(m), c1, c2, p, alpha, init, opts)
}

#[allow(clippy::too_many_arguments)]
fn entropic(
    m: Option<ArrayView2<'_, f64>>,
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    p: Option<ArrayView1<'_, f64>>,
    alpha: f64,
    init: Option<ArrayView2<'_, f64>>,
    opts: &SemirelaxedEntropicOptions,
) -> Result<SemirelaxedGwResult> {
    let eps = opts.epsilon;
    if !(eps.is_finite() && eps > 0.0) {
        return Err(OtError::InvalidOption {
            name: "epsilon",
            reason: format!("must be finite and > 0, got {eps}"),
        });
    }
    if opts.max_iter == 0 {
        return Err(OtError::InvalidOption {
            name: "max_iter",
            reason: "must be at least 1".into(),
        });
    }
    if !(opts.tol.is_finite() && opts.tol >= 0.0) {
        return Err(OtError::InvalidOption {
            name: "tol",
            reason: format!("must be finite and >= 0, got {}", opts.tol),
        });
    }
    validate::alpha(alpha)?;
    let Prepared { s, relaxed, init } = prepare(c1, c2, p, init, opts.loss, opts.symmetry)?;
    let (n1, n2) = (s.n1, s.n2);
    let nn = n1 * n2;
    let m = m
        .map(|m| validate::cost_matrix("M", m, n1, n2))
        .transpose()?;
    let mut t: Vec<f64> = match init {
        Some(t0) => t0,
        None => (0..nn).map(|k| s.p[k / n2] / n2 as f64).collect(),
    };
    // Zero entries stay zero under the multiplicative update: -inf in the log domain.
    let mut log_t: Vec<f64> = t.iter().map(|v| v.ln()).collect();
    let log_p: Vec<f64> = s.p.iter().map(|v| v.ln()).collect();
    let (mut a, mut ap, mut tmp) = (vec![0.0; nn], vec![0.0; nn], vec![0.0; nn]);
    let mut err = f64::INFINITY;
    let mut it = 0;
    while err > opts.tol && it < opts.max_iter {
        // ∇srGW = (F2 + F2ᵀ) q_T on every row - (A + A'), up to a constant per row, which the
        // row normalisation removes.
        s.cross(&t, &mut tmp, &mut a);
        if !s.symmetric {
            s.cross_adjoint(&t, &mut tmp, &mut ap);
        }
        let fq = relaxed.grad(&col_sums(&t, n1, n2), s.symmetric);
        let mut diff = 0.0;
        for (i, &lp) in log_p.iter().enumerate() {
            let row = i * n2..(i + 1) * n2;
            let lt = &mut log_t[row.clone()];
            for (j, l) in lt.iter_mut().enumerate() {
                let k = i * n2 + j;
                let cross = if s.symmetric {
                    2.0 * a[k]
                } else {
                    a[k] + ap[k]
                };
                let mut g = fq[j] - cross;
                if let Some(m) = &m {
                    g = alpha * g + (1.0 - alpha) * m[k];
                }
                *l -= g / eps;
            }
            // Normalised against the row's largest entry first: at a tiny epsilon the
            // logarithms are huge, and `l - (top + ln Σ)` would lose the row's mass to rounding.
            let top = lt.iter().fold(f64::NEG_INFINITY, |x, &v| x.max(v));
            let lse = lt.iter().map(|&v| (v - top).exp()).sum::<f64>().ln();
            for (l, tv) in lt.iter_mut().zip(&mut t[row]) {
                *l = (*l - top) - lse + lp;
                let nv = l.exp();
                diff += (nv - *tv) * (nv - *tv);
                *tv = nv;
            }
        }
        if !diff.is_finite() {
            return Err(OtError::Numerical {
                stage: "entropic semi-relaxed GW",
                reason: format!(
                    "the plan became non-finite at iteration {}; rescale C1 and C2 or raise epsilon ({eps})",
                    it + 1
                ),
            });
        }
        if it % 10 == 0 {
            err = diff.sqrt();
        }
        it += 1;
    }
    s.cross(&t, &mut tmp, &mut a);
    let gw_term = relaxed.c0_1 + relaxed.quad(&col_sums(&t, n1, n2)) - dot(&t, &a);
    let (linear_term, value) = match &m {
        Some(m) => {
            let lin = dot(&t, m);
            (lin, alpha * gw_term + (1.0 - alpha) * lin)
        }
        None => (0.0, gw_term),
    };
    finish(value, linear_term, gw_term, t, n1, n2, it, err <= opts.tol)
}
