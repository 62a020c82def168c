//! The Time Series Cluster Kernel (Mikalsen, Bianchi, Soguero-Ruiz & Jenssen, Pattern
//! Recognition 76, 2018): an ensemble of Gaussian mixtures fitted by MAP-EM with informative
//! priors on random subsets of series, variables and time windows; the kernel sums inner
//! products of the normalised posterior vectors. Missing values (NaN) drop out of the
//! likelihood through the observation mask.
//!
//! Differences from the reference implementation, on purpose: the E-step is in log space (the
//! reference multiplies densities and can underflow; its density floor at the standard normal
//! density at 3 is kept, as a log floor); the prior time covariance gets the `0.1 S(0,0) I`
//! ridge whenever its condition number exceeds 1e8 (the reference's test `cond < 1e-8` never
//! fires); each mixture draws from its own seeded stream, so fits are reproducible and run in
//! parallel.

use nalgebra::{DMatrix, DVector};
use ndarray::{Array2, ArrayView3};
use rand::seq::index::sample;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{KernelError, Result};

/// `ln N(3; 0, 1)`: the reference's density floor, in log form.
pub const LOG_DENSITY_FLOOR: f64 = -4.5 - 0.918_938_533_204_672_8;
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// TCK hyperparameters; defaults are the reference's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TckOptions {
    /// Largest number of components C (default 10 if N < 100 else 40); mixtures use 2..=C.
    pub components: Option<usize>,
    /// Randomisations G per component count.
    pub randomisations: usize,
    /// Smallest fraction of series per mixture when N > 100.
    pub min_n: f64,
    /// Variables per mixture, at least (default 1 if V == 1 else 2).
    pub min_v: Option<usize>,
    /// Variables per mixture, at most (default min(ceil(0.9 V), 15)).
    pub max_v: Option<usize>,
    /// Window length, at least.
    pub min_t: usize,
    /// Window length, at most (default min(floor(0.8 T), 25)).
    pub max_t: Option<usize>,
    /// EM iterations.
    pub iterations: usize,
    /// Seed of every random choice.
    pub seed: u64,
}

impl Default for TckOptions {
    fn default() -> Self {
        TckOptions {
            components: None,
            randomisations: 30,
            min_n: 0.8,
            min_v: None,
            max_v: None,
            min_t: 6,
            max_t: None,
            iterations: 20,
            seed: 0,
        }
    }
}

/// One fitted mixture: its variables, time window and parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Gmm {
    /// Number of components.
    pub components: usize,
    /// Variables used, sorted.
    pub vars: Vec<usize>,
    /// First time step of the window.
    pub t_start: usize,
    /// Window length.
    pub t_len: usize,
    /// Means, `[c][v][t]` flattened (`v` indexes `vars`).
    pub mu: Vec<f64>,
    /// Variances, `[c][v]` flattened.
    pub s2: Vec<f64>,
    /// Mixture weights.
    pub theta: Vec<f64>,
}

/// Series in contiguous `(N, T, V)` storage, NaN = missing.
struct Series<'a> {
    data: &'a [f64],
    t: usize,
    v: usize,
}

impl Series<'_> {
    #[inline]
    fn at(&self, n: usize, t: usize, v: usize) -> f64 {
        self.data[(n * self.t + t) * self.v + v]
    }
}

impl Gmm {
    /// Posterior responsibilities `(N, components)` of series (validated by the caller).
    fn posteriors_of(&self, x: &Series<'_>, n: usize) -> Vec<f64> {
        let c = self.components;
        let all: Vec<usize> = (0..n).collect();
        let sub = SubSeries::extract(x, &all, &self.vars, self.t_start, self.t_len);
        let mut q = vec![0.0; n * c];
        let mut ll = vec![0.0; c];
        let consts = log_constants(self);
        for i in 0..n {
            sub.log_joint(self, &consts, i, &mut ll);
            softmax_into(&ll, &mut q[i * c..(i + 1) * c]);
        }
        q
    }
}

/// Per-component constants of the E-step: `ln theta_c` and, per variable, the Gaussian's
/// log normaliser and `1 / (2 s2)`.
struct LogConstants {
    log_theta: Vec<f64>,
    gauss: Vec<(f64, f64)>,
}

