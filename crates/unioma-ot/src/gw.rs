//! Exact Gromov–Wasserstein by conditional gradient (Frank–Wolfe) with exact line search.
//!
//! The objective is `GW(T) = sum_{ijkl} L(C1_ik, C2_jl) T_ij T_kl`. With the separable loss
//! `L = f1(a) + f2(b) - h1(a) h2(b)` and fixed marginals it is `c0 - <T, A>` where
//! `A = H1 T H2ᵀ`. The solver tracks `A` instead of recomputing it: after the LP returns a
//! vertex `G`, one product `B = H1 G H2ᵀ` (a GEMM against a row-gathered `H2`, since `G` has at
//! most `n1 + n2 - 1` cells) gives both the exact line search and the update
//! `A <- (1 - tau) A + tau B`. POT spends four to six GEMMs per iteration on the same step.

use ndarray::{Array2, ArrayView1, ArrayView2};

use crate::error::{OtError, Result};
use crate::linalg::{
    dot, dot_map, gemm, gemm_at, gemm_bt, is_symmetric_rel, lanes_sum, matvec, matvec_t, transpose,
};
use crate::loss::Loss;
use crate::lp::{CouplingLp, SparsePlan, Start};
use crate::validate;

/// Whether the structure matrices are symmetric (which halves the work).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Symmetry {
    /// Test both matrices (`|C - Cᵀ| <= 1e-10` entrywise, as POT does).
    #[default]
    Auto,
    /// Assume both symmetric.
    #[cfg_attr(feature = "clap", value(name = "yes", alias = "symmetric"))]
    Symmetric,
    /// Treat as asymmetric.
    #[cfg_attr(feature = "clap", value(name = "no", alias = "asymmetric"))]
    Asymmetric,
}

impl std::str::FromStr for Symmetry {
    type Err = OtError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "auto" => Ok(Symmetry::Auto),
            "yes" | "true" | "symmetric" => Ok(Symmetry::Symmetric),
            "no" | "false" | "asymmetric" => Ok(Symmetry::Asymmetric),
            other => Err(OtError::InvalidOption {
                name: "symmetric",
                reason: format!("'{other}' is not one of auto, yes, no"),
            }),
        }
    }
}

/// Options of the conditional-gradient solver; defaults are POT's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GwOptions {
    /// Element loss.
    pub loss: Loss,
    /// Symmetry handling.
    pub symmetry: Symmetry,
    /// Iteration cap.
    pub max_iter: usize,
    /// Stop when `|Δ value| / |value|` falls below this.
    pub tol_rel: f64,
    /// Stop when `|Δ value|` falls below this.
    pub tol_abs: f64,
}

impl Default for GwOptions {
    fn default() -> Self {
        GwOptions {
            loss: Loss::Square,
            symmetry: Symmetry::Auto,
            max_iter: 10_000,
            tol_rel: 1e-9,
            tol_abs: 1e-9,
        }
    }
}

