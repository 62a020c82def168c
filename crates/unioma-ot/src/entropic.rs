//! Entropic and proximal-point GW: projected gradient steps `T <- Sinkhorn_eps(∇GW(T))`
//! (Peyré et al. 2016) or `T <- Sinkhorn_eps(∇GW(T) - eps log T)` (Xu et al. 2019), with a
//! log-domain Sinkhorn so that small epsilon does not underflow the kernel.

use ndarray::{Array2, ArrayView1, ArrayView2};

use crate::error::{OtError, Result};
use crate::gw::{GwResult, Structures, Symmetry};
use crate::loss::Loss;

/// Which smooth scheme to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EntropicScheme {
    /// Projected gradient: each step is an entropic OT problem on the GW gradient (POT's `PGD`).
    #[default]
    ProjectedGradient,
    /// Proximal point: KL proximity to the previous plan instead of entropy (POT's `PPA`).
    ProximalPoint,
}

/// Options of the entropic solvers; outer defaults are POT's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EntropicOptions {
    /// Regularisation strength, > 0.
    pub epsilon: f64,
    /// Element loss.
    pub loss: Loss,
    /// Symmetry handling.
    pub symmetry: Symmetry,
    /// Scheme.
    pub scheme: EntropicScheme,
    /// Outer iteration cap.
    pub max_iter: usize,
    /// Stop when `||T - T_prev||_F` falls below this.
    pub tol: f64,
    /// Sinkhorn iteration cap per outer step.
    pub sinkhorn_max_iter: usize,
    /// Sinkhorn stops when the L1 error of the row marginal falls below this (1e-9: stricter
    /// than POT's 1e-9 on the L2 error of the column marginal; the returned plan is rounded
    /// onto the couplings either way).
    pub sinkhorn_tol: f64,
    /// Anderson acceleration of the projected-gradient iteration: how many past steps it
    /// extrapolates from (0: the plain iteration, POT's). It seeks the same fixed point
    /// `T = Sinkhorn(∇GW(T))` in fewer outer steps (each two `N³` products); it starts once
    /// the plan has settled and plain steps converge slowly, restarts where a step fails to
    /// lower the residual, and gives way to the plain iteration where it stagnates. Not used
    /// by the proximal scheme, nor where its `2 depth` plan-sized buffers would pass 256 MiB.
    pub anderson_depth: usize,
}

impl Default for EntropicOptions {
    fn default() -> Self {
        EntropicOptions {
            epsilon: 0.1,
            loss: Loss::Square,
            symmetry: Symmetry::Auto,
            scheme: EntropicScheme::ProjectedGradient,
            max_iter: 1000,
            tol: 1e-9,
            sinkhorn_max_iter: 2_000,
            sinkhorn_tol: 1e-9,
            anderson_depth: 5,
        }
    }
}

/// Log-domain Sinkhorn state: dual potentials kept for warm starts.
#[derive(Debug, Default, Clone)]
pub struct LogSinkhorn {
    f: Vec<f64>,
    g: Vec<f64>,
    cost_t: Vec<f64>,
    row: Vec<f64>,
    kernel: Vec<f64>,
    /// Iterations of the last solve.
    pub iterations: usize,
    /// Whether the last solve met its tolerance.
    pub converged: bool,
}

impl LogSinkhorn {
    /// A solver with zero potentials.
    pub fn new() -> Self {
        Self::default()
    }

    /// Zeroes the potentials (the next solve starts cold).
    pub fn reset(&mut self) {
        self.f.iter_mut().for_each(|v| *v = 0.0);
        self.g.iter_mut().for_each(|v| *v = 0.0);
    }

