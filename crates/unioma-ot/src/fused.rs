//! Fused Gromov–Wasserstein (Vayer et al. 2019): structures and features together,
//! `FGW(T) = (1 - alpha) <M, T> + alpha GW(T)` over the couplings of `p` and `q`, by the same
//! conditional gradient as [`crate::gw`] (POT's `fused_gromov_wasserstein`). The feature cost
//! adds `(1 - alpha) M` to each LP's cost and `(1 - alpha) <M, G - T>` to the line search's
//! linear coefficient; the GW term's tracked products are unchanged.

use ndarray::{Array2, ArrayView1, ArrayView2};

use crate::error::{OtError, Result};
use crate::gw::{GwOptions, GwSolver, Objective, Structures};
use crate::linalg::dot;
use crate::loss::Loss;
use crate::validate;

/// Outcome of a fused GW solve.
#[derive(Debug, Clone, PartialEq)]
pub struct FusedGwResult {
    /// `(1 - alpha) <M, T> + alpha GW(T)` at the returned plan (POT's
    /// `fused_gromov_wasserstein2`).
    pub value: f64,
    /// `<M, T>`.
    pub linear_term: f64,
    /// `GW(T)`.
    pub gw_term: f64,
    /// The coupling, `n1×n2`.
    pub plan: Array2<f64>,
    /// Frank–Wolfe iterations run.
    pub iterations: usize,
    /// Whether a stopping tolerance was met before the iteration cap.
    pub converged: bool,
}

/// How structures of extreme magnitude are solved: divided by the power of two `s`
/// ([`validate::pow2_scale`]), which divides the GW term by `k` (`s²` for the square loss, `s`
/// for KL); a feature cost is divided by `k` too, so the plans are those of the unscaled
/// problem. `(1, 1)` in the safe range.
pub(crate) fn structure_scale(
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    loss: Loss,
) -> (f64, f64) {
    structure_scale_of(validate::max_abs([c1, c2]), loss)
}

/// [`structure_scale`] from the structures' largest magnitude `reach`.
pub(crate) fn structure_scale_of(reach: f64, loss: Loss) -> (f64, f64) {
    let s = validate::pow2_scale(reach);
    // Square losses whose terms themselves overflow are refused by the set-up, unscaled.
    if s == 1.0 || (loss == Loss::Square && !(reach * reach).is_finite()) {
        return (1.0, 1.0);
    }
    match loss {
        Loss::Square => (s, s * s),
        Loss::Kl => (s, s),
    }
}

/// `M / k` for the scaled problem of [`structure_scale`] (two divisions by `s` for the square
/// loss: `s²` itself may underflow).
pub(crate) fn scale_cost(m: &mut [f64], s: f64, loss: Loss) -> Result<()> {
    let steps = match loss {
        Loss::Square => 2,
        Loss::Kl => 1,
    };
    for _ in 0..steps {
        m.iter_mut().for_each(|v| *v /= s);
    }
    if m.iter().any(|v| !v.is_finite()) {
        return Err(OtError::Numerical {
            stage: "fused GW set-up",
            reason: format!(
                "M and the structures differ in scale beyond f64's range (structures divided by {s:e}); rescale M or C1 and C2"
            ),
        });
    }
    Ok(())
}