impl GwOptions {
    pub(crate) fn check(&self) -> Result<()> {
        for (name, v) in [("tol_rel", self.tol_rel), ("tol_abs", self.tol_abs)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(OtError::InvalidOption {
                    name,
                    reason: format!("must be finite and >= 0, got {v}"),
                });
            }
        }
        if self.max_iter == 0 {
            return Err(OtError::InvalidOption {
                name: "max_iter",
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}

/// Outcome of a GW solve.
#[derive(Debug, Clone, PartialEq)]
pub struct GwResult {
    /// `GW(T)` at the returned plan.
    pub value: f64,
    /// The coupling, `n1×n2`.
    pub plan: Array2<f64>,
    /// Frank–Wolfe (or outer) iterations run.
    pub iterations: usize,
    /// Whether a stopping tolerance was met before the iteration cap.
    pub converged: bool,
}

/// A validated GW problem in contiguous storage with the loss's `H2` (and transposes) ready.
#[derive(Debug, Clone)]
pub(crate) struct Structures {
    pub n1: usize,
    pub n2: usize,
    pub c1: Vec<f64>,
    pub p: Vec<f64>,
    pub q: Vec<f64>,
    pub symmetric: bool,
    /// `h2(C2)`.
    pub h2: Vec<f64>,
    /// `C1ᵀ` and `h2(C2)ᵀ`, kept only for asymmetric problems.
    pub c1t: Vec<f64>,
    pub h2t: Vec<f64>,
    /// `pᵀ f1(C1) p + qᵀ f2(C2) q`.
    pub c0: f64,
    /// Its second term, `qᵀ f2(C2) q`, kept for [`Structures::replace_c1`].
    pub c0_2: f64,
}

impl Structures {
    /// Validates views and builds the structures.
    pub(crate) fn from_views(
        c1: ArrayView2<'_, f64>,
        c2: ArrayView2<'_, f64>,
        p: Option<ArrayView1<'_, f64>>,
        q: Option<ArrayView1<'_, f64>>,
        loss: Loss,
        symmetry: Symmetry,
    ) -> Result<Self> {
        let (c1, n1) = validate::square_matrix("C1", c1)?;
        let (c2, n2) = validate::square_matrix("C2", c2)?;
        let p = validate::marginal("p", p, n1, "C1")?;
        let q = validate::marginal("q", q, n2, "C2")?;
        Self::new(c1, n1, c2, n2, p, q, loss, symmetry)
    }

    /// Builds from checked parts (finite, square, normalised marginals).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        c1: Vec<f64>,
        n1: usize,
        c2: Vec<f64>,
        n2: usize,
        p: Vec<f64>,
        q: Vec<f64>,
        loss: Loss,
        symmetry: Symmetry,
    ) -> Result<Self> {
        let symmetric = resolve_symmetry(
            symmetry,
            || is_symmetric_rel(&c1, n1),
            || is_symmetric_rel(&c2, n2),
        )?;
        Self::with_symmetry(c1, n1, c2, n2, p, q, loss, symmetric)
    }

    /// [`Self::new`] where the caller has established whether both structures are symmetric
    /// (a barycenter checks its start and inputs once for all of its problems).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn with_symmetry(
        c1: Vec<f64>,
        n1: usize,
        mut c2: Vec<f64>,
        n2: usize,
        p: Vec<f64>,
        q: Vec<f64>,
        loss: Loss,
        symmetric: bool,
    ) -> Result<Self> {
        loss.check_domain(&c1, n1, &c2, n2)?;
        let c0_2 = quad_form(&c2, n2, &q, |b| loss.f2(b));
        let c0 = quad_form(&c1, n1, &p, |a| loss.f1(a)) + c0_2;
        if !c0.is_finite() {
            return Err(constant_overflow());
        }
        // C2 itself is not kept: h2(C2) takes its storage.
        c2.iter_mut().for_each(|b| *b = loss.h2(*b));
        let h2 = c2;
        let (c1t, h2t) = if symmetric {
            (Vec::new(), Vec::new())
        } else {
            (transpose(&c1, n1, n1), transpose(&h2, n2, n2))
        };
        Ok(Structures {
            n1,
            n2,
            c1,
            p,
            q,
            symmetric,
            h2,
            c1t,
            h2t,
            c0,
            c0_2,
        })
    }

    /// The loss's domain check of a first structure `c1` (`n1 x n1`, marginal `p`) and its
    /// part `pᵀ f1(C1) p` of the constant: computed once when several problems take the same
    /// `C1` (a barycenter round's inputs), for [`Self::replace_c1`]. The caller keeps `c1` as
    /// symmetric as the problems it replaces into (a barycenter's update of symmetric inputs
    /// is symmetric to rounding).
    pub(crate) fn first_part(c1: &[f64], n1: usize, p: &[f64], loss: Loss) -> Result<f64> {
        loss.check_domain(c1, n1, &[], 0)?;
        Ok(quad_form(c1, n1, p, |a| loss.f1(a)))
    }

    /// The same problem with another first structure of the same size and marginal, whose
    /// [`Self::first_part`] is `c0_1`: a barycenter's rounds change `C` and keep every input's
    /// `h2(C2)`.
    pub(crate) fn replace_c1(&mut self, c1: &[f64], c0_1: f64) -> Result<()> {
        let n1 = self.n1;
        debug_assert_eq!(c1.len(), n1 * n1);
        let c0 = c0_1 + self.c0_2;
        if !c0.is_finite() {
            return Err(constant_overflow());
        }
        self.c1.copy_from_slice(c1);
        if !self.symmetric {
            self.c1t = transpose(c1, n1, n1);
        }
        self.c0 = c0;
        Ok(())
    }

    /// A user's start coupling as row-major storage: shape `n1×n2`, finite, non-negative, with
    /// marginals `p` and `q` to 1e-8.
    pub(crate) fn check_plan(&self, t0: ArrayView2<'_, f64>) -> Result<Vec<f64>> {
        if t0.dim() != (self.n1, self.n2) {
            return Err(OtError::InvalidOption {
                name: "init",
                reason: format!(
                    "plan has shape {:?}, expected ({}, {}) (C1 rows × C2 rows)",
                    t0.dim(),
                    self.n1,
                    self.n2
                ),
            });
        }
        let t0: Vec<f64> = t0.iter().copied().collect();
        validate::plan_marginals(&t0, &self.p, &self.q, 1e-8)?;
        Ok(t0)
    }

    /// `H1 X H2ᵀ` for a dense plan `x` (two GEMMs), into `out`; `tmp` is scratch.
    pub(crate) fn cross(&self, x: &[f64], tmp: &mut [f64], out: &mut [f64]) {
        let (n1, n2) = (self.n1, self.n2);
        gemm_bt(n1, n2, n2, 1.0, x, &self.h2, 0.0, tmp);
        gemm(n1, n1, n2, 1.0, &self.c1, tmp, 0.0, out);
    }

    /// `H1ᵀ X H2` (the adjoint cross term, asymmetric problems only).
    pub(crate) fn cross_adjoint(&self, x: &[f64], tmp: &mut [f64], out: &mut [f64]) {
        let (n1, n2) = (self.n1, self.n2);
        gemm(n1, n2, n2, 1.0, x, &self.h2, 0.0, tmp);
        gemm(n1, n1, n2, 1.0, &self.c1t, tmp, 0.0, out);
    }

    /// `GW(P_sigma / n)` in O(n²): `c0 - sum_ik C1_ik h2(C2)_{sigma(i) sigma(k)} / n²`.
    pub(crate) fn value_permutation(&self, sigma: &[usize]) -> f64 {
        let n = sigma.len();
        // Eight running sums: the gathers then overlap instead of waiting on one add chain.
        let mut acc = [0.0f64; 8];
        for i in 0..n {
            let row = &self.c1[i * n..(i + 1) * n];
            let h = &self.h2[sigma[i] * n..(sigma[i] + 1) * n];
            for (k, (c, &sk)) in row.iter().zip(sigma).enumerate() {
                acc[k % 8] += c * h[sk];
            }
        }
        self.c0 - lanes_sum(&acc) / (n * n) as f64
    }

    /// `GW(T)` for a dense plan, from scratch.
    pub(crate) fn value_dense(&self, t: &[f64]) -> f64 {
        let nn = self.n1 * self.n2;
        let mut tmp = vec![0.0; nn];
        let mut a = vec![0.0; nn];
        self.cross(t, &mut tmp, &mut a);
        self.c0 - dot(t, &a)
    }
}

/// `pᵀ f(M) p` for a row-major `n×n` matrix, without storing `f(M)`.
pub(crate) fn quad_form(m: &[f64], n: usize, p: &[f64], f: impl Fn(f64) -> f64 + Copy) -> f64 {
    let rows: Vec<f64> = (0..n)
        .map(|i| dot_map(&m[i * n..(i + 1) * n], p, f))
        .collect();
    dot(p, &rows)
}

/// Whether a problem is solved as symmetric, from whether each structure is (asked only as
/// needed): `Symmetric` checks both and names one that is not (the tracked products use
/// `H1 = H1ᵀ` and `H2 = H2ᵀ`: asserting symmetry of asymmetric data would make them
/// inconsistent), `Auto` takes both, `Asymmetric` neither.
pub(crate) fn resolve_symmetry(
    symmetry: Symmetry,
    c1: impl FnOnce() -> bool,
    c2: impl FnOnce() -> bool,
) -> Result<bool> {
    match symmetry {
        Symmetry::Symmetric => {
            if !c1() {
                return Err(not_symmetric("C1"));
            }
            if !c2() {
                return Err(not_symmetric("C2"));
            }
            Ok(true)
        }
        Symmetry::Asymmetric => Ok(false),
        Symmetry::Auto => Ok(c1() && c2()),
    }
}

/// A structure declared symmetric that is not.
fn not_symmetric(name: &str) -> OtError {
    OtError::InvalidOption {
        name: "symmetric",
        reason: format!("{name} is not symmetric; use auto or no"),
    }
}

/// The constant `pᵀ f1(C1) p + qᵀ f2(C2) q` beyond f64's range.
fn constant_overflow() -> OtError {
    OtError::Numerical {
        stage: "GW set-up",
        reason: "the loss of the entries overflows f64; rescale C1 and C2 (the square-loss GW scales with the square of the entries)".into(),
    }
}

/// The minimiser of `a x² + b x` on `[0, 1]` (POT's `solve_1d_linesearch_quad`).
pub(crate) fn line_search_quad(a: f64, b: f64) -> f64 {
    if a > 0.0 {
        (-b / (2.0 * a)).clamp(0.0, 1.0)
    } else if a + b < 0.0 {
        1.0
    } else {
        0.0
    }
}

/// How a problem's `C1` moved since a solver's last solve (see
/// [`GwSolver::solve_prepared_after`]): the previous `C1` and how many entries differ.
#[derive(Debug, Clone, Copy)]
pub(crate) struct C1Shift<'a> {
    pub old_c1: &'a [f64],
    pub changed: usize,
}