    /// Solves `min <M, T> + eps KL(T | a bᵀ)`-style entropic OT; writes `log T` into `log_plan`.
    /// Rows of the returned plan match `a` exactly; columns within `tol` (L1).
    #[allow(clippy::too_many_arguments)]
    pub fn solve(
        &mut self,
        a: &[f64],
        b: &[f64],
        cost: &[f64],
        eps: f64,
        max_iter: usize,
        tol: f64,
        log_plan: &mut [f64],
    ) {
        let (n1, n2) = (a.len(), b.len());
        if self.f.len() != n1 || self.g.len() != n2 {
            self.f = vec![0.0; n1];
            self.g = vec![0.0; n2];
        }
        self.cost_t.resize(n1 * n2, 0.0);
        for i in 0..n1 {
            for j in 0..n2 {
                self.cost_t[j * n1 + i] = cost[i * n2 + j];
            }
        }
        self.row.resize(n1.max(n2), 0.0);
        let la: Vec<f64> = a.iter().map(|x| eps * x.ln()).collect();
        let lb: Vec<f64> = b.iter().map(|x| eps * x.ln()).collect();
        self.converged = false;
        self.iterations = 0;
        for _ in 0..max_iter {
            self.iterations += 1;
            for (j, lbj) in lb.iter().enumerate() {
                let lse = soft_min(
                    &self.cost_t[j * n1..(j + 1) * n1],
                    &self.f,
                    eps,
                    &mut self.row,
                );
                self.g[j] = lbj - lse;
            }
            let mut err = 0.0;
            for i in 0..n1 {
                let lse = soft_min(&cost[i * n2..(i + 1) * n2], &self.g, eps, &mut self.row);
                let new_f = la[i] - lse;
                // Row sum before this update was a_i exp((f_old - f_new) / eps).
                err += a[i] * (((self.f[i] - new_f) / eps).exp() - 1.0).abs();
                self.f[i] = new_f;
            }
            if err < tol {
                self.converged = true;
                break;
            }
        }
        for i in 0..n1 {
            for j in 0..n2 {
                log_plan[i * n2 + j] = (self.f[i] + self.g[j] - cost[i * n2 + j]) / eps;
            }
        }
    }
}

/// Scaling vectors beyond these bounds are absorbed into the potentials.
const ABSORB: f64 = 1e100;