fn log_constants(g: &Gmm) -> LogConstants {
    LogConstants {
        log_theta: g.theta.iter().map(|t| t.ln()).collect(),
        gauss: g
            .s2
            .iter()
            .map(|&s2| (-0.5 * (LN_2PI + s2.ln()), 0.5 / s2))
            .collect(),
    }
}

fn softmax_into(ll: &[f64], out: &mut [f64]) {
    let m = ll.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut z = 0.0;
    for (o, &l) in out.iter_mut().zip(ll) {
        *o = (l - m).exp();
        z += *o;
    }
    out.iter_mut().for_each(|o| *o /= z);
}

/// A fitted TCK: the mixtures and the shape of the series they were fitted on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tck {
    /// File format tag.
    pub format: String,
    /// Series length.
    pub t: usize,
    /// Variables per series.
    pub v: usize,
    /// Options used to fit.
    pub options: TckOptions,
    /// The ensemble.
    pub gmms: Vec<Gmm>,
}

const FORMAT: &str = "unioma-tck/1";
/// Upper bound on the ensemble size G (C - 1) (the reference's largest default is 1170).
pub const MAX_MIXTURES: usize = 1_000_000;

fn validate(x: &ArrayView3<'_, f64>) -> Result<(Vec<f64>, usize, usize, usize)> {
    let (n, t, v) = x.dim();
    if n == 0 || t == 0 || v == 0 {
        return Err(KernelError::Empty { name: "series" });
    }
    let data: Vec<f64> = x.iter().copied().collect();
    if let Some(k) = data.iter().position(|d| d.is_infinite()) {
        return Err(KernelError::NonFinite {
            name: "series",
            index: vec![k / (t * v), (k / v) % t, k % v],
            value: data[k],
        });
    }
    for i in 0..n {
        if data[i * t * v..(i + 1) * t * v].iter().all(|d| d.is_nan()) {
            return Err(KernelError::AllMissing { index: i });
        }
    }
    Ok((data, n, t, v))
}

/// Refuses a fit that degenerated because of the series' scale: non-finite posteriors (the
/// moments of values near `f64::MAX` overflow), or every training series getting the same
/// posteriors although the series differ (values so spread that every Gaussian density falls
/// below the density floor). Both name the scale and the remedy.
fn check_fit(data: &[f64], n: usize, features: &Array2<f64>) -> Result<()> {
    let reach = crate::error::max_abs(data.iter().copied());
    if features.iter().any(|v| !v.is_finite()) {
        return Err(KernelError::Range {
            name: "series",
            reason: format!(
                "the TCK fit broke down numerically (non-finite posteriors) although every value is finite; the series reach {reach:e} — z-score each variable first"
            ),
        });
    }
    let per = data.len() / n.max(1);
    let same_bits = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
    let series_differ = (1..n).any(|i| !same_bits(&data[..per], &data[i * per..(i + 1) * per]));
    let row0 = features.row(0);
    let constant = features.rows().into_iter().all(|r| {
        r.iter()
            .zip(row0.iter())
            .all(|(a, b)| (a - b).abs() <= 1e-12)
    });
    if series_differ && constant {
        return Err(KernelError::Range {
            name: "series",
            reason: format!(
                "every training series got the same TCK posteriors although the series differ: at their scale (values up to {reach:e}) every Gaussian density is below the TCK's density floor, so the kernel would be constant; z-score each variable first"
            ),
        });
    }
    Ok(())
}