/// Raw result of a solve on prepared structures.
#[derive(Debug, Clone)]
pub(crate) struct CoreResult {
    pub value: f64,
    pub plan: Vec<f64>,
    pub iterations: usize,
    pub converged: bool,
    /// The plan as a permutation (`plan = P_sigma / n`), when it is one.
    pub sigma: Option<Vec<usize>>,
    /// The (semi-relaxed) GW term `GW(T)` alone (`value` without `M`).
    pub gw: f64,
}

/// What the conditional gradient minimises: `(1 - alpha) <M, T> + alpha GW(T)` over the
/// couplings of `p` and `q`, or over the plans whose rows sum to `p` alone (semi-relaxed: the
/// GW term then counts the plan's own column sums). Plain GW is neither.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Objective<'a> {
    /// `M` (`n1 x n2`, row-major) and `alpha`, for `0 <= alpha < 1`.
    pub fused: Option<(&'a [f64], f64)>,
    /// The semi-relaxed problem's parts.
    pub relaxed: Option<&'a Relaxed>,
}

/// The parts of the semi-relaxed GW term `pᵀ f1(C1) p + q_Tᵀ f2(C2) q_T - <T, H1 T H2ᵀ>` that
/// [`Structures`] does not hold (its `q` is only the start's second marginal there).
#[derive(Debug, Clone)]
pub(crate) struct Relaxed {
    /// `f2(C2)`, row-major `n2 x n2`.
    pub f2: Vec<f64>,
    /// `pᵀ f1(C1) p`.
    pub c0_1: f64,
}

impl Relaxed {
    /// `(F2 + F2ᵀ) q` (twice `F2 q` when symmetric).
    pub(crate) fn grad(&self, q: &[f64], symmetric: bool) -> Vec<f64> {
        let n2 = q.len();
        let mut g = matvec(&self.f2, n2, n2, q);
        if symmetric {
            g.iter_mut().for_each(|v| *v *= 2.0);
        } else {
            let gt = matvec_t(&self.f2, n2, n2, q);
            g.iter_mut().zip(&gt).for_each(|(v, w)| *v += w);
        }
        g
    }

    /// `qᵀ F2 q`.
    pub(crate) fn quad(&self, q: &[f64]) -> f64 {
        let n2 = q.len();
        dot(q, &matvec(&self.f2, n2, n2, q))
    }
}

/// The semi-relaxed linear step: each row's mass on its cheapest column (the first of ties).
fn row_argmin(p: &[f64], cost: &[f64], n2: usize) -> SparsePlan {
    let cells = p
        .iter()
        .enumerate()
        .map(|(i, &pi)| {
            let row = &cost[i * n2..(i + 1) * n2];
            let mut best = 0;
            for (j, &c) in row.iter().enumerate().skip(1) {
                if c < row[best] {
                    best = j;
                }
            }
            (i, best, pi)
        })
        .collect();
    SparsePlan {
        n1: p.len(),
        n2,
        cells,
    }
}

/// Column sums of a dense row-major `n1 x n2` plan.
pub(crate) fn col_sums(t: &[f64], n1: usize, n2: usize) -> Vec<f64> {
    let mut q = vec![0.0; n2];
    for row in t.chunks_exact(n2).take(n1) {
        q.iter_mut().zip(row).for_each(|(a, v)| *a += v);
    }
    q
}

/// Column sums of a plan given by its cells.
fn cell_col_sums(cells: &[(usize, usize, f64)], n2: usize) -> Vec<f64> {
    let mut q = vec![0.0; n2];
    for &(_, j, f) in cells {
        q[j] += f;
    }
    q
}

/// A conditional-gradient GW solver that owns its scratch space and warm LP state, for reuse
/// across many solves (one per thread in batches).
///
/// ```
/// use ndarray::array;
/// use unioma_ot::{GwOptions, GwSolver};
/// let c = array![[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]];
/// let mut solver = GwSolver::new();
/// let r = solver.solve(c.view(), c.view(), None, None, None, &GwOptions::default()).unwrap();
/// assert!(r.value.abs() < 1e-12 && r.converged);
/// ```
#[derive(Debug, Default, Clone)]
pub struct GwSolver {
    lp: CouplingLp,
    a: Vec<f64>,
    ap: Vec<f64>,
    b: Vec<f64>,
    bp: Vec<f64>,
    y: Vec<f64>,
    cost: Vec<f64>,
    /// Row-sorted cells of the last LP vertex, whose product `B` holds.
    prev_vertex: Option<Vec<(usize, usize, f64)>>,
    dy: Vec<f64>,
    lr: Vec<f64>,
    /// Symmetric problems after a full step: `A = B`, only `b` is current (no n² copy).
    a_in_b: bool,
    /// `b` was updated in place by `-lr · dy` while `a_in_b`: the old `A` is `b + lr · dy`.
    a_lost: bool,
}

impl GwSolver {
    /// A solver with empty scratch.
    pub fn new() -> Self {
        Self::default()
    }

    /// Solves `min_T GW(T)` between `(C1, p)` and `(C2, q)` (uniform marginals when `None`),
    /// from `p qᵀ` or from `init`.
    pub fn solve(
        &mut self,
        c1: ArrayView2<'_, f64>,
        c2: ArrayView2<'_, f64>,
        p: Option<ArrayView1<'_, f64>>,
        q: Option<ArrayView1<'_, f64>>,
        init: Option<ArrayView2<'_, f64>>,
        opts: &GwOptions,
    ) -> Result<GwResult> {
        opts.check()?;
        // Entries of extreme magnitude: solve (C1/s, C2/s) for a power of two s, whose optimal
        // plans are those of (C1, C2); the value scales by s² (square loss) or s (KL). Square
        // losses whose terms themselves overflow (entries beyond about 1.3e154) are refused
        // below, as before: their value is not representable.
        let reach = validate::max_abs([c1, c2]);
        let scale = validate::pow2_scale(reach);
        if scale != 1.0 && (opts.loss == Loss::Kl || (reach * reach).is_finite()) {
            let (a, b) = (c1.mapv(|v| v / scale), c2.mapv(|v| v / scale));
            let mut r = self.solve(a.view(), b.view(), p, q, init, opts)?;
            let scaled = r.value;
            r.value = match opts.loss {
                Loss::Square => scaled * scale * scale,
                Loss::Kl => scaled * scale,
            };
            if !r.value.is_finite() {
                return Err(OtError::Numerical {
                    stage: "GW",
                    reason: format!(
                        "the value ({scaled:e} at entries divided by {scale:e}) exceeds f64's range once scaled back; rescale C1 and C2 (the square-loss GW scales with the square of the entries)"
                    ),
                });
            }
            return Ok(r);
        }
        let s = Structures::from_views(c1, c2, p, q, opts.loss, opts.symmetry)?;
        let init = init.map(|t0| s.check_plan(t0)).transpose()?;
        let r = self.solve_prepared(&s, init.as_deref(), opts);
        if !r.value.is_finite() {
            return Err(OtError::Numerical {
                stage: "GW",
                reason: format!("the value is {}; rescale C1 and C2", r.value),
            });
        }
        Ok(GwResult {
            value: r.value,
            plan: Array2::from_shape_vec((s.n1, s.n2), r.plan).expect("n1×n2 plan"),
            iterations: r.iterations,
            converged: r.converged,
        })
    }