/// Where a scaled solve writes its result.
enum Output<'a> {
    /// `log T`.
    Log(&'a mut [f64]),
    /// `T`.
    Plan(&'a mut [f64]),
}

impl LogSinkhorn {
    /// [`LogSinkhorn::solve`] with the same sweeps and stopping rule, on scaling vectors: the
    /// current potentials are absorbed into one kernel `K = exp((f_i + g_j - M_ij) / eps)`
    /// (`n1 n2` exponentials per call instead of per sweep), each sweep is two products with
    /// `K`, and scalings beyond `1e±100` are absorbed back into the potentials (Schmitzer
    /// 2019). Where the kernel underflows a whole row or column (potentials far from the
    /// solution at a small `eps`), the call falls back to the log-domain sweeps. Same plan to
    /// the tolerance. Writes `log T` into `log_plan`.
    #[allow(clippy::too_many_arguments)]
    pub fn solve_scaled(
        &mut self,
        a: &[f64],
        b: &[f64],
        cost: &[f64],
        eps: f64,
        max_iter: usize,
        tol: f64,
        log_plan: &mut [f64],
    ) {
        self.scaled(a, b, cost, eps, max_iter, tol, Output::Log(log_plan));
    }

    /// [`LogSinkhorn::solve_scaled`] writing the plan `T = diag(u) K diag(v)` itself (no
    /// exponential per entry at the end): what entropic GW's projected gradient runs.
    #[allow(clippy::too_many_arguments)]
    pub fn solve_scaled_plan(
        &mut self,
        a: &[f64],
        b: &[f64],
        cost: &[f64],
        eps: f64,
        max_iter: usize,
        tol: f64,
        plan: &mut [f64],
    ) {
        self.scaled(a, b, cost, eps, max_iter, tol, Output::Plan(plan));
    }

    #[allow(clippy::too_many_arguments)]
    fn scaled(
        &mut self,
        a: &[f64],
        b: &[f64],
        cost: &[f64],
        eps: f64,
        max_iter: usize,
        tol: f64,
        out: Output<'_>,
    ) {
        let (n1, n2) = (a.len(), b.len());
        if self.f.len() != n1 || self.g.len() != n2 {
            self.f = vec![0.0; n1];
            self.g = vec![0.0; n2];
        }
        let (f0, g0) = (self.f.clone(), self.g.clone());
        let inv = 1.0 / eps;
        self.kernel.resize(n1 * n2, 0.0);
        let absorb_kernel = |k: &mut [f64], f: &[f64], g: &[f64]| {
            for i in 0..n1 {
                let row = &mut k[i * n2..(i + 1) * n2];
                let c = &cost[i * n2..(i + 1) * n2];
                for ((kij, &cij), &gj) in row.iter_mut().zip(c).zip(g) {
                    *kij = (f[i] + gj - cij) * inv;
                }
                crate::linalg::exp_in_place(row);
            }
        };
        absorb_kernel(&mut self.kernel, &self.f, &self.g);
        let (mut u, mut v) = (vec![1.0; n1], vec![1.0; n2]);
        let mut ktu = vec![0.0; n2];
        self.converged = false;
        self.iterations = 0;
        let mut failed = false;
        for _ in 0..max_iter {
            self.iterations += 1;
            ktu.iter_mut().for_each(|x| *x = 0.0);
            for (i, &ui) in u.iter().enumerate() {
                let row = &self.kernel[i * n2..(i + 1) * n2];
                for (acc, &kij) in ktu.iter_mut().zip(row) {
                    *acc += ui * kij;
                }
            }
            for ((vj, &bj), &s) in v.iter_mut().zip(b).zip(&ktu) {
                *vj = bj / s;
            }
            let mut err = 0.0;
            for (i, (ui, &ai)) in u.iter_mut().zip(a).enumerate() {
                let row = &self.kernel[i * n2..(i + 1) * n2];
                let s = crate::linalg::dot(row, &v);
                err += (*ui * s - ai).abs();
                *ui = ai / s;
            }
            let ok = |x: &f64| x.is_finite() && *x > 0.0;
            if !(u.iter().all(ok) && v.iter().all(ok)) {
                failed = true;
                break;
            }
            if err < tol {
                self.converged = true;
                break;
            }
            let out = |x: &f64| !(1.0 / ABSORB..=ABSORB).contains(x);
            if u.iter().any(out) || v.iter().any(out) {
                self.absorb(&u, &v, eps);
                u.iter_mut().for_each(|x| *x = 1.0);
                v.iter_mut().for_each(|x| *x = 1.0);
                absorb_kernel(&mut self.kernel, &self.f, &self.g);
            }
        }
        if failed {
            self.f = f0;
            self.g = g0;
            match out {
                Output::Log(log_plan) => self.solve(a, b, cost, eps, max_iter, tol, log_plan),
                Output::Plan(plan) => {
                    self.solve(a, b, cost, eps, max_iter, tol, plan);
                    plan.iter_mut().for_each(|l| *l = l.exp());
                }
            }
            return;
        }
        match out {
            Output::Plan(plan) => {
                // T_ij = u_i K_ij v_j, before the scalings move into the potentials.
                for (i, ui) in u.iter().enumerate() {
                    let row = &mut plan[i * n2..(i + 1) * n2];
                    let k = &self.kernel[i * n2..(i + 1) * n2];
                    for ((t, &kij), &vj) in row.iter_mut().zip(k).zip(&v) {
                        *t = ui * kij * vj;
                    }
                }
                self.absorb(&u, &v, eps);
            }
            Output::Log(log_plan) => {
                self.absorb(&u, &v, eps);
                for i in 0..n1 {
                    for j in 0..n2 {
                        log_plan[i * n2 + j] = (self.f[i] + self.g[j] - cost[i * n2 + j]) * inv;
                    }
                }
            }
        }
    }

    /// Moves the scalings `u`, `v` into the potentials.
    fn absorb(&mut self, u: &[f64], v: &[f64], eps: f64) {
        for (f, ui) in self.f.iter_mut().zip(u) {
            *f += eps * ui.ln();
        }
        for (g, vj) in self.g.iter_mut().zip(v) {
            *g += eps * vj.ln();
        }
    }
}

/// `eps * log sum_k exp((pot_k - c_k) / eps)`, stabilised by the maximum.
fn soft_min(c: &[f64], pot: &[f64], eps: f64, scratch: &mut [f64]) -> f64 {
    let mut m = f64::NEG_INFINITY;
    for ((s, &ck), &pk) in scratch.iter_mut().zip(c).zip(pot) {
        *s = pk - ck;
        m = m.max(*s);
    }
    let inv = 1.0 / eps;
    let terms = &mut scratch[..c.len()];
    terms.iter_mut().for_each(|s| *s = (*s - m) * inv);
    crate::linalg::exp_in_place(terms);
    m + eps * crate::linalg::sum(terms).ln()
}

/// Entropic (or proximal-point) GW between `(C1, p)` and `(C2, q)`, from `p qᵀ` or `init`.
/// `value` is the GW objective of the returned plan, without the entropy term.
///
/// ```
/// use ndarray::array;
/// use unioma_ot::{entropic_gromov_wasserstein, EntropicOptions};
/// let c = array![[0.0, 1.0, 3.0], [1.0, 0.0, 2.0], [3.0, 2.0, 0.0]];
/// let opts = EntropicOptions { epsilon: 0.05, ..Default::default() };
/// let r = entropic_gromov_wasserstein(c.view(), c.view(), None, None, None, &opts).unwrap();
/// assert!(r.value < 0.05);
/// ```
pub fn entropic_gromov_wasserstein(
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    p: Option<ArrayView1<'_, f64>>,
    q: Option<ArrayView1<'_, f64>>,
    init: Option<ArrayView2<'_, f64>>,
    opts: &EntropicOptions,
) -> Result<GwResult> {
    if !(opts.epsilon.is_finite() && opts.epsilon > 0.0) {
        return Err(OtError::InvalidOption {
            name: "epsilon",
            reason: format!("must be finite and > 0, got {}", opts.epsilon),
        });
    }
    for (name, v) in [
        ("max_iter", opts.max_iter),
        ("sinkhorn_max_iter", opts.sinkhorn_max_iter),
    ] {
        if v == 0 {
            return Err(OtError::InvalidOption {
                name,
                reason: "must be at least 1".into(),
            });
        }
    }
    let s = Structures::from_views(c1, c2, p, q, opts.loss, opts.symmetry)?;
    let (n1, n2) = (s.n1, s.n2);
    let nn = n1 * n2;
    let mut t: Vec<f64> = match init {
        Some(t0) => s.check_plan(t0)?,
        None => (0..nn).map(|k| s.p[k / n2] * s.q[k % n2]).collect(),
    };
    // `log T`: the proximal scheme's cost and result (projected gradient writes `T` itself).
    let mut log_t: Vec<f64> = if opts.scheme == EntropicScheme::ProximalPoint {
        t.iter().map(|v| v.max(f64::MIN_POSITIVE).ln()).collect()
    } else {
        Vec::new()
    };
    let (mut a, mut ap, mut tmp, mut cost, mut next) = (
        vec![0.0; nn],
        vec![0.0; nn],
        vec![0.0; nn],
        vec![0.0; nn],
        vec![0.0; nn],
    );
    let mut sinkhorn = LogSinkhorn::new();
    let mut anderson = (opts.scheme == EntropicScheme::ProjectedGradient
        && opts.anderson_depth > 0
        && 2 * opts.anderson_depth * nn * std::mem::size_of::<f64>() <= ANDERSON_BYTES)
        .then(|| Anderson::new(opts.anderson_depth));
    let mut converged = false;
    let mut it = 0;
    while it < opts.max_iter {
        it += 1;
        s.cross(&t, &mut tmp, &mut a);
        if s.symmetric {
            cost.iter_mut().zip(&a).for_each(|(c, x)| *c = -2.0 * x);
        } else {
            s.cross_adjoint(&t, &mut tmp, &mut ap);
            cost.iter_mut()
                .zip(a.iter().zip(&ap))
                .for_each(|(c, (x, y))| *c = -(x + y));
        }
        if opts.scheme == EntropicScheme::ProximalPoint {
            cost.iter_mut()
                .zip(&log_t)
                .for_each(|(c, l)| *c -= opts.epsilon * l);
        }
        let mut diff = 0.0;
        if opts.scheme == EntropicScheme::ProximalPoint {
            sinkhorn.solve_scaled(
                &s.p,
                &s.q,
                &cost,
                opts.epsilon,
                opts.sinkhorn_max_iter,
                opts.sinkhorn_tol,
                &mut log_t,
            );
            for (tv, &l) in t.iter_mut().zip(&log_t) {
                let nv = l.exp();
                diff += (nv - *tv) * (nv - *tv);
                *tv = nv;
            }
        } else {
            sinkhorn.solve_scaled_plan(
                &s.p,
                &s.q,
                &cost,
                opts.epsilon,
                opts.sinkhorn_max_iter,
                opts.sinkhorn_tol,
                &mut next,
            );
            for (tv, &nv) in t.iter().zip(&next) {
                diff += (nv - tv) * (nv - tv);
            }
            match anderson.as_mut() {
                // The plan itself is returned once the residual is small enough.
                Some(acc) if diff.sqrt() >= opts.tol => acc.step(&mut t, &next, diff.sqrt()),
                _ => t.copy_from_slice(&next),
            }
        }
        if !t.iter().all(|v| v.is_finite()) {
            let reach = cost
                .iter()
                .filter(|v| v.is_finite())
                .fold(0.0f64, |a, v| a.max(v.abs()));
            return Err(OtError::Numerical {
                stage: "entropic GW",
                reason: format!(
                    "Sinkhorn produced a non-finite plan: the linearised costs reach {reach:e}, {:e} times epsilon ({}); raise epsilon to the scale of the costs or rescale C1 and C2 (square-loss costs scale with the square of the entries)",
                    reach / opts.epsilon,
                    opts.epsilon
                ),
            });
        }
        if diff.sqrt() < opts.tol {
            converged = sinkhorn.converged;
            break;
        }
    }
    // Sinkhorn leaves the column marginal off by its tolerance (more where it hit its cap):
    // project onto the couplings so the returned plan is feasible to round-off.
    round_to_couplings(&mut t, &s.p, &s.q);
    let value = s.value_dense(&t);
    Ok(GwResult {
        value,
        plan: Array2::from_shape_vec((n1, n2), t).expect("n1×n2 plan"),
        iterations: it,
        converged,
    })
}

/// The most memory Anderson acceleration's history may take.
const ANDERSON_BYTES: usize = 256 << 20;

/// Anderson acceleration (type II, Walker & Ni 2011) of a fixed-point iteration `x <- G(x)`:
/// the next point is `G(x_k) - ΔG γ`, with `γ` the least-squares fit of the residual
/// `f_k = G(x_k) - x_k` by the last `depth` residual differences `ΔF`. It waits for the plain
/// iteration to settle ([`SETTLED`]) and to converge slowly (a residual ratio above
/// [`SLOW`]): where plain steps shrink the residual fast, the extrapolation's memory traffic
/// costs more than it saves. A step that does not lower the lowest residual restarts the
/// history; [`STALL_STEPS`] steps without progress end the extrapolation.
struct Anderson {
    depth: usize,
    /// Ring buffers of `G(x_i) - G(x_{i-1})` and `f_i - f_{i-1}`, and the Gram matrix of the
    /// latter by slot.
    dg: Vec<Vec<f64>>,
    df: Vec<Vec<f64>>,
    gram: Vec<f64>,
    len: usize,
    head: usize,
    active: bool,
    prev_g: Vec<f64>,
    prev_f: Vec<f64>,
    prev_norm: f64,
    residual: Vec<f64>,
    /// The lowest residual so far, and the first step's.
    lowest: f64,
    first: f64,
    /// The residual at the last halving, the steps since, and whether it gave up.
    best: f64,
    stall: usize,
    off: bool,
}

/// The residual ratio of two plain steps above which the extrapolation starts.
const SLOW: f64 = 0.5;

/// The fraction of the first step's residual below which it may start: extrapolating from
/// the first steps, where the plan is still choosing among local solutions, can land it on
/// another fixed point than the plain iteration's (seen at epsilon 0.01, N = 64); from here it
/// only shortens the slow linear tail.
const SETTLED: f64 = 1e-2;

/// Steps without halving the best residual after which the extrapolation stops for good (the
/// plain iteration halves it in 10-25 steps where the extrapolation starts).
const STALL_STEPS: usize = 80;

impl Anderson {
    fn new(depth: usize) -> Self {
        Anderson {
            depth,
            dg: Vec::new(),
            df: Vec::new(),
            gram: vec![0.0; depth * depth],
            len: 0,
            head: 0,
            active: false,
            prev_g: Vec::new(),
            prev_f: Vec::new(),
            prev_norm: f64::INFINITY,
            residual: Vec::new(),
            best: f64::INFINITY,
            lowest: f64::INFINITY,
            first: f64::INFINITY,
            stall: 0,
            off: false,
        }
    }

    /// Replaces `x` (where `G` was evaluated) by the next point, given `g = G(x)` and the
    /// residual's norm `|g - x|`.
    fn step(&mut self, x: &mut [f64], g: &[f64], norm: f64) {
        let (prev_norm, n) = (self.prev_norm, g.len());
        self.prev_norm = norm;
        if self.first.is_infinite() {
            self.first = norm;
        }
        if !self.active {
            if norm <= SLOW * prev_norm || norm > SETTLED * self.first {
                x.copy_from_slice(g);
                return;
            }
            self.active = true;
            self.dg = vec![vec![0.0; n]; self.depth];
            self.df = vec![vec![0.0; n]; self.depth];
            self.residual = vec![0.0; n];
        }
        for ((r, &gi), &xi) in self.residual.iter_mut().zip(g).zip(x.iter()) {
            *r = gi - xi;
        }
        if norm < 0.5 * self.best {
            self.best = norm;
            self.stall = 0;
        } else {
            self.stall += 1;
        }
        // Stagnating (the iterates can circle a point the plain iteration passes): the plain
        // iteration from here on, so the worst case is the plain one plus this window.
        self.off |= self.stall >= STALL_STEPS;
        if self.off {
            x.copy_from_slice(g);
            return;
        }
        let restart = norm > self.lowest;
        self.lowest = self.lowest.min(norm);
        if restart {
            // No new lowest residual: forget the history, take the plain step (restarting only
            // on growth from the previous step lets the iterates circle).
            self.len = 0;
            self.prev_g.clear();
        }
        if !self.prev_g.is_empty() {
            let slot = self.head;
            for (((dg, df), (&gi, &pg)), (&fi, &pf)) in self.dg[slot]
                .iter_mut()
                .zip(self.df[slot].iter_mut())
                .zip(g.iter().zip(&self.prev_g))
                .zip(self.residual.iter().zip(&self.prev_f))
            {
                *dg = gi - pg;
                *df = fi - pf;
            }
            self.head = (self.head + 1) % self.depth;
            self.len = (self.len + 1).min(self.depth);
            let m = self.depth;
            for other in self.slots().collect::<Vec<_>>() {
                let v = crate::linalg::dot(&self.df[slot], &self.df[other]);
                self.gram[slot * m + other] = v;
                self.gram[other * m + slot] = v;
            }
        }
        self.prev_g.clear();
        self.prev_g.extend_from_slice(g);
        self.prev_f.clear();
        self.prev_f.extend_from_slice(&self.residual);
        x.copy_from_slice(g);
        let Some(gamma) = self.coefficients() else {
            return;
        };
        for (slot, &c) in self.slots().zip(&gamma) {
            for (xi, &d) in x.iter_mut().zip(&self.dg[slot]) {
                *xi -= c * d;
            }
        }
    }

    /// The history's slots, oldest first.
    fn slots(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.len).map(move |k| (self.head + self.depth - self.len + k) % self.depth)
    }

    /// `γ = argmin |f - ΔF γ|` by the normal equations, lightly regularised (`None`: no
    /// history, or a singular fit).
    fn coefficients(&self) -> Option<Vec<f64>> {
        let (m, d) = (self.len, self.depth);
        if m == 0 {
            return None;
        }
        let slots: Vec<usize> = self.slots().collect();
        let mut a = vec![0.0; m * m];
        let mut b = vec![0.0; m];
        for (i, &si) in slots.iter().enumerate() {
            b[i] = crate::linalg::dot(&self.df[si], &self.residual);
            for (j, &sj) in slots.iter().enumerate() {
                a[i * m + j] = self.gram[si * d + sj];
            }
        }
        let trace: f64 = (0..m).map(|i| a[i * m + i]).sum();
        if !(trace.is_finite() && trace > 0.0) {
            return None;
        }
        for i in 0..m {
            a[i * m + i] += 1e-12 * trace;
        }
        crate::linalg::solve_spd(&mut a, &mut b, m).then_some(b)
    }
}