impl GwSolver {
    /// Solves `min_T (1 - alpha) <M, T> + alpha GW(T)` between `(C1, p)` and `(C2, q)`
    /// (uniform marginals when `None`), from `p qᵀ` or from `init`. `M` is `n1×n2` (rows of
    /// `C1` by rows of `C2`), `alpha` in `[0, 1]`: 1 is [`GwSolver::solve`], 0 the OT linear
    /// program on `M`.
    ///
    /// ```
    /// use ndarray::array;
    /// use unioma_ot::{GwOptions, GwSolver};
    /// let c = array![[0.0, 1.0], [1.0, 0.0]];
    /// // Both pairings fit the structures; the features choose the crossed one.
    /// let m = array![[1.0, 0.0], [0.0, 1.0]];
    /// let mut solver = GwSolver::new();
    /// let r = solver
    ///     .solve_fused(m.view(), c.view(), c.view(), None, None, 0.5, None, &GwOptions::default())
    ///     .unwrap();
    /// assert!(r.value.abs() < 1e-12 && (r.plan[[0, 1]] - 0.5).abs() < 1e-12);
    /// ```
    #[allow(clippy::too_many_arguments)]
    pub fn solve_fused(
        &mut self,
        m: ArrayView2<'_, f64>,
        c1: ArrayView2<'_, f64>,
        c2: ArrayView2<'_, f64>,
        p: Option<ArrayView1<'_, f64>>,
        q: Option<ArrayView1<'_, f64>>,
        alpha: f64,
        init: Option<ArrayView2<'_, f64>>,
        opts: &GwOptions,
    ) -> Result<FusedGwResult> {
        opts.check()?;
        validate::alpha(alpha)?;
        let (s, k) = structure_scale(c1, c2, opts.loss);
        let st = if s == 1.0 {
            Structures::from_views(c1, c2, p, q, opts.loss, opts.symmetry)?
        } else {
            let (a, b) = (c1.mapv(|v| v / s), c2.mapv(|v| v / s));
            Structures::from_views(a.view(), b.view(), p, q, opts.loss, opts.symmetry)?
        };
        let m_orig = validate::cost_matrix("M", m, st.n1, st.n2)?;
        let init = init.map(|t0| st.check_plan(t0)).transpose()?;
        let mut m_solve = m_orig.clone();
        if s != 1.0 {
            scale_cost(&mut m_solve, s, opts.loss)?;
        }
        // alpha = 1 is plain GW, on its own path (the same plan and value bit for bit).
        let obj = Objective {
            fused: (alpha < 1.0).then_some((&m_solve[..], alpha)),
            relaxed: None,
        };
        let r = self.run(&st, obj, init.as_deref(), None, opts);
        fused_result(r, k, &m_orig, alpha, st.n1, st.n2)
    }
}

/// The fused value `alpha GW + (1 - alpha) <M, T>` of a solve (its GW term times `k`, the
/// scale it was solved at) and the result; a value beyond f64's range is an error.
pub(crate) fn fused_result(
    r: crate::gw::CoreResult,
    k: f64,
    m: &[f64],
    alpha: f64,
    n1: usize,
    n2: usize,
) -> Result<FusedGwResult> {
    let gw_term = r.gw * k;
    let linear_term = dot(&r.plan, m);
    let value = alpha * gw_term + (1.0 - alpha) * linear_term;
    if !value.is_finite() {
        return Err(OtError::Numerical {
            stage: "fused GW",
            reason: format!(
                "the value is {value} (GW term {gw_term:e}, feature term {linear_term:e}); rescale M or C1 and C2"
            ),
        });
    }
    Ok(FusedGwResult {
        value,
        linear_term,
        gw_term,
        plan: Array2::from_shape_vec((n1, n2), r.plan).expect("n1×n2 plan"),
        iterations: r.iterations,
        converged: r.converged,
    })
}

/// Fused GW, `min_T (1 - alpha) <M, T> + alpha sum L(C1_ik, C2_jl) T_ij T_kl` over the
/// couplings of `p` and `q` (uniform when `None`), from `p qᵀ` (see [`GwSolver::solve_fused`];
/// POT's `fused_gromov_wasserstein` with its defaults).
///
/// ```
/// use ndarray::array;
/// use unioma_ot::{fused_gromov_wasserstein, GwOptions};
/// let c1 = array![[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]];
/// let c2 = c1.clone();
/// // Features that agree with the identity pairing: FGW is 0 at any alpha.
/// let m = array![[0.0, 1.0, 4.0], [1.0, 0.0, 1.0], [4.0, 1.0, 0.0]];
/// let r = fused_gromov_wasserstein(m.view(), c1.view(), c2.view(), None, None, 0.3, &GwOptions::default()).unwrap();
/// assert!(r.value.abs() < 1e-12);
/// ```
pub fn fused_gromov_wasserstein(
    m: ArrayView2<'_, f64>,
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    p: Option<ArrayView1<'_, f64>>,
    q: Option<ArrayView1<'_, f64>>,
    alpha: f64,
    opts: &GwOptions,
) -> Result<FusedGwResult> {
    fused_gromov_wasserstein_from(m, c1, c2, p, q, alpha, None, opts)
}

/// [`fused_gromov_wasserstein`] started from the coupling `init` (`p qᵀ` when `None`).
#[allow(clippy::too_many_arguments)]
pub fn fused_gromov_wasserstein_from(
    m: ArrayView2<'_, f64>,
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    p: Option<ArrayView1<'_, f64>>,
    q: Option<ArrayView1<'_, f64>>,
    alpha: f64,
    init: Option<ArrayView2<'_, f64>>,
    opts: &GwOptions,
) -> Result<FusedGwResult> {
    crate::gw::with_thread_solver(c1.nrows() * c2.nrows(), |solver| {
        solver.solve_fused(m, c1, c2, p, q, alpha, init, opts)
    })
}