    /// Frank–Wolfe on validated structures.
    pub(crate) fn solve_prepared(
        &mut self,
        s: &Structures,
        init: Option<&[f64]>,
        opts: &GwOptions,
    ) -> CoreResult {
        self.solve_prepared_after(s, init, None, opts)
    }

    /// [`Self::solve_prepared`] where `shift` may say how `s` differs from this solver's last
    /// problem: only in `C1`. A start at that solve's last LP vertex then updates its cross
    /// term by `ΔC1 · G H2` in O(changed entries · n2) instead of a GEMM: a barycenter's next
    /// round, whose `C` moved only in the rows and columns of the few points whose couplings
    /// moved.
    pub(crate) fn solve_prepared_after(
        &mut self,
        s: &Structures,
        init: Option<&[f64]>,
        shift: Option<C1Shift<'_>>,
        opts: &GwOptions,
    ) -> CoreResult {
        self.run(s, Objective::default(), init, shift, opts)
    }

    /// Frank–Wolfe on `obj` (see [`Objective`]): one loop for plain, fused and semi-relaxed GW.
    /// The fused term and the semi-relaxed marginal term add to the LP cost and to the step's
    /// quadratic; the tracked cross terms are the same.
    pub(crate) fn run(
        &mut self,
        s: &Structures,
        obj: Objective<'_>,
        init: Option<&[f64]>,
        shift: Option<C1Shift<'_>>,
        opts: &GwOptions,
    ) -> CoreResult {
        let (n1, n2) = (s.n1, s.n2);
        // Plain GW keeps its halved symmetric cost and its rank-one first LP.
        let plain = obj.fused.is_none() && obj.relaxed.is_none();
        let alpha = obj.fused.map_or(1.0, |(_, a)| a);
        let nn = n1 * n2;
        let last_vertex = self.prev_vertex.take();
        let had_state = self.b.len() == nn;
        self.a_in_b = false;
        self.a_lost = false;
        // Every buffer is written before it is read: only the length matters.
        for buf in [&mut self.a, &mut self.b, &mut self.y] {
            ensure_len(buf, nn);
        }
        if !s.symmetric {
            for buf in [&mut self.ap, &mut self.bp] {
                ensure_len(buf, nn);
            }
        }
        if !s.symmetric || !plain {
            ensure_len(&mut self.cost, nn);
        }
        // Start plan and its cross terms. At p qᵀ they are rank one: no GEMM. The buffers hold
        // the cross terms negated (`a = -A`, `b = -B`): `a` is then the LP cost as it stands.
        let mut t: Vec<f64>;
        let mut rank_one: Option<(Vec<f64>, Vec<f64>)> = None;
        let mut start_cells = None;
        match init {
            None => {
                t = vec![0.0; nn];
                for i in 0..n1 {
                    for j in 0..n2 {
                        t[i * n2 + j] = s.p[i] * s.q[j];
                    }
                }
                let x = matvec(&s.c1, n1, n1, &s.p);
                let yv = matvec(&s.h2, n2, n2, &s.q);
                outer_into(-1.0, &x, &yv, &mut self.a);
                if s.symmetric {
                    if plain {
                        rank_one = Some((x, yv));
                    }
                } else {
                    let xt = matvec_t(&s.c1, n1, n1, &s.p);
                    let yt = matvec_t(&s.h2, n2, n2, &s.q);
                    outer_into(-1.0, &xt, &yt, &mut self.ap);
                }
            }
            Some(t0) => {
                t = t0.to_vec();
                if let Some(cells) = sparse_cells(&t, n2, n1 + n2) {
                    // A vertex start (a pairing, the last barycenter round's plan): its cross
                    // term is a row gather and one GEMM, and it becomes the LP's previous
                    // vertex, so a first LP that returns it again costs no product at all.
                    start_cells = Some(cells.clone());
                    match shift {
                        Some(shift)
                            if s.symmetric
                                && had_state
                                && shift.changed * 8 <= nn
                                && last_vertex.as_ref() == Some(&cells) =>
                        {
                            self.shift_at_vertex(s, shift, cells)
                        }
                        _ => self.start_at_vertex(s, cells),
                    }
                } else {
                    s.cross(&t, &mut self.y, &mut self.a);
                    self.a.iter_mut().for_each(|v| *v = -*v);
                    if !s.symmetric {
                        s.cross_adjoint(&t, &mut self.y, &mut self.ap);
                        self.ap.iter_mut().for_each(|v| *v = -*v);
                    }
                }
            }
        }
        // While T is an LP vertex (every full step, a sparse start), it is kept as its cells
        // and the dense `t` may be stale: inner products with T are then O(cells), not O(n1 n2).
        let mut t_vertex: Option<Vec<(usize, usize, f64)>> = start_cells;
        let inner = |t: &[f64], vertex: &Option<Vec<(usize, usize, f64)>>, x: &[f64]| match vertex {
            Some(cells) => cells.iter().map(|&(i, j, f)| f * x[i * n2 + j]).sum(),
            None => dot(t, x),
        };
        // Semi-relaxed: the plan's column sums `q_t`, and the marginal term's gradient
        // `(F2 + F2ᵀ) q_t` (a row vector added to every row of the cost).
        let mut q_t: Vec<f64> = match (obj.relaxed, init) {
            (None, _) => Vec::new(),
            (Some(_), None) => s.q.clone(),
            (Some(_), Some(t0)) => col_sums(t0, n1, n2),
        };
        let base = |q_t: &[f64]| match obj.relaxed {
            Some(r) => r.c0_1 + r.quad(q_t),
            None => s.c0,
        };
        // `<M, T>`, tracked like the value; recomputed at the end.
        let mut mt = match obj.fused {
            Some((m, _)) => inner(&t, &t_vertex, m),
            None => 0.0,
        };
        let mut value = if plain {
            s.c0 + inner(&t, &t_vertex, self.a_cur())
        } else {
            let gw = base(&q_t) + inner(&t, &t_vertex, self.a_cur());
            alpha * gw + (1.0 - alpha) * mt
        };
        let mut converged = false;
        let mut it = 0;
        let warm_first = init.is_some();
        while it < opts.max_iter {
            it += 1;
            let fq = obj.relaxed.map(|r| r.grad(&q_t, s.symmetric));
            if !plain {
                self.full_cost(s, obj, fq.as_deref());
            }
            let g = match (rank_one.take(), obj.relaxed) {
                (Some((x, yv)), _) => self.lp.solve_rank_one(&s.p, &s.q, &x, &yv),
                (None, Some(_)) => row_argmin(&s.p, &self.cost, n2),
                (None, None) => {
                    let cost = if !plain {
                        &self.cost
                    } else if s.symmetric {
                        if self.a_in_b {
                            &self.b
                        } else {
                            &self.a
                        }
                    } else {
                        for ((c, a), ap) in self.cost.iter_mut().zip(&self.a).zip(&self.ap) {
                            *c = a + ap;
                        }
                        &self.cost
                    };
                    // Within one FW sequence the cost moves by a step: re-price. The first LP
                    // of a warm-started solve (a barycenter's next outer iteration) has a
                    // different structure matrix: keep the duals as they are.
                    let start = if it > 1 {
                        Start::Repriced
                    } else if warm_first {
                        Start::Duals
                    } else {
                        Start::Cold
                    };
                    self.lp.solve(&s.p, &s.q, cost, start)
                }
            };
            let ta = -inner(&t, &t_vertex, self.a_cur());
            let ga = -g.inner(self.a_cur());
            self.vertex_cross(s, &g);
            let tb = -inner(&t, &t_vertex, &self.b);
            let gb = -g.inner(&self.b);
            // cross(tau) = <T + tau D, A + tau (B - A)>, D = G - T.
            let quad = (gb - ga) - (tb - ta);
            let lin = (ga - ta) + (tb - ta);
            // The objective moves by `step_a tau² + step_b tau`.
            let (mut step_a, mut step_b) = (-quad, -lin);
            let mut q_g = Vec::new();
            if let (Some(r), Some(fq)) = (obj.relaxed, &fq) {
                // q(tau) = q_t + tau q_d adds `q_dᵀ F2 q_d tau² + q_dᵀ (F2 + F2ᵀ) q_t tau`.
                q_g = cell_col_sums(&g.cells, n2);
                let q_d: Vec<f64> = q_g.iter().zip(&q_t).map(|(a, b)| a - b).collect();
                step_a += r.quad(&q_d);
                step_b += dot(&q_d, fq);
            }
            let mut mg = 0.0;
            if let Some((m, _)) = obj.fused {
                mg = g.inner(m);
                step_a *= alpha;
                step_b = alpha * step_b + (1.0 - alpha) * (mg - mt);
            }
            let tau = line_search_quad(step_a, step_b);
            if tau == 1.0 {
                t_vertex = Some(g.cells);
                if s.symmetric {
                    self.a_in_b = true;
                    self.a_lost = false;
                } else {
                    self.a.copy_from_slice(&self.b);
                    self.ap.copy_from_slice(&self.bp);
                }
            } else {
                self.restore_a(n1, n2);
                if tau > 0.0 {
                    if let Some(cells) = t_vertex.take() {
                        scatter(&cells, n2, &mut t);
                    }
                    let keep = 1.0 - tau;
                    t.iter_mut().for_each(|v| *v *= keep);
                    for &(i, j, f) in &g.cells {
                        t[i * n2 + j] += tau * f;
                    }
                    blend(&mut self.a, &self.b, tau);
                    if !s.symmetric {
                        blend(&mut self.ap, &self.bp, tau);
                    }
                }
            }
            if tau > 0.0 {
                if obj.relaxed.is_some() {
                    blend(&mut q_t, &q_g, tau);
                }
                mt += tau * (mg - mt);
            }
            let new_value = value + step_a * tau * tau + step_b * tau;
            let delta = (new_value - value).abs();
            value = new_value;
            let rel = if value != 0.0 {
                delta / value.abs()
            } else {
                f64::NAN
            };
            if rel < opts.tol_rel || delta < opts.tol_abs {
                converged = true;
                break;
            }
        }
        // A vertex from the assignment LP is its permutation already: no O(n²) search.
        let mut sigma = None;
        if let Some(cells) = t_vertex.take() {
            scatter(&cells, n2, &mut t);
            sigma = vertex_permutation(&cells, n1, n2);
        }
        // Tracked terms carry round-off from blends and rank updates: report the plan's exact
        // value (O(n²) for a permutation).
        let gw = match obj.relaxed {
            Some(r) => {
                // Its column sums are not `s.q`: no permutation shortcut.
                sigma = None;
                let q = col_sums(&t, n1, n2);
                let (mut tmp, mut a) = (vec![0.0; n1 * n2], vec![0.0; n1 * n2]);
                s.cross(&t, &mut tmp, &mut a);
                r.c0_1 + r.quad(&q) - dot(&t, &a)
            }
            None => {
                sigma = sigma.or_else(|| crate::grad::plan_permutation(&t, n1, n2));
                match &sigma {
                    Some(sigma) => s.value_permutation(sigma),
                    None => s.value_dense(&t),
                }
            }
        };
        value = match obj.fused {
            Some((m, _)) => alpha * gw + (1.0 - alpha) * dot(&t, m),
            None => gw,
        };
        CoreResult {
            value,
            plan: t,
            iterations: it,
            converged,
            sigma,
            gw,
        }
    }