/// Rounds a positive matrix onto the couplings of `p` and `q` (Altschuler, Weed & Rigollet
/// 2017, Alg. 2): scale rows then columns down to their marginals, then add the rank-one
/// correction of the remaining deficits.
pub(crate) fn round_to_couplings(t: &mut [f64], p: &[f64], q: &[f64]) {
    let (n1, n2) = (p.len(), q.len());
    for i in 0..n1 {
        let row = &mut t[i * n2..(i + 1) * n2];
        let s: f64 = row.iter().sum();
        if s > p[i] {
            let f = p[i] / s;
            row.iter_mut().for_each(|v| *v *= f);
        }
    }
    let mut col = vec![0.0; n2];
    for i in 0..n1 {
        col.iter_mut()
            .zip(&t[i * n2..(i + 1) * n2])
            .for_each(|(c, v)| *c += v);
    }
    let scale: Vec<f64> = col
        .iter()
        .zip(q)
        .map(|(&c, &qj)| if c > qj { qj / c } else { 1.0 })
        .collect();
    for i in 0..n1 {
        t[i * n2..(i + 1) * n2]
            .iter_mut()
            .zip(&scale)
            .for_each(|(v, f)| *v *= f);
    }
    let mut dr = vec![0.0; n1];
    let mut dc = q.to_vec();
    for i in 0..n1 {
        let row = &t[i * n2..(i + 1) * n2];
        dr[i] = (p[i] - row.iter().sum::<f64>()).max(0.0);
        dc.iter_mut().zip(row).for_each(|(d, v)| *d -= v);
    }
    dc.iter_mut().for_each(|d| *d = d.max(0.0));
    let total: f64 = dr.iter().sum();
    if total > 0.0 {
        for i in 0..n1 {
            let f = dr[i] / total;
            t[i * n2..(i + 1) * n2]
                .iter_mut()
                .zip(&dc)
                .for_each(|(v, d)| *v += f * d);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cost(n1: usize, n2: usize, scale: f64) -> Vec<f64> {
        (0..n1 * n2)
            .map(|k| {
                let (i, j) = ((k / n2) as f64, (k % n2) as f64);
                scale * ((i * 0.37 - j * 0.21).sin() + 1.0) * (1.0 + 0.1 * (i + j).cos())
            })
            .collect()
    }

    fn plans(n1: usize, n2: usize, scale: f64, eps: f64) -> (Vec<f64>, Vec<f64>, LogSinkhorn) {
        let (a, b) = (vec![1.0 / n1 as f64; n1], vec![1.0 / n2 as f64; n2]);
        let c = cost(n1, n2, scale);
        let (mut lp, mut ls) = (vec![0.0; n1 * n2], vec![0.0; n1 * n2]);
        let mut log = LogSinkhorn::new();
        log.solve(&a, &b, &c, eps, 50_000, 1e-12, &mut lp);
        let mut scaled = LogSinkhorn::new();
        scaled.solve_scaled(&a, &b, &c, eps, 50_000, 1e-12, &mut ls);
        assert_eq!(log.converged, scaled.converged);
        // The same sweeps: the counts differ only by round-off near the threshold.
        assert!(
            log.iterations.abs_diff(scaled.iterations) <= 2,
            "{} vs {}",
            log.iterations,
            scaled.iterations
        );
        (lp, ls, scaled)
    }

    #[test]
    fn the_scaled_sweeps_give_the_log_domain_plan() {
        // Moderate epsilon; a small one, where the scalings are absorbed on the way; a cold
        // start at a tiny one, where the first kernel underflows whole rows (the fallback).
        for (scale, eps) in [(1.0, 0.1), (1.0, 0.01), (50.0, 0.01)] {
            let (lp, ls, s) = plans(17, 23, scale, eps);
            assert!(s.converged, "scale {scale}, eps {eps}");
            let diff = lp
                .iter()
                .zip(&ls)
                .map(|(x, y)| (x.exp() - y.exp()).abs())
                .fold(0.0, f64::max);
            assert!(
                diff < 1e-10,
                "scale {scale}, eps {eps}: plans differ by {diff}"
            );
            let rows: Vec<f64> = ls
                .chunks(23)
                .map(|r| r.iter().map(|l| l.exp()).sum())
                .collect();
            assert!(
                rows.iter().all(|r| (r - 1.0 / 17.0).abs() < 1e-12),
                "{rows:?}"
            );
        }
    }

    #[test]
    fn the_plan_output_is_the_exponential_of_the_log_output() {
        for (scale, eps) in [(1.0, 0.1), (50.0, 0.01)] {
            let (n1, n2) = (11, 7);
            let (a, b) = (vec![1.0 / n1 as f64; n1], vec![1.0 / n2 as f64; n2]);
            let c = cost(n1, n2, scale);
            let (mut log, mut plan) = (vec![0.0; n1 * n2], vec![0.0; n1 * n2]);
            LogSinkhorn::new().solve_scaled(&a, &b, &c, eps, 5000, 1e-12, &mut log);
            LogSinkhorn::new().solve_scaled_plan(&a, &b, &c, eps, 5000, 1e-12, &mut plan);
            for (l, t) in log.iter().zip(&plan) {
                assert!((l.exp() - t).abs() <= 1e-15, "{} vs {t}", l.exp());
            }
        }
    }

    #[test]
    fn warm_potentials_carry_over_between_scaled_solves() {
        let (n1, n2) = (12, 9);
        let (a, b) = (vec![1.0 / n1 as f64; n1], vec![1.0 / n2 as f64; n2]);
        let c = cost(n1, n2, 1.0);
        let mut s = LogSinkhorn::new();
        let mut lp = vec![0.0; n1 * n2];
        s.solve_scaled(&a, &b, &c, 0.05, 5000, 1e-12, &mut lp);
        let cold = s.iterations;
        s.solve_scaled(&a, &b, &c, 0.05, 5000, 1e-12, &mut lp);
        assert!(
            s.converged && s.iterations < cold,
            "{} vs {cold}",
            s.iterations
        );
    }

    /// Distances of `n` random points in the `d`-cube, divided by their maximum.
    fn cloud(n: usize, d: usize, seed: u64) -> Array2<f64> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let x: Vec<f64> = (0..n * d).map(|_| rng.random()).collect();
        let mut c = Array2::from_shape_fn((n, n), |(i, j)| {
            (0..d)
                .map(|k| (x[i * d + k] - x[j * d + k]).powi(2))
                .sum::<f64>()
                .sqrt()
        });
        let max = c.iter().cloned().fold(0.0, f64::max);
        c /= max;
        c
    }

    #[test]
    fn anderson_reaches_the_plain_fixed_point_in_fewer_steps() {
        let (c1, c2) = (cloud(48, 2, 1), cloud(40, 3, 2));
        let run = |eps: f64, depth: usize| {
            let opts = EntropicOptions {
                epsilon: eps,
                anderson_depth: depth,
                ..Default::default()
            };
            entropic_gromov_wasserstein(c1.view(), c2.view(), None, None, None, &opts).unwrap()
        };
        for eps in [0.1, 0.01] {
            let (plain, fast) = (run(eps, 0), run(eps, 5));
            assert!(plain.converged && fast.converged, "eps {eps}");
            assert!(
                fast.iterations <= plain.iterations,
                "eps {eps}: {} steps accelerated, {} plain",
                fast.iterations,
                plain.iterations
            );
            let diff = (&plain.plan - &fast.plan)
                .iter()
                .fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(diff < 1e-7, "eps {eps}: plans differ by {diff}");
            assert!((plain.value - fast.value).abs() < 1e-8, "eps {eps}");
            if eps == 0.01 {
                // Slow plain convergence is where the extrapolation pays.
                assert!(
                    2 * fast.iterations < plain.iterations,
                    "{} steps accelerated, {} plain",
                    fast.iterations,
                    plain.iterations
                );
            }
        }
    }
}