impl Tck {
    /// Fits the ensemble on training series `x` of shape `(N, T, V)` (NaN = missing).
    /// Returns the model and the normalised posterior features of the training series.
    pub fn fit(x: ArrayView3<'_, f64>, opts: &TckOptions) -> Result<(Tck, Array2<f64>)> {
        let (data, n, t, v) = validate(&x)?;
        if opts.randomisations == 0 || opts.iterations == 0 {
            return Err(KernelError::InvalidOption {
                name: "randomisations/iterations",
                reason: "must be at least 1".into(),
            });
        }
        if n < 2 {
            return Err(KernelError::InvalidOption {
                name: "series",
                reason: "TCK needs at least 2 training series".into(),
            });
        }
        let c_max = opts.components.unwrap_or(if n < 100 { 10 } else { 40 });
        if c_max < 2 {
            return Err(KernelError::InvalidOption {
                name: "components",
                reason: "must be at least 2".into(),
            });
        }
        let min_v = opts.min_v.unwrap_or(if v == 1 { 1 } else { 2 }).clamp(1, v);
        let max_v = opts
            .max_v
            .unwrap_or(((0.9 * v as f64).ceil() as usize).min(15))
            .clamp(min_v, v);
        let min_t = opts.min_t.clamp(1, t);
        let max_t = opts
            .max_t
            .unwrap_or(((0.8 * t as f64).floor() as usize).min(25))
            .clamp(min_t, t);
        let mixtures = opts
            .randomisations
            .checked_mul(c_max - 1)
            .filter(|&m| m <= MAX_MIXTURES)
            .ok_or_else(|| KernelError::InvalidOption {
                name: "randomisations/components",
                reason: format!("G (C - 1) must be at most {MAX_MIXTURES} mixtures"),
            })?;
        let series = Series { data: &data, t, v };
        let jobs: Vec<usize> = (0..mixtures).collect();
        let gmms: Vec<Gmm> = jobs
            .par_iter()
            .map(|&q| {
                let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
                rng.set_stream(q as u64);
                let comps = q / opts.randomisations + 2;
                fit_gmm(
                    &series,
                    n,
                    comps,
                    (min_v, max_v),
                    (min_t, max_t),
                    opts,
                    &mut rng,
                )
            })
            .collect();
        let model = Tck {
            format: FORMAT.into(),
            t,
            v,
            options: opts.clone(),
            gmms,
        };
        let features = model.features_of(&series, n);
        check_fit(&data, n, &features)?;
        Ok((model, features))
    }

    /// Width of the feature vectors: the total number of components.
    pub fn width(&self) -> usize {
        self.gmms.iter().map(|g| g.components).sum()
    }

    /// Normalised posterior features `(N, width)` of series shaped like the training ones;
    /// `features(a) · features(b)ᵀ` is the TCK between `a` and `b`.
    pub fn features(&self, x: ArrayView3<'_, f64>) -> Result<Array2<f64>> {
        let (data, n, t, v) = validate(&x)?;
        if (t, v) != (self.t, self.v) {
            return Err(KernelError::ModelMismatch {
                fitted_t: self.t,
                fitted_v: self.v,
                got_t: t,
                got_v: v,
            });
        }
        let f = self.features_of(&Series { data: &data, t, v }, n);
        if let Some(k) = f.iter().position(|v| !v.is_finite()) {
            return Err(KernelError::Range {
                name: "series",
                reason: format!(
                    "the TCK posteriors broke down (a non-finite feature in series {}) although the series are finite; they reach {:e} — z-score the series like the training ones",
                    k / f.ncols().max(1),
                    crate::error::max_abs(data.iter().copied())
                ),
            });
        }
        Ok(f)
    }

    fn features_of(&self, x: &Series<'_>, n: usize) -> Array2<f64> {
        let width = self.width();
        let mut offsets = Vec::with_capacity(self.gmms.len());
        let mut o = 0;
        for g in &self.gmms {
            offsets.push(o);
            o += g.components;
        }
        let blocks: Vec<Vec<f64>> = self
            .gmms
            .par_iter()
            .map(|g| g.posteriors_of(x, n))
            .collect();
        let mut f = Array2::zeros((n, width));
        for ((g, q), &off) in self.gmms.iter().zip(&blocks).zip(&offsets) {
            let c = g.components;
            for i in 0..n {
                let row = &q[i * c..(i + 1) * c];
                let norm = row.iter().map(|v| v * v).sum::<f64>().sqrt();
                for (k, &val) in row.iter().enumerate() {
                    f[[i, off + k]] = val / norm;
                }
            }
        }
        f
    }

    /// Number of mixtures: the diagonal of the raw kernel.
    pub fn ensemble_size(&self) -> usize {
        self.gmms.len()
    }