    /// The LP cost of a fused or semi-relaxed objective into `cost`: the GW term's gradient
    /// `-(A + A')` (the plain solver's cost is half of it when symmetric), plus the
    /// semi-relaxed row term `fq = (F2 + F2ᵀ) q_t` on every row, weighted by `alpha` and plus
    /// `(1 - alpha) M` when fused.
    fn full_cost(&mut self, s: &Structures, obj: Objective<'_>, fq: Option<&[f64]>) {
        let n2 = s.n2;
        // The buffers hold `-A` (and `-A'`); symmetric problems have `A' = A`.
        let a = if self.a_in_b { &self.b } else { &self.a };
        if s.symmetric {
            self.cost.iter_mut().zip(a).for_each(|(c, x)| *c = 2.0 * x);
        } else {
            self.cost
                .iter_mut()
                .zip(a.iter().zip(&self.ap))
                .for_each(|(c, (x, y))| *c = x + y);
        }
        if let Some(fq) = fq {
            for row in self.cost.chunks_exact_mut(n2) {
                row.iter_mut().zip(fq).for_each(|(c, f)| *c += f);
            }
        }
        if let Some((m, alpha)) = obj.fused {
            let keep = 1.0 - alpha;
            self.cost
                .iter_mut()
                .zip(m)
                .for_each(|(c, x)| *c = keep * x + alpha * *c);
        }
    }

