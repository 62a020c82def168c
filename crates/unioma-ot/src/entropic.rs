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
    /// Sinkhorn stops when the L1 error of the row marginal falls below this.
    pub sinkhorn_tol: f64,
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
            sinkhorn_tol: 1e-10,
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

/// `eps * log sum_k exp((pot_k - c_k) / eps)`, stabilised by the maximum.
fn soft_min(c: &[f64], pot: &[f64], eps: f64, scratch: &mut [f64]) -> f64 {
    let mut m = f64::NEG_INFINITY;
    for ((s, &ck), &pk) in scratch.iter_mut().zip(c).zip(pot) {
        *s = pk - ck;
        m = m.max(*s);
    }
    let inv = 1.0 / eps;
    let sum: f64 = scratch[..c.len()]
        .iter()
        .map(|&s| ((s - m) * inv).exp())
        .sum();
    m + eps * sum.ln()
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
    let mut log_t: Vec<f64> = t.iter().map(|v| v.max(f64::MIN_POSITIVE).ln()).collect();
    let (mut a, mut ap, mut tmp, mut cost) =
        (vec![0.0; nn], vec![0.0; nn], vec![0.0; nn], vec![0.0; nn]);
    let mut sinkhorn = LogSinkhorn::new();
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
        sinkhorn.solve(
            &s.p,
            &s.q,
            &cost,
            opts.epsilon,
            opts.sinkhorn_max_iter,
            opts.sinkhorn_tol,
            &mut log_t,
        );
        let mut diff = 0.0;
        for (tv, &l) in t.iter_mut().zip(&log_t) {
            let nv = l.exp();
            diff += (nv - *tv) * (nv - *tv);
            *tv = nv;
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