    /// Serialises the model as JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a TCK model serialises")
    }

    /// Reads a model written by [`Tck::to_json`].
    pub fn from_json(s: &str) -> Result<Tck> {
        let m: Tck = serde_json::from_str(s)
            .map_err(|e| KernelError::Model(format!("not a TCK model ({e})")))?;
        if m.format != FORMAT {
            return Err(KernelError::Model(format!(
                "format '{}', expected '{FORMAT}'",
                m.format
            )));
        }
        if m.gmms.is_empty() {
            return Err(KernelError::Model("the ensemble has no mixtures".into()));
        }
        for (k, g) in m.gmms.iter().enumerate() {
            let (sv, st, c) = (g.vars.len(), g.t_len, g.components);
            // Checked arithmetic: a hostile file must not wrap a size check.
            let sizes = c
                .checked_mul(st)
                .and_then(|x| x.checked_mul(sv))
                .zip(c.checked_mul(sv));
            let theta_sum: f64 = g.theta.iter().sum();
            // The first field at fault, named.
            let problem = if c == 0 || st == 0 || sv == 0 {
                Some("components, t_len and vars must each be at least 1".to_string())
            } else if sizes.is_none_or(|(mu, s2)| g.mu.len() != mu || g.s2.len() != s2) {
                Some(format!(
                    "mu has {} and s2 {} values for {c} components x {st} time steps x {sv} variables",
                    g.mu.len(),
                    g.s2.len()
                ))
            } else if g.theta.len() != c {
                Some(format!(
                    "theta has {} weights for {c} components",
                    g.theta.len()
                ))
            } else if let Some(&var) = g.vars.iter().find(|&&var| var >= m.v) {
                Some(format!(
                    "vars names variable {var} of a model of {} variables",
                    m.v
                ))
            } else if g.t_start.checked_add(st).is_none_or(|end| end > m.t) {
                Some(format!(
                    "t_start {} + t_len {st} runs past the model's {} time steps",
                    g.t_start, m.t
                ))
            } else if let Some(s) = g.s2.iter().find(|s| !(**s > 0.0 && s.is_finite())) {
                Some(format!(
                    "s2 holds {s}: variances must be positive and finite"
                ))
            } else if let Some(x) = g.mu.iter().find(|x| !x.is_finite()) {
                Some(format!("mu holds {x}"))
            } else if let Some(p) = g.theta.iter().find(|p| !(p.is_finite() && **p >= 0.0)) {
                Some(format!("theta holds {p}: weights must be finite and >= 0"))
            } else if (theta_sum - 1.0).abs() > 1e-6 {
                Some(format!("theta sums to {theta_sum}, not 1"))
            } else {
                None
            };
            if let Some(problem) = problem {
                return Err(KernelError::Model(format!("mixture {k}: {problem}")));
            }
        }
        Ok(m)
    }
}

/// The TCK from per-mixture posteriors: `K = sum_q normalise(Q_q) normalise(Q_q)ᵀ`.
///
/// ```
/// use ndarray::array;
/// let q1 = array![[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]];
/// let q2 = array![[0.9, 0.1, 0.0], [0.8, 0.2, 0.0], [0.0, 0.0, 1.0]];
/// let k = unioma_kernels::tck::kernel_from_posteriors(&[q1, q2]);
/// assert!((k[[0, 1]] - 1.698099).abs() < 1e-6);
/// ```
pub fn kernel_from_posteriors(qs: &[Array2<f64>]) -> Array2<f64> {
    let n = qs.first().map_or(0, |q| q.nrows());
    let mut k = Array2::zeros((n, n));
    for q in qs {
        let mut z = q.clone();
        for mut row in z.rows_mut() {
            let norm = row.dot(&row).sqrt();
            if norm > 0.0 {
                row /= norm;
            }
        }
        k += &z.dot(&z.t());
    }
    k
}