    /// `-A` (and `-A'`) of a sparse start plan, held as the previous vertex with `A = B`.
    fn start_at_vertex(&mut self, s: &Structures, cells: Vec<(usize, usize, f64)>) {
        let (n1, n2) = (s.n1, s.n2);
        let h2_cols = if s.symmetric { &s.h2 } else { &s.h2t };
        gather_rows(&cells, h2_cols, n2, &mut self.y);
        gemm(n1, n1, n2, -1.0, &s.c1, &self.y, 0.0, &mut self.b);
        if s.symmetric {
            self.a_in_b = true;
        } else {
            gather_rows(&cells, &s.h2, n2, &mut self.y);
            gemm(n1, n1, n2, -1.0, &s.c1t, &self.y, 0.0, &mut self.bp);
            self.a.copy_from_slice(&self.b);
            self.ap.copy_from_slice(&self.bp);
        }
        self.prev_vertex = Some(cells);
    }

    /// `b -= (C1 - old C1) · G H2` for the vertex `G` whose `-C1_old G H2` `b` holds (symmetric
    /// problems), which then stands as the start's `-A = -B`: one row update per changed entry.
    fn shift_at_vertex(
        &mut self,
        s: &Structures,
        shift: C1Shift<'_>,
        cells: Vec<(usize, usize, f64)>,
    ) {
        let (n1, n2) = (s.n1, s.n2);
        gather_rows(&cells, &s.h2, n2, &mut self.y);
        for i in 0..n1 {
            let new = &s.c1[i * n1..(i + 1) * n1];
            let old = &shift.old_c1[i * n1..(i + 1) * n1];
            let out = &mut self.b[i * n2..(i + 1) * n2];
            for (k, (x, x0)) in new.iter().zip(old).enumerate() {
                let d = x - x0;
                if d != 0.0 {
                    for (o, y) in out.iter_mut().zip(&self.y[k * n2..(k + 1) * n2]) {
                        *o -= d * y;
                    }
                }
            }
        }
        self.a_in_b = true;
        self.prev_vertex = Some(cells);
    }

    /// The current `-A`.
    fn a_cur(&self) -> &[f64] {
        if self.a_in_b {
            &self.b
        } else {
            &self.a
        }
    }

    /// Makes `a` hold the current `-A` again after a step with `a_in_b`: a copy of `b`, plus
    /// the last rank update undone when it was applied in place.
    fn restore_a(&mut self, n1: usize, n2: usize) {
        if !self.a_in_b {
            return;
        }
        self.a.copy_from_slice(&self.b);
        if self.a_lost {
            let m = self.lr.len() / n1;
            gemm_at(n1, m, n2, 1.0, &self.lr, &self.dy, 1.0, &mut self.a);
        }
        self.a_in_b = false;
        self.a_lost = false;
    }

    /// `b = -H1 G H2ᵀ` (and `b' = -H1ᵀ G H2`) for a sparse vertex `G`. When `G` differs from
    /// the previous vertex in few rows `R`, `B` is updated by a rank-`|R|` product instead
    /// (consecutive LP solutions usually differ in a fraction of the rows).
    fn vertex_cross(&mut self, s: &Structures, g: &SparsePlan) {
        let (n1, n2) = (s.n1, s.n2);
        let h2_cols = if s.symmetric { &s.h2 } else { &s.h2t };
        let mut cells = g.cells.clone();
        cells.sort_unstable_by_key(|&(i, j, _)| (i, j));
        if let Some(prev) = self.prev_vertex.take() {
            let rows = changed_rows(&prev, &cells, n1);
            if rows.len() * 2 <= n1 {
                if !rows.is_empty() {
                    let m = rows.len();
                    self.a_lost = self.a_in_b;
                    // Column i of H1 is row i of H1ᵀ; for symmetric problems H1ᵀ = H1.
                    let h1t = if s.symmetric { &s.c1 } else { &s.c1t };
                    self.rank_update(&rows, &prev, &cells, h1t, n1, h2_cols, n2, m, false);
                    if !s.symmetric {
                        self.rank_update(&rows, &prev, &cells, &s.c1, n1, &s.h2, n2, m, true);
                    }
                }
                self.prev_vertex = Some(cells);
                return;
            }
        }
        gather_rows(&cells, h2_cols, n2, &mut self.y);
        if self.a_in_b {
            // `b` is the current `-A`: write the new product into the spare `a` and swap.
            gemm(n1, n1, n2, -1.0, &s.c1, &self.y, 0.0, &mut self.a);
            std::mem::swap(&mut self.a, &mut self.b);
            self.a_in_b = false;
            self.a_lost = false;
        } else {
            gemm(n1, n1, n2, -1.0, &s.c1, &self.y, 0.0, &mut self.b);
        }
        if !s.symmetric {
            gather_rows(&cells, &s.h2, n2, &mut self.y);
            gemm(n1, n1, n2, -1.0, &s.c1t, &self.y, 0.0, &mut self.bp);
        }
        self.prev_vertex = Some(cells);
    }

    /// `out -= L[:, R] · (ΔG H)[R, :]` where `lt` holds `Lᵀ` row-major, `h` the rows that
    /// cells pick, and `ΔG = new - prev` on rows `R`. Writes `B` (or `B'` when `adjoint`).
    #[allow(clippy::too_many_arguments)]
    fn rank_update(
        &mut self,
        rows: &[usize],
        prev: &[(usize, usize, f64)],
        new: &[(usize, usize, f64)],
        lt: &[f64],
        n1: usize,
        h: &[f64],
        n2: usize,
        m: usize,
        adjoint: bool,
    ) {
        self.dy.clear();
        self.dy.resize(m * n2, 0.0);
        // Rows R of Lᵀ, contiguous: the GEMM reads them transposed as L[:, R].
        self.lr.clear();
        for (r, &i) in rows.iter().enumerate() {
            let dst = &mut self.dy[r * n2..(r + 1) * n2];
            for (cells, sign) in [(new, 1.0), (prev, -1.0)] {
                for &(_, j, f) in row_cells(cells, i) {
                    let w = sign * f;
                    for (d, x) in dst.iter_mut().zip(&h[j * n2..(j + 1) * n2]) {
                        *d += w * x;
                    }
                }
            }
            self.lr.extend_from_slice(&lt[i * n1..(i + 1) * n1]);
        }
        let out = if adjoint { &mut self.bp } else { &mut self.b };
        gemm_at(n1, m, n2, -1.0, &self.lr, &self.dy, 1.0, out);
    }
}

/// The cells of row `i` in a row-sorted cell list.
fn row_cells(cells: &[(usize, usize, f64)], i: usize) -> &[(usize, usize, f64)] {
    let lo = cells.partition_point(|c| c.0 < i);
    let hi = cells.partition_point(|c| c.0 <= i);
    &cells[lo..hi]
}

/// Rows whose cells differ between two row-sorted cell lists.
fn changed_rows(a: &[(usize, usize, f64)], b: &[(usize, usize, f64)], n1: usize) -> Vec<usize> {
    let (mut x, mut y) = (0, 0);
    let mut rows = Vec::new();
    for i in 0..n1 {
        let xa = x;
        while x < a.len() && a[x].0 == i {
            x += 1;
        }
        let yb = y;
        while y < b.len() && b[y].0 == i {
            y += 1;
        }
        if a[xa..x] != b[yb..y] {
            rows.push(i);
        }
    }
    rows
}

/// The permutation of a vertex whose cells are one per row and column, each of mass `1/n`
/// (what [`crate::grad::plan_permutation`] accepts).
fn vertex_permutation(cells: &[(usize, usize, f64)], n1: usize, n2: usize) -> Option<Vec<usize>> {
    if n1 != n2 || cells.len() != n1 {
        return None;
    }
    let m = 1.0 / n1 as f64;
    let mut sigma = vec![usize::MAX; n1];
    let mut seen = vec![false; n2];
    for &(i, j, f) in cells {
        if sigma[i] != usize::MAX || seen[j] || (f - m).abs() > 1e-15 {
            return None;
        }
        sigma[i] = j;
        seen[j] = true;
    }
    Some(sigma)
}

/// `t = G` (dense, row-major with `n2` columns) for a vertex given by its cells.
fn scatter(cells: &[(usize, usize, f64)], n2: usize, t: &mut [f64]) {
    t.iter_mut().for_each(|v| *v = 0.0);
    for &(i, j, f) in cells {
        t[i * n2 + j] = f;
    }
}

/// The non-zero cells `(row, column, mass)` of a row-major plan with `n2` columns, row-sorted,
/// when it has at most `limit` of them (`n1 + n2`: as many as an LP vertex can); `None` for a
/// denser plan.
pub(crate) fn sparse_cells(t: &[f64], n2: usize, limit: usize) -> Option<Vec<(usize, usize, f64)>> {
    let mut cells = Vec::with_capacity(limit.min(t.len()));
    for (k, &v) in t.iter().enumerate() {
        if v != 0.0 {
            if cells.len() == limit {
                return None;
            }
            cells.push((k / n2, k % n2, v));
        }
    }
    Some(cells)
}

/// `out = G · m` for sparse `G` (n1×n2) given by its cells and row-major `m` (n2×n2).
fn gather_rows(cells: &[(usize, usize, f64)], m: &[f64], n2: usize, out: &mut [f64]) {
    out.iter_mut().for_each(|v| *v = 0.0);
    for &(i, j, f) in cells {
        let src = &m[j * n2..(j + 1) * n2];
        let dst = &mut out[i * n2..(i + 1) * n2];
        for (d, s) in dst.iter_mut().zip(src) {
            *d += f * s;
        }
    }
}

/// `out = scale · x yᵀ`.
fn outer_into(scale: f64, x: &[f64], y: &[f64], out: &mut [f64]) {
    let n2 = y.len();
    for (i, &xi) in x.iter().enumerate() {
        let xi = scale * xi;
        for (o, &yj) in out[i * n2..(i + 1) * n2].iter_mut().zip(y) {
            *o = xi * yj;
        }
    }
}

/// Resizes `buf` to `n` without clearing kept contents (fresh space is zeroed).
fn ensure_len(buf: &mut Vec<f64>, n: usize) {
    if buf.len() != n {
        if buf.capacity() < n {
            *buf = vec![0.0; n];
        } else {
            buf.resize(n, 0.0);
        }
    }
}

/// `a <- (1 - tau) a + tau b`.
fn blend(a: &mut [f64], b: &[f64], tau: f64) {
    let keep = 1.0 - tau;
    for (x, y) in a.iter_mut().zip(b) {
        *x = keep * *x + tau * y;
    }
}

/// Problems up to this many plan cells (256 × 256) keep their solver's scratch for the
/// thread's next one-shot call: about 2 MiB per thread at most. Allocation only matters for
/// small problems; larger ones get a fresh solver.
const ONE_SHOT_KEEP_CELLS: usize = 1 << 16;

/// One-shot exact GW (see [`GwSolver::solve`]). Each thread reuses one solver's scratch
/// across calls of up to 2^16 plan cells (the result does not depend on earlier calls: a solve
/// from `p qᵀ` starts its LP cold).
///
/// ```
/// use ndarray::array;
/// let c1 = array![[0.0, 1.0], [1.0, 0.0]];
/// let c2 = array![[0.0, 2.0], [2.0, 0.0]];
/// let r = unioma_ot::gromov_wasserstein(c1.view(), c2.view(), None, None, &Default::default()).unwrap();
/// // Every coupling pairs the off-diagonal 1 against the off-diagonal 2.
/// assert!((r.value - 0.5).abs() < 1e-12);
/// ```
pub fn gromov_wasserstein(
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    p: Option<ArrayView1<'_, f64>>,
    q: Option<ArrayView1<'_, f64>>,
    opts: &GwOptions,
) -> Result<GwResult> {
    gromov_wasserstein_from(c1, c2, p, q, None, opts)
}

/// [`gromov_wasserstein`] started from the coupling `init` (`p qᵀ` when `None`), with the same
/// per-thread reuse of the solver's scratch.
pub fn gromov_wasserstein_from(
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    p: Option<ArrayView1<'_, f64>>,
    q: Option<ArrayView1<'_, f64>>,
    init: Option<ArrayView2<'_, f64>>,
    opts: &GwOptions,
) -> Result<GwResult> {
    with_thread_solver(c1.nrows() * c2.nrows(), |solver| {
        solver.solve(c1, c2, p, q, init, opts)
    })
}