#[allow(clippy::too_many_arguments)]
fn fit_gmm(
    x: &Series<'_>,
    n: usize,
    comps: usize,
    (min_v, max_v): (usize, usize),
    (min_t, max_t): (usize, usize),
    opts: &TckOptions,
    rng: &mut ChaCha8Rng,
) -> Gmm {
    let (t, v) = (x.t, x.v);
    let a0 = rng.random_range(0.001..1.0);
    let b0 = rng.random_range(0.005..0.2);
    let n0 = rng.random_range(0.001..0.2);
    let sn = if n > 100 {
        rng.random_range(((opts.min_n * n as f64).round() as usize).clamp(1, n)..=n)
    } else {
        ((0.9 * n as f64).round() as usize).clamp(1, n)
    };
    let mut sub: Vec<usize> = sample(rng, n, sn).into_vec();
    sub.sort_unstable();
    let sv = rng.random_range(min_v..=max_v);
    let mut vars: Vec<usize> = sample(rng, v, sv).into_vec();
    vars.sort_unstable();
    let t1 = rng.random_range(0..=t - min_t);
    let t2 = rng.random_range(t1 + min_t..=t.min(t1 + max_t));
    let st = t2 - t1;

    // Subset values `[n][v][t]` (time contiguous), mask, empirical prior moments.
    let subset = SubSeries::extract(x, &sub, &vars, t1, st);
    let (sx, r) = (&subset.sx, &subset.r);
    let idx = |a: usize, k: usize, tt: usize| (a * sv + k) * st + tt;
    let mut mu0 = vec![0.0; sv * st];
    let mut s2_0 = vec![1.0; sv];
    for k in 0..sv {
        let (mut sum, mut cnt) = (0.0, 0.0);
        for tt in 0..st {
            let (mut s, mut c) = (0.0, 0.0);
            for a in 0..sn {
                s += sx[idx(a, k, tt)] * r[idx(a, k, tt)];
                c += r[idx(a, k, tt)];
            }
            mu0[k * st + tt] = if c > 0.0 { s / c } else { f64::NAN };
            sum += s;
            cnt += c;
        }
        let mean = if cnt > 0.0 { sum / cnt } else { 0.0 };
        for m in &mut mu0[k * st..(k + 1) * st] {
            if m.is_nan() {
                *m = mean;
            }
        }
        let mut ss = 0.0;
        for a in 0..sn {
            for tt in 0..st {
                ss += r[idx(a, k, tt)] * (sx[idx(a, k, tt)] - mean).powi(2);
            }
        }
        let sd = if cnt > 1.0 {
            (ss / (cnt - 1.0)).sqrt()
        } else {
            0.0
        };
        s2_0[k] = if sd > 1e-12 { sd * sd } else { 1.0 };
    }
    // Prior time covariances S_v = s_v b0 exp(-a0 (t - t')²), ridged when ill-conditioned.
    let mut inv_s0 = Vec::with_capacity(sv);
    let mut inv_s0_mu0 = Vec::with_capacity(sv);
    for k in 0..sv {
        let s0 = s2_0[k].sqrt();
        let mut s = DMatrix::from_fn(st, st, |a, b| {
            s0 * b0 * (-a0 * ((a as f64) - (b as f64)).powi(2)).exp()
        });
        let eig = s.clone().symmetric_eigenvalues();
        let (lo, hi) = eig.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &e| {
            (lo.min(e), hi.max(e))
        });
        if !(lo > 0.0 && hi / lo < 1e8) {
            let ridge = 0.1 * s[(0, 0)];
            for d in 0..st {
                s[(d, d)] += ridge;
            }
        }
        let inv = s
            .clone()
            .cholesky()
            .map(|c| c.inverse())
            .unwrap_or_else(|| DMatrix::identity(st, st) / s[(0, 0)]);
        let m0 = DVector::from_column_slice(&mu0[k * st..(k + 1) * st]);
        inv_s0_mu0.push(&inv * m0);
        inv_s0.push(inv);
    }

    let mut gmm = Gmm {
        components: comps,
        vars,
        t_start: t1,
        t_len: st,
        mu: vec![0.0; comps * sv * st],
        s2: vec![0.0; comps * sv],
        theta: vec![1.0 / comps as f64; comps],
    };
    let mut q = vec![0.0; sn * comps];
    let mut ll = vec![0.0; comps];
    let obs: Vec<f64> = (0..sn * sv)
        .map(|ak| r[ak * st..(ak + 1) * st].iter().sum())
        .collect();
    let (mut var1, mut var2) = (vec![0.0; sv], vec![0.0; sv]);
    let (mut diag, mut rhs) = (vec![0.0; sv * st], vec![0.0; sv * st]);
    let mut a_mat = DMatrix::zeros(st, st);
    for it in 0..opts.iterations {
        if it == 0 {
            for a in 0..sn {
                let c = rng.random_range(0..comps);
                q[a * comps + c] = 1.0;
            }
        } else {
            let consts = log_constants(&gmm);
            for a in 0..sn {
                subset.log_joint(&gmm, &consts, a, &mut ll);
                softmax_into(&ll, &mut q[a * comps..(a + 1) * comps]);
            }
        }
        for c in 0..comps {
            let nc: f64 = (0..sn).map(|a| q[a * comps + c]).sum();
            gmm.theta[c] = nc / sn as f64;
            // Sufficient statistics of component c; the variance uses the current means (as
            // the reference does), then the means are solved with the new variance.
            var1.iter_mut().for_each(|x| *x = 0.0);
            var2.iter_mut().for_each(|x| *x = 0.0);
            diag.iter_mut().for_each(|x| *x = 0.0);
            rhs.iter_mut().for_each(|x| *x = 0.0);
            for a in 0..sn {
                let w = q[a * comps + c];
                if w == 0.0 {
                    continue;
                }
                for k in 0..sv {
                    var2[k] += w * obs[a * sv + k];
                    let base = (a * sv + k) * st;
                    let (xs, rs) = (&sx[base..base + st], &r[base..base + st]);
                    let mu = &gmm.mu[(c * sv + k) * st..(c * sv + k + 1) * st];
                    let (dg, rh) = (
                        &mut diag[k * st..(k + 1) * st],
                        &mut rhs[k * st..(k + 1) * st],
                    );
                    let mut v1 = 0.0;
                    for tt in 0..st {
                        let d = xs[tt] - mu[tt];
                        v1 += rs[tt] * d * d;
                        dg[tt] += rs[tt] * w;
                        rh[tt] += w * rs[tt] * xs[tt];
                    }
                    var1[k] += w * v1;
                }
            }
            for k in 0..sv {
                let s2 = (n0 * s2_0[k] + var1[k]) / (n0 + var2[k]);
                gmm.s2[c * sv + k] = s2;
                a_mat.copy_from(&inv_s0[k]);
                for tt in 0..st {
                    a_mat[(tt, tt)] += diag[k * st + tt] / s2;
                }
                let b = DVector::from_fn(st, |tt, _| inv_s0_mu0[k][tt] + rhs[k * st + tt] / s2);
                let sol = match a_mat.clone().cholesky() {
                    Some(ch) => ch.solve(&b),
                    None => {
                        for tt in 0..st {
                            a_mat[(tt, tt)] += 1e-3;
                        }
                        a_mat.clone().lu().solve(&b).unwrap_or_else(|| {
                            DVector::from_column_slice(&mu0[k * st..(k + 1) * st])
                        })
                    }
                };
                gmm.mu[(c * sv + k) * st..(c * sv + k + 1) * st].copy_from_slice(sol.as_slice());
            }
        }
    }
    gmm
}