/// Runs `f` on this thread's kept solver for problems up to [`ONE_SHOT_KEEP_CELLS`] plan
/// cells, on a fresh one beyond (the one-shot functions of every problem kind share it).
pub(crate) fn with_thread_solver<R>(cells: usize, f: impl FnOnce(&mut GwSolver) -> R) -> R {
    thread_local! {
        static SOLVER: std::cell::RefCell<GwSolver> = std::cell::RefCell::new(GwSolver::new());
    }
    if cells > ONE_SHOT_KEEP_CELLS {
        return f(&mut GwSolver::new());
    }
    SOLVER.with(|cell| match cell.try_borrow_mut() {
        Ok(mut solver) => f(&mut solver),
        // Re-entered from inside a solve (not done today): use a fresh solver.
        Err(_) => f(&mut GwSolver::new()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A seeded uniform generator on [0, 1) (a 64-bit LCG's top 53 bits).
    fn uniform(mut state: u64) -> impl FnMut() -> f64 {
        move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64) / ((1u64 << 53) as f64)
        }
    }

    /// A random symmetric `n x n` matrix, row-major.
    fn symmetric(n: usize, rnd: &mut impl FnMut() -> f64) -> Vec<f64> {
        let m: Vec<f64> = (0..n * n).map(|_| rnd()).collect();
        (0..n * n).map(|k| m[k] + m[(k % n) * n + k / n]).collect()
    }

    /// The solver's tracked `-A` equals `-H1 T H2ᵀ` recomputed from `plan`.
    fn assert_tracks_cross(solver: &GwSolver, s: &Structures, plan: &[f64], what: &str) {
        let nn = s.n1 * s.n2;
        let (mut tmp, mut want) = (vec![0.0; nn], vec![0.0; nn]);
        s.cross(plan, &mut tmp, &mut want);
        let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (got, w) in solver.a_cur().iter().zip(&want) {
            assert!((got + w).abs() <= 1e-12 * scale, "{what}: {got} vs {}", -w);
        }
    }

    /// The tracked `-A` (rank updates in place, the shared `A = B` state and its undo) matches
    /// `-H1 T H2ᵀ` recomputed from the returned plan, on random symmetric matrices, whose FW
    /// steps are often partial.
    #[test]
    fn tracked_cross_term_matches_plan() {
        let mut rnd = uniform(3);
        let mut solver = GwSolver::new();
        for n in [12usize, 40, 70] {
            for _ in 0..4 {
                let (c1, c2) = (symmetric(n, &mut rnd), symmetric(n, &mut rnd));
                let u = vec![1.0 / n as f64; n];
                let s = Structures::new(c1, n, c2, n, u.clone(), u, Loss::Square, Symmetry::Auto)
                    .unwrap();
                let r = solver.solve_prepared(&s, None, &GwOptions::default());
                assert_tracks_cross(&solver, &s, &r.plan, &format!("n={n}"));
            }
        }
    }

    /// A start at the last LP vertex after `C1` moved in a few rows and columns (a barycenter's
    /// next round) updates the cross term instead of recomputing it: the same plan and value
    /// as the same solver recomputing it, and a tracked `-A` equal to the recomputed one.
    #[test]
    fn shifted_start_matches_the_recomputed_start() {
        let mut rnd = uniform(5);
        let n = 48;
        let u = vec![1.0 / n as f64; n];
        for round in 0..6 {
            let (c1, c2) = (symmetric(n, &mut rnd), symmetric(n, &mut rnd));
            let mut s = Structures::new(
                c1.clone(),
                n,
                c2,
                n,
                u.clone(),
                u.clone(),
                Loss::Square,
                Symmetry::Symmetric,
            )
            .unwrap();
            let mut solver = GwSolver::new();
            solver.solve_prepared(&s, None, &GwOptions::default());
            let mut start = vec![0.0; n * n];
            scatter(solver.prev_vertex.as_ref().unwrap(), n, &mut start);
            // Points 3, 17 and (in odd rounds) 40 move: their rows and columns of C1 change.
            let mut moved = c1.clone();
            for &p in [3usize, 17, 40].iter().take(2 + round % 2) {
                for k in 0..n {
                    let d = 0.5 * rnd();
                    moved[p * n + k] += d;
                    if k != p {
                        moved[k * n + p] += d;
                    }
                }
            }
            let changed = c1.iter().zip(&moved).filter(|(a, b)| a != b).count();
            assert!(changed * 8 <= n * n, "the test must take the shifted path");
            let c0_1 = Structures::first_part(&moved, n, &u, Loss::Square).unwrap();
            s.replace_c1(&moved, c0_1).unwrap();
            // The twin keeps the same warm LP state and recomputes the cross term.
            let mut twin = solver.clone();
            let shift = C1Shift {
                old_c1: &c1,
                changed,
            };
            let got =
                solver.solve_prepared_after(&s, Some(&start), Some(shift), &GwOptions::default());
            let want = twin.solve_prepared(&s, Some(&start), &GwOptions::default());
            // Equal up to the rounding of two ways to compute the cross term.
            for (a, b) in got.plan.iter().zip(&want.plan) {
                assert!((a - b).abs() <= 1e-12, "round {round}: plans {a} vs {b}");
            }
            assert_eq!(got.iterations, want.iterations, "round {round}");
            assert!(
                (got.value - want.value).abs() <= 1e-12 * want.value.abs(),
                "round {round}"
            );
            assert_tracks_cross(&solver, &s, &got.plan, &format!("round {round}"));
        }
    }

    /// The one-shot function's reused scratch does not leak between calls: the same problem
    /// gives bit-identical results after other problems (uniform and not, other sizes) as
    /// with a fresh solver.
    #[test]
    fn one_shot_reuse_is_history_free() {
        let mut rnd = uniform(11);
        let mut dist = |n: usize| {
            let pts: Vec<f64> = (0..2 * n).map(|_| rnd()).collect();
            Array2::from_shape_fn((n, n), |(i, k)| {
                ((pts[2 * i] - pts[2 * k]).powi(2) + (pts[2 * i + 1] - pts[2 * k + 1]).powi(2))
                    .sqrt()
            })
        };
        let (a1, a2, b1, b2, c1) = (dist(40), dist(40), dist(40), dist(40), dist(25));
        let w: ndarray::Array1<f64> = (1..=40).map(|k| k as f64 / 820.0).collect();
        let opts = GwOptions::default();
        let fresh = |p: Option<ArrayView1<'_, f64>>| {
            GwSolver::new()
                .solve(a1.view(), a2.view(), p, p, None, &opts)
                .unwrap()
        };
        let (want_u, want_w) = (fresh(None), fresh(Some(w.view())));
        for _ in 0..2 {
            gromov_wasserstein(b1.view(), b2.view(), None, None, &opts).unwrap();
            gromov_wasserstein(c1.view(), c1.view(), None, None, &opts).unwrap();
            let got = gromov_wasserstein(a1.view(), a2.view(), None, None, &opts).unwrap();
            assert_eq!(got, want_u);
            gromov_wasserstein(b1.view(), b2.view(), Some(w.view()), Some(w.view()), &opts)
                .unwrap();
            let got =
                gromov_wasserstein(a1.view(), a2.view(), Some(w.view()), Some(w.view()), &opts)
                    .unwrap();
            assert_eq!(got, want_w);
        }
    }
}