/// Rows, variables and a window of series in `[n][v][t]` layout (time contiguous), with the
/// observation mask `r` (1 observed, 0 missing; missing values are stored as 0).
struct SubSeries {
    sx: Vec<f64>,
    r: Vec<f64>,
    st: usize,
    sv: usize,
}

impl SubSeries {
    fn extract(x: &Series<'_>, rows: &[usize], vars: &[usize], t1: usize, st: usize) -> SubSeries {
        let sv = vars.len();
        let mut sx = vec![0.0; rows.len() * sv * st];
        let mut r = vec![0.0; rows.len() * sv * st];
        for (a, &i) in rows.iter().enumerate() {
            for (k, &var) in vars.iter().enumerate() {
                for tt in 0..st {
                    let val = x.at(i, t1 + tt, var);
                    if !val.is_nan() {
                        sx[(a * sv + k) * st + tt] = val;
                        r[(a * sv + k) * st + tt] = 1.0;
                    }
                }
            }
        }
        SubSeries { sx, r, st, sv }
    }

    fn log_joint(&self, g: &Gmm, consts: &LogConstants, a: usize, out: &mut [f64]) {
        let (st, sv) = (self.st, self.sv);
        for (c, o) in out.iter_mut().enumerate() {
            let mut s = consts.log_theta[c];
            for k in 0..sv {
                let (norm, inv2) = consts.gauss[c * sv + k];
                let base = (a * sv + k) * st;
                let (xs, rs) = (&self.sx[base..base + st], &self.r[base..base + st]);
                let mu = &g.mu[(c * sv + k) * st..(c * sv + k + 1) * st];
                let mut acc = 0.0;
                for tt in 0..st {
                    let d = xs[tt] - mu[tt];
                    // Missing entries have r = 0 and drop out.
                    acc += rs[tt] * (norm - d * d * inv2).max(LOG_DENSITY_FLOOR);
                }
                s += acc;
            }
            *o = s;
        }
    }
}
