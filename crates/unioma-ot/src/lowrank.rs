//! Low-rank Gromov–Wasserstein between point clouds (Scetbon, Peyré and Cuturi, "Linear-Time
//! Gromov Wasserstein Distances using Low Rank Couplings and Costs", ICML 2022), with POT's
//! options, defaults and conventions (`ot.gromov.lowrank_gromov_wasserstein_samples`).
//!
//! The structures are the squared Euclidean distances of each cloud, kept factorised:
//! `A = A1 A2ᵀ` with `A1 = [|x|², 1, -2x]` and `A2 = [1, |x|², x]`, so `N x (d + 2)` numbers per
//! side. The coupling is `P = Q diag(1/g) Rᵀ` with `Q` (`n x r`), `R` (`m x r`) non-negative,
//! `Q 1 = a`, `R 1 = b`, `Qᵀ 1 = Rᵀ 1 = g >= alpha`. Each iteration is a mirror-descent step
//! on `(Q, R, g)` followed by a KL projection onto that set by Dykstra's algorithm. Every
//! product is taken between the `N x (d + 2)` and `N x r` factors, so an iteration costs
//! `O(N r (d + r))` time and the memory stays linear in `N`: `P` is never formed in the solver
//! ([`LowRankGwResult::plan`] forms it on request).
//!
//! The objective is POT's square-loss GW, `sum_{ijkl} (A_ik - B_jl)² P_ij P_kl`
//! `= pᵀ (A∘A) p + qᵀ (B∘B) q - 2 <P, A P B>` with `p`, `q` the marginals of `P`.

use ndarray::linalg::general_mat_mul;
use ndarray::{Array1, Array2, ArrayView1, ArrayView2, Axis};

use crate::error::{OtError, Result};
use crate::validate;

/// How the mirror-descent step `gamma` is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum GammaInit {
    /// Every iteration `10 / G²`, `G` the largest entry in magnitude of the three gradients
    /// (POT's default).
    #[default]
    Rescale,
    /// Fixed `1 / (2L)` with the smoothness bound `L = 27 |A1|_F |A2|_F / alpha⁴` of the
    /// paper (`A1`, `A2` the source factors as POT forms them). With the default `alpha` the
    /// step is vanishingly small.
    Theory,
}

impl std::str::FromStr for GammaInit {
    type Err = OtError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "rescale" => Ok(GammaInit::Rescale),
            "theory" => Ok(GammaInit::Theory),
            other => Err(OtError::InvalidOption {
                name: "gamma_init",
                reason: format!("'{other}' is not one of rescale, theory"),
            }),
        }
    }
}

/// Options of the low-rank solver; defaults are POT 0.9.7's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowRankOptions {
    /// Rank `r` of the coupling, in `1..=min(n, m)`; `None` takes `min(n, m)` as POT does
    /// (then `Q` and `R` are `N x N`: pass a small rank for large clouds).
    pub rank: Option<usize>,
    /// Weight of the entropy of `(Q, R, g)` in the objective, `>= 0`.
    pub reg: f64,
    /// Lower bound on the entries of `g`, in `(0, 1/r]`.
    pub alpha: f64,
    /// Step-size rule of the mirror descent.
    pub gamma_init: GammaInit,
    /// Divide each cost factor by the square root of its largest entry (POT's
    /// `rescale_cost`): the source costs are then `s_A` times the squared distances and the
    /// target costs `s_B` times theirs, with `s_A`, `s_B <= 1` read from the coordinates as
    /// given (see [`LowRankGwResult::cost_scales`]).
    pub rescale_cost: bool,
    /// Stop when `(1/gamma)² (KL(Q|Q') + KL(Q'|Q) + the same for R and g)` between two
    /// iterates falls to this.
    pub stop_thr: f64,
    /// Cap on mirror-descent iterations (at least 1; one step is always taken, so the result
    /// is a projection onto the couplings even when `stop_thr >= 1`).
    pub max_iter: usize,
    /// Dykstra stops when the L1 errors of the two marginals sum to this: the plan's
    /// marginals are then within it of `a` and `b` (in L1, so in every entry too).
    pub stop_thr_dykstra: f64,
    /// Cap on Dykstra iterations per projection (at least 1).
    pub max_iter_dykstra: usize,
    /// Seed of the random start (POT's `seed_init`; the draws are this crate's own, so the
    /// start differs from POT's).
    pub seed: u64,
}

impl Default for LowRankOptions {
    fn default() -> Self {
        LowRankOptions {
            rank: None,
            reg: 0.0,
            alpha: 1e-10,
            gamma_init: GammaInit::Rescale,
            rescale_cost: true,
            stop_thr: 1e-4,
            max_iter: 1000,
            stop_thr_dykstra: 1e-3,
            max_iter_dykstra: 10_000,
            seed: 49,
        }
    }
}

impl LowRankOptions {
    /// Checks the options that do not depend on the rank.
    fn check(&self) -> Result<()> {
        for (name, v) in [
            ("reg", self.reg),
            ("stop_thr", self.stop_thr),
            ("stop_thr_dykstra", self.stop_thr_dykstra),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(OtError::InvalidOption {
                    name,
                    reason: format!("must be finite and >= 0, got {v}"),
                });
            }
        }
        if !(self.alpha.is_finite() && self.alpha > 0.0) {
            return Err(OtError::InvalidOption {
                name: "alpha",
                reason: format!("must be finite and > 0, got {}", self.alpha),
            });
        }
        for (name, v) in [
            ("max_iter", self.max_iter),
            ("max_iter_dykstra", self.max_iter_dykstra),
        ] {
            if v == 0 {
                return Err(OtError::InvalidOption {
                    name,
                    reason: "must be at least 1".into(),
                });
            }
        }
        Ok(())
    }
}

/// A start `(Q, R, g)` for [`lowrank_gromov_wasserstein_samples_from`]: entries finite and
/// positive, shapes `n x r`, `m x r` and `r`. It need not be a coupling (POT's random start
/// has rows summing to `a` and `b` only); the first step projects it.
#[derive(Debug, Clone, Copy)]
pub struct LowRankStart<'a> {
    /// `n x r`.
    pub q: ArrayView2<'a, f64>,
    /// `m x r`.
    pub r: ArrayView2<'a, f64>,
    /// Length `r`.
    pub g: ArrayView1<'a, f64>,
}

/// Outcome of a low-rank GW solve: the coupling `P = Q diag(1/g) Rᵀ` in factored form.
#[derive(Debug, Clone, PartialEq)]
pub struct LowRankGwResult {
    /// `n x r`, columns summing to `g`, rows to `a` (within the Dykstra threshold, when the
    /// projections converged: see [`Self::dykstra_unconverged`]).
    pub q: Array2<f64>,
    /// `m x r`, columns summing to `g`, rows to `b` (as `q`).
    pub r: Array2<f64>,
    /// Inner marginal, entries `>= alpha`, summing to `sum Q` (1 within the Dykstra
    /// threshold).
    pub g: Array1<f64>,
    /// [`Self::value_quad`] plus `reg` times the negative entropies `sum Q log Q + sum R log R
    /// + sum g log g`, as POT's `value` (equal to `value_quad` when `reg` is 0).
    pub value: f64,
    /// The square-loss GW objective of the returned plan on the costs the solver used (the
    /// rescaled ones under `rescale_cost`), with the plan's own marginals in the constant
    /// term (POT's `value_quad` puts `a` and `b` there, which differ from them by the Dykstra
    /// threshold).
    pub value_quad: f64,
    /// The same objective on the squared Euclidean distances of the clouds as given (equal to
    /// `value_quad` when `rescale_cost` is off): the figure to set against exact GW.
    pub value_unscaled: f64,
    /// `[s_A, s_B]`: the costs used are `s_A` and `s_B` times the squared distances.
    pub cost_scales: [f64; 2],
    /// Mirror-descent iterations run.
    pub iterations: usize,
    /// Whether `stop_thr` was met before `max_iter`.
    pub converged: bool,
    /// Dykstra iterations over all projections.
    pub dykstra_iterations: usize,
    /// Projections that stopped at `max_iter_dykstra` before meeting `stop_thr_dykstra`.
    pub dykstra_unconverged: usize,
}

impl LowRankGwResult {
    /// The dense `n x m` plan `Q diag(1/g) Rᵀ`: `n m` entries, for small problems and tests.
    pub fn plan(&self) -> Array2<f64> {
        let qd = &self.q / &self.g;
        qd.dot(&self.r.t())
    }

    /// The plan's row and column sums, `(P 1, Pᵀ 1)`, in `O((n + m) r)` without forming it.
    pub fn marginals(&self) -> (Array1<f64>, Array1<f64>) {
        plan_marginals(&self.q, &self.r, &self.g)
    }
}

/// Low-rank GW between the clouds `xs` (`n x d1`) and `xt` (`m x d2`; the dimensions may
/// differ), with their squared Euclidean distances as structures and weights `a`, `b`
/// (uniform when `None`), from a random start drawn with `opts.seed`.
///
/// Memory and time per iteration are linear in `n + m` for a fixed rank. Errors: an empty or
/// non-finite cloud, marginals of the wrong length, not positive or not summing to one, a rank
/// outside `1..=min(n, m)`, `alpha` outside `(0, 1/r]`, other options out of range, or a
/// numerical breakdown (costs whose squares overflow, a step that cannot be represented).
///
/// ```
/// use ndarray::array;
/// use unioma_ot::{lowrank_gromov_wasserstein_samples, LowRankOptions};
/// let xs = array![[0.0, 0.0], [1.0, 0.0], [0.0, 2.0], [3.0, 3.0]];
/// let xt = array![[0.0], [1.0], [2.5]];
/// let opts = LowRankOptions { rank: Some(2), ..Default::default() };
/// let r = lowrank_gromov_wasserstein_samples(xs.view(), xt.view(), None, None, &opts).unwrap();
/// assert_eq!((r.q.dim(), r.r.dim(), r.g.len()), ((4, 2), (3, 2), 2));
/// let (rows, cols) = r.marginals();
/// assert!(rows.iter().all(|v| (v - 0.25).abs() <= opts.stop_thr_dykstra));
/// assert!(cols.iter().all(|v| (v - 1.0 / 3.0).abs() <= opts.stop_thr_dykstra));
/// ```
pub fn lowrank_gromov_wasserstein_samples(
    xs: ArrayView2<'_, f64>,
    xt: ArrayView2<'_, f64>,
    a: Option<ArrayView1<'_, f64>>,
    b: Option<ArrayView1<'_, f64>>,
    opts: &LowRankOptions,
) -> Result<LowRankGwResult> {
    opts.check()?;
    let prob = Problem::new(xs, xt, a, b, opts.rescale_cost)?;
    let (n, m) = (prob.p.len(), prob.q.len());
    let rank = opts.rank.unwrap_or(n.min(m));
    check_rank(rank, n, m)?;
    check_alpha(opts.alpha, rank)?;
    let (q, r, g) = random_start(&prob.p, &prob.q, rank, opts.seed);
    solve(&prob, q, r, g, opts)
}

/// As [`lowrank_gromov_wasserstein_samples`], from a given start (a warm start, or POT's
/// random start to follow POT's iterates). The rank is the start's; `opts.rank` must be
/// `None` or equal to it.
pub fn lowrank_gromov_wasserstein_samples_from(
    xs: ArrayView2<'_, f64>,
    xt: ArrayView2<'_, f64>,
    a: Option<ArrayView1<'_, f64>>,
    b: Option<ArrayView1<'_, f64>>,
    start: LowRankStart<'_>,
    opts: &LowRankOptions,
) -> Result<LowRankGwResult> {
    opts.check()?;
    let prob = Problem::new(xs, xt, a, b, opts.rescale_cost)?;
    let (n, m) = (prob.p.len(), prob.q.len());
    let rank = start.g.len();
    if let Some(k) = opts.rank {
        if k != rank {
            return Err(OtError::InvalidOption {
                name: "rank",
                reason: format!("is {k}, but the start has rank {rank}"),
            });
        }
    }
    check_rank(rank, n, m)?;
    check_alpha(opts.alpha, rank)?;
    let q = start_factor(
        "start.q",
        start.q,
        n,
        rank,
        "rows of xs by the length of start.g",
    )?;
    let r = start_factor(
        "start.r",
        start.r,
        m,
        rank,
        "rows of xt by the length of start.g",
    )?;
    let g = start_factor("start.g", start.g.insert_axis(Axis(1)), rank, 1, "a vector")?;
    solve(&prob, q, r, g.remove_axis(Axis(1)), opts)
}

fn check_rank(rank: usize, n: usize, m: usize) -> Result<()> {
    if rank == 0 || rank > n.min(m) {
        return Err(OtError::InvalidOption {
            name: "rank",
            reason: format!("must be in 1..={} (min(n, m)), got {rank}", n.min(m)),
        });
    }
    Ok(())
}

/// Dykstra's projection has no solution when `alpha r > 1` (then no `g >= alpha` sums to 1).
fn check_alpha(alpha: f64, rank: usize) -> Result<()> {
    if alpha * rank as f64 > 1.0 {
        return Err(OtError::InvalidOption {
            name: "alpha",
            reason: format!(
                "must be at most 1/rank = {}, got {alpha}",
                1.0 / rank as f64
            ),
        });
    }
    Ok(())
}

/// A start factor copied, checked for shape and for finite, positive entries (the mirror step
/// takes their logarithms).
fn start_factor(
    name: &'static str,
    x: ArrayView2<'_, f64>,
    rows: usize,
    cols: usize,
    expected_from: &'static str,
) -> Result<Array2<f64>> {
    if x.dim() != (rows, cols) {
        return Err(OtError::MatrixShape {
            name,
            rows: x.nrows(),
            cols: x.ncols(),
            expected_rows: rows,
            expected_cols: cols,
            expected_from,
        });
    }
    for ((i, j), &v) in x.indexed_iter() {
        if !v.is_finite() {
            return Err(OtError::NonFinite {
                name,
                index: (i, j),
                value: v,
            });
        }
        if v <= 0.0 {
            return Err(OtError::InvalidOption {
                name,
                reason: format!("entry ({i}, {j}) is {v}; entries must be > 0"),
            });
        }
    }
    Ok(x.to_owned())
}

/// The validated problem: the two cost factorisations and the marginals.
struct Problem {
    a1: Array2<f64>,
    a2: Array2<f64>,
    b1: Array2<f64>,
    b2: Array2<f64>,
    p: Array1<f64>,
    q: Array1<f64>,
    /// `[s_A, s_B]`.
    scales: [f64; 2],
    /// `|A1|_F |A2|_F` of the source factors as POT forms them (uncentred), for
    /// [`GammaInit::Theory`].
    source_norms: f64,
}

impl Problem {
    fn new(
        xs: ArrayView2<'_, f64>,
        xt: ArrayView2<'_, f64>,
        a: Option<ArrayView1<'_, f64>>,
        b: Option<ArrayView1<'_, f64>>,
        rescale: bool,
    ) -> Result<Self> {
        let xs = cloud("xs", xs)?;
        let xt = cloud("xt", xt)?;
        let p = validate::marginal("a", a, xs.nrows(), "xs")?;
        let q = validate::marginal("b", b, xt.nrows(), "xt")?;
        let fs = SqEuclidFactors::new(&xs, rescale)?;
        let ft = SqEuclidFactors::new(&xt, rescale)?;
        Ok(Problem {
            a1: fs.f1,
            a2: fs.f2,
            b1: ft.f1,
            b2: ft.f2,
            p: Array1::from(p),
            q: Array1::from(q),
            scales: [fs.scale, ft.scale],
            source_norms: fs.norms,
        })
    }
}

/// A cloud copied, checked non-empty and finite.
fn cloud(name: &'static str, x: ArrayView2<'_, f64>) -> Result<Array2<f64>> {
    if x.nrows() == 0 {
        return Err(OtError::Empty { name });
    }
    let data = validate::finite_matrix(name, x)?;
    Ok(Array2::from_shape_vec(x.dim(), data).expect("the shape of the copied view"))
}

/// `D = F1 F2ᵀ` for the squared distances `D_ik = |x_i - x_k|²` of one cloud.
struct SqEuclidFactors {
    f1: Array2<f64>,
    f2: Array2<f64>,
    /// `s1 s2`: `F1 F2ᵀ = scale * D`.
    scale: f64,
    /// `|M1|_F |M2|_F` of POT's factors (scaled, uncentred).
    norms: f64,
}

impl SqEuclidFactors {
    /// `F1 = s1 [|c|², 1, -2c]`, `F2 = s2 [1, |c|², c]` for the centred points `c = x - mean`:
    /// the same `D` as POT's factors of `x` itself, without the cancellation of
    /// `|x_i|² + |x_k|² - 2 x_i·x_k` far from the origin. The scales are POT's: `1 / sqrt` of
    /// the largest entry of its factors `[|x|², 1, -2x]` and `[1, |x|², x]` of `x` as given.
    fn new(x: &Array2<f64>, rescale: bool) -> Result<Self> {
        let (n, d) = x.dim();
        let sq: Vec<f64> = x.rows().into_iter().map(|r| r.dot(&r)).collect();
        let max_sq = sq.iter().fold(0.0f64, |m, &v| m.max(v));
        if !max_sq.is_finite() {
            return Err(overflow());
        }
        let (max_x, max_neg2x) = x
            .iter()
            .fold((f64::NEG_INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.max(v), b.max(-2.0 * v))
            });
        let (s1, s2) = if rescale {
            let m1 = 1f64.max(max_sq).max(max_neg2x);
            let m2 = 1f64.max(max_sq).max(max_x);
            (1.0 / m1.sqrt(), 1.0 / m2.sqrt())
        } else {
            (1.0, 1.0)
        };
        let sum_sq: f64 = sq.iter().sum();
        let sum_sq2: f64 = sq.iter().map(|v| v * v).sum();
        let norms = s1
            * (sum_sq2 + n as f64 + 4.0 * sum_sq).sqrt()
            * s2
            * (n as f64 + sum_sq2 + sum_sq).sqrt();
        let mean = x.sum_axis(Axis(0)) / n as f64;
        let mut f1 = Array2::zeros((n, d + 2));
        let mut f2 = Array2::zeros((n, d + 2));
        for (i, xi) in x.rows().into_iter().enumerate() {
            let c = &xi - &mean;
            let c2 = c.dot(&c);
            f1[[i, 0]] = s1 * c2;
            f1[[i, 1]] = s1;
            f2[[i, 0]] = s2;
            f2[[i, 1]] = s2 * c2;
            for t in 0..d {
                f1[[i, t + 2]] = -2.0 * s1 * c[t];
                f2[[i, t + 2]] = s2 * c[t];
            }
        }
        Ok(SqEuclidFactors {
            f1,
            f2,
            scale: s1 * s2,
            norms,
        })
    }
}

fn overflow() -> OtError {
    OtError::Numerical {
        stage: "low-rank GW costs",
        reason: "the squared distances or their squares overflow f64; rescale the clouds".into(),
    }
}

fn breakdown(reason: &str) -> OtError {
    OtError::Numerical {
        stage: "low-rank GW mirror descent",
        reason: format!(
            "{reason}; the step rule needs costs of order 1 (rescale_cost shrinks large ones): \
             multiply the coordinates of clouds of diameter well below 1"
        ),
    }
}

/// SplitMix64 (Steele, Lea and Flood 2014): small, seedable, and enough for a start.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in `(0, 1)`.
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
    }
    /// Standard normal by Box–Muller.
    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// POT's random start: `g = |N(0,1)| + 1` normalised, `Q` and `R` entries `|N(0,1)| + 1` with
/// rows rescaled to `a` and `b`. Drawn in that order, row by row.
fn random_start(
    a: &Array1<f64>,
    b: &Array1<f64>,
    rank: usize,
    seed: u64,
) -> (Array2<f64>, Array2<f64>, Array1<f64>) {
    let mut rng = SplitMix64(seed);
    let mut g = Array1::from_shape_fn(rank, |_| rng.normal().abs() + 1.0);
    g /= g.sum();
    let mut factor = |w: &Array1<f64>| {
        let mut f = Array2::from_shape_fn((w.len(), rank), |_| rng.normal().abs() + 1.0);
        for (mut row, &wi) in f.rows_mut().into_iter().zip(w) {
            let s = row.sum();
            row *= wi / s;
        }
        f
    };
    let q = factor(a);
    let r = factor(b);
    (q, r, g)
}

/// POT's floor after each projection, which keeps the logarithms of the next step finite.
const FLOOR: f64 = 1e-16;

/// A coupling factor (`Q` or `R`) with its entrywise logarithm: the projection yields the
/// logarithm in closed form, so the step and the stopping rule take no logarithm per entry.
struct Factor {
    x: Array2<f64>,
    ln: Array2<f64>,
}

impl Factor {
    fn new(x: Array2<f64>) -> Self {
        let ln = x.mapv(f64::ln);
        Factor { x, ln }
    }

    /// Two arrays of this factor's shape, for [`solve`]'s first step.
    fn spare(&self) -> Factor {
        Factor {
            x: Array2::zeros(self.x.dim()),
            ln: Array2::zeros(self.x.dim()),
        }
    }

    /// `x + FLOOR` and its logarithm from that of `x`: `ln(x + f) = ln x + ln(1 + f/x)`, and
    /// `ln(1 + y) = y - y²/2 + y³/3` to within `y⁴/4 <= 2.5e-17` for `y <= 1e-4`.
    fn floored(mut self) -> Self {
        for (x, l) in slice_mut(&mut self.x)
            .iter_mut()
            .zip(slice_mut(&mut self.ln))
        {
            let y = FLOOR / *x;
            *l = if y <= 1e-4 {
                *l + y * (1.0 - y * (0.5 - y / 3.0))
            } else {
                (*x + FLOOR).ln()
            };
            *x += FLOOR;
        }
        self
    }

    /// `KL(x|y) + KL(y|x) = sum (x - y)(ln x - ln y)` (POT adds 1e-16 inside its logarithms,
    /// which matters only for entries whose ratio is below about 1e-14).
    fn sym_kl(&self, other: &Factor) -> f64 {
        let dx = slice(&self.x)
            .iter()
            .zip(slice(&other.x))
            .map(|(a, b)| a - b);
        let dl = slice(&self.ln)
            .iter()
            .zip(slice(&other.ln))
            .map(|(a, b)| a - b);
        dx.zip(dl).map(|(a, b)| a * b).sum()
    }
}

fn solve(
    prob: &Problem,
    q: Array2<f64>,
    r: Array2<f64>,
    mut g: Array1<f64>,
    opts: &LowRankOptions,
) -> Result<LowRankGwResult> {
    let theory_gamma = match opts.gamma_init {
        GammaInit::Rescale => None,
        GammaInit::Theory => Some(opts.alpha.powi(4) / (54.0 * prob.source_norms)),
    };
    let (mut q, mut r) = (Factor::new(q), Factor::new(r));
    // The arrays of the iterate before: the next step's kernels and their logarithms are
    // written into them, so an iteration allocates nothing of size N (with glibc's defaults,
    // arrays of a few hundred KiB are mapped fresh and page-faulted in every time).
    let mut spare = [q.spare(), r.spare()];
    let mut err = f64::INFINITY;
    let (mut iterations, mut dykstra_iterations, mut dykstra_unconverged) = (0, 0, 0);
    while iterations < opts.max_iter && err > opts.stop_thr {
        let [sq, sr] = spare;
        let step = mirror_step(prob, &q, &r, &g, opts.reg, theory_gamma, [sq.ln, sr.ln])?;
        let gamma = step.gamma;
        let proj = dykstra(step, &prob.p, &prob.q, opts, [sq.x, sr.x])?;
        dykstra_iterations += proj.iterations;
        dykstra_unconverged += usize::from(!proj.converged);
        let kl_g: f64 = proj
            .g
            .iter()
            .zip(&g)
            .map(|(&u, &v)| u * (u / v + FLOOR).ln() + v * (v / u + FLOOR).ln())
            .sum();
        err = (proj.q.sym_kl(&q) + proj.r.sym_kl(&r) + kl_g) / (gamma * gamma);
        if !err.is_finite() {
            return Err(breakdown("the change between iterates is not finite"));
        }
        let old_q = std::mem::replace(&mut q, proj.q.floored());
        let old_r = std::mem::replace(&mut r, proj.r.floored());
        g = proj.g + FLOOR;
        spare = [old_q, old_r];
        iterations += 1;
    }
    let (q, r) = (q.x, r.x);
    let (term_a, term_b, cross) = objective_terms(prob, &q, &r, &g);
    let value_quad = term_a + term_b - 2.0 * cross;
    let [sa, sb] = prob.scales;
    let value_unscaled = term_a / (sa * sa) + term_b / (sb * sb) - 2.0 * cross / (sa * sb);
    if !(value_quad.is_finite() && value_unscaled.is_finite()) {
        return Err(overflow());
    }
    let value = if opts.reg != 0.0 {
        let neg_entropy = |x: &[f64]| x.iter().map(|&v| v * (v + FLOOR).ln()).sum::<f64>();
        let h = neg_entropy(slice(&q))
            + neg_entropy(slice(&r))
            + neg_entropy(g.as_slice().expect("owned vector"));
        value_quad + opts.reg * h
    } else {
        value_quad
    };
    Ok(LowRankGwResult {
        q,
        r,
        g,
        value,
        value_quad,
        value_unscaled,
        cost_scales: prob.scales,
        iterations,
        converged: err <= opts.stop_thr,
        dykstra_iterations,
        dykstra_unconverged,
    })
}

/// Contiguous storage of an array this module built (standard layout).
fn slice(x: &Array2<f64>) -> &[f64] {
    x.as_slice().expect("standard-layout array")
}

fn slice_mut(x: &mut Array2<f64>) -> &mut [f64] {
    x.as_slice_mut().expect("standard-layout array")
}

/// The kernels of one mirror step, for the projection.
struct Step {
    /// `ln K1 = ln Q - gamma grad_Q`, each row shifted to a largest entry of 0.
    ln_k1: Array2<f64>,
    /// The same for `R`.
    ln_k2: Array2<f64>,
    /// `K3 = g ∘ exp(-gamma grad_g)`, divided by a common factor only when it would leave f64.
    k3: Array1<f64>,
    gamma: f64,
}

/// Gradients of `-2 <P, A P B>` (the rest of the objective is constant on the couplings) at
/// `P = Q D Rᵀ`, `D = diag(1/g)`, from products of the thin factors only (as POT, the
/// symmetric form `grad_P = -4 A P B`):
/// `grad_Q = -4 A P B R D`, `grad_R = -4 Bᵀ Pᵀ Aᵀ Q D`, `grad_g = -omega / g²` with
/// `omega = diag(Qᵀ (-4 A P B R))`; with entropy, `reg ln X` is added to each. Then the step
/// `K = X ∘ exp(-gamma grad)`.
/// `h` holds two arrays of `Q`'s and `R`'s shapes, which become the step's `ln K1`, `ln K2`.
#[allow(clippy::too_many_arguments)]
fn mirror_step(
    prob: &Problem,
    q: &Factor,
    r: &Factor,
    g: &Array1<f64>,
    reg: f64,
    theory_gamma: Option<f64>,
    h: [Array2<f64>; 2],
) -> Result<Step> {
    let (lq, q) = (&q.ln, &q.x);
    let (lr, r) = (&r.ln, &r.x);
    let dinv = g.mapv(f64::recip);
    let x = prob.a2.t().dot(q) * &dinv; // A2ᵀ Q D, k x r
    let y = r.t().dot(&prob.b1); // Rᵀ B1, r x l
    let z = prob.b2.t().dot(r); // B2ᵀ R, l x r
    let e = prob.a1.t().dot(q); // A1ᵀ Q, k x r
    let xw = x.dot(&y.dot(&z)) * -4.0; // -4 A2ᵀ P B R, k x r
    let s = x.t().dot(&e) * -4.0; // -4 D Qᵀ A Q, r x r
                                  // grad_Q = A1 (xw) D and grad_R = B2 (yᵀ s) D, each n x r.
    let [mut h1, mut h2] = h;
    general_mat_mul(1.0, &prob.a1, &xw, 0.0, &mut h1);
    h1 *= &dinv;
    general_mat_mul(1.0, &prob.b2, &y.t().dot(&s), 0.0, &mut h2);
    h2 *= &dinv;
    let omega: Array1<f64> = (&e * &xw).sum_axis(Axis(0));
    let mut h3: Array1<f64> = -&omega * &dinv * &dinv;
    if reg != 0.0 {
        h1.zip_mut_with(lq, |h, &l| *h += reg * l);
        h2.zip_mut_with(lr, |h, &l| *h += reg * l);
    }
    let gamma = match theory_gamma {
        Some(gamma) => gamma,
        None => {
            let max_abs = |x: &[f64]| x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let big = max_abs(slice(&h1))
                .max(max_abs(slice(&h2)))
                .max(max_abs(h3.as_slice().expect("owned vector")));
            if !big.is_finite() {
                return Err(breakdown("a gradient is not finite"));
            }
            // A zero gradient (and no entropy) leaves the iterate in place for any step.
            if big > 0.0 {
                10.0 / (big * big)
            } else {
                1.0
            }
        }
    };
    if !(gamma.is_finite() && gamma > 0.0) {
        return Err(breakdown("the step size is not a positive number"));
    }
    // Dividing a row of K1 or K2 by a constant changes neither the projection nor a single
    // Dykstra iterate (the row scaling u absorbs it), and keeps exp in range.
    for (h, l) in [(&mut h1, lq), (&mut h2, lr)] {
        for (mut hr, lr) in h.rows_mut().into_iter().zip(l.rows()) {
            hr.zip_mut_with(&lr, |h, &l| *h = -gamma * *h + l);
            let top = hr.fold(f64::NEG_INFINITY, |m, &v| m.max(v));
            if !top.is_finite() {
                return Err(breakdown("a mirror step is not finite"));
            }
            hr -= top;
        }
    }
    // On the couplings the entries of g sum to 1, so a common factor of K3 does not move the
    // projection either; it does move Dykstra's path through the bound alpha, so the factor
    // is applied only when exp would overflow or flush to zero.
    h3.zip_mut_with(g, |h, &v| *h = -gamma * (*h + reg * v.ln()) + v.ln());
    let top = h3.fold(f64::NEG_INFINITY, |m, &v| m.max(v));
    if !top.is_finite() {
        return Err(breakdown("the step on g is not finite"));
    }
    let shift = if top.abs() > 300.0 { top } else { 0.0 };
    h3.mapv_inplace(|v| (v - shift).exp());
    Ok(Step {
        ln_k1: h1,
        ln_k2: h2,
        k3: h3,
        gamma,
    })
}

/// A projected iterate.
struct Projection {
    q: Factor,
    r: Factor,
    g: Array1<f64>,
    iterations: usize,
    converged: bool,
}

/// `K v` for a row-major `n x r` kernel.
fn kernel_times(k: &[f64], rank: usize, v: &[f64], out: &mut [f64]) {
    for (o, row) in out.iter_mut().zip(k.chunks_exact(rank)) {
        *o = row.iter().zip(v).map(|(a, b)| a * b).sum();
    }
}

/// `Kᵀ u` for a row-major `n x r` kernel.
fn kernel_t_times(k: &[f64], rank: usize, u: &[f64], out: &mut [f64]) {
    out.fill(0.0);
    for (&ui, row) in u.iter().zip(k.chunks_exact(rank)) {
        for (o, kv) in out.iter_mut().zip(row) {
            *o += ui * kv;
        }
    }
}

/// `diag(u) K diag(v)` in place of `K`, and its logarithm in place of `ln K`.
fn scale_factor(mut k: Array2<f64>, mut ln_k: Array2<f64>, u: &[f64], v: &[f64]) -> Factor {
    let rank = v.len();
    let ln_v: Vec<f64> = v.iter().map(|x| x.ln()).collect();
    let rows = slice_mut(&mut k)
        .chunks_exact_mut(rank)
        .zip(slice_mut(&mut ln_k).chunks_exact_mut(rank));
    for ((row, ln_row), &ui) in rows.zip(u) {
        let ln_u = ui.ln();
        for (((x, l), vk), lv) in row.iter_mut().zip(ln_row).zip(v).zip(&ln_v) {
            *x *= ui * vk;
            *l += ln_u + lv;
        }
    }
    Factor { x: k, ln: ln_k }
}

/// Dykstra's algorithm for the KL projection of `(K1, K2, K3)` onto
/// `{(Q, R, g): Q 1 = a, R 1 = b, Qᵀ 1 = Rᵀ 1 = g, g >= alpha}` (Scetbon, Cuturi and Peyré
/// 2021, Algorithm 2), with POT's order of updates and stopping rule: the sum of the L1 errors
/// of `Q 1` and `R 1`. `Qᵀ 1 = Rᵀ 1 = g` holds exactly (to rounding) at every iterate.
/// `k` holds two arrays of the kernels' shapes, which become the projected `Q` and `R`.
fn dykstra(
    step: Step,
    a: &Array1<f64>,
    b: &Array1<f64>,
    opts: &LowRankOptions,
    k: [Array2<f64>; 2],
) -> Result<Projection> {
    let Step {
        ln_k1, ln_k2, k3, ..
    } = step;
    let [mut k1, mut k2] = k;
    for (k, ln_k) in [(&mut k1, &ln_k1), (&mut k2, &ln_k2)] {
        k.assign(ln_k);
        crate::linalg::exp_in_place(slice_mut(k));
    }
    let rank = k3.len();
    let (a, b) = (
        a.as_slice().expect("owned vector"),
        b.as_slice().expect("owned vector"),
    );
    let (n, m) = (a.len(), b.len());
    let alpha = opts.alpha;
    let mut g_tilde = k3.to_vec();
    let mut g = vec![0.0; rank];
    let (mut q3_1, mut q3_2) = (vec![1.0; rank], vec![1.0; rank]);
    let (mut v1, mut v2) = (vec![1.0; rank], vec![1.0; rank]);
    let (mut q1, mut q2) = (vec![1.0; rank], vec![1.0; rank]);
    let (mut t1, mut t2) = (vec![0.0; rank], vec![0.0; rank]);
    let (mut u1, mut u2) = (vec![0.0; n], vec![0.0; m]);
    let (mut kv1, mut kv2) = (vec![0.0; n], vec![0.0; m]);
    kernel_times(slice(&k1), rank, &v1, &mut kv1);
    kernel_times(slice(&k2), rank, &v2, &mut kv2);
    let mut converged = false;
    let mut iterations = 0;
    while iterations < opts.max_iter_dykstra {
        iterations += 1;
        for ((u, &w), kv) in u1.iter_mut().zip(a).zip(&kv1) {
            *u = w / kv;
        }
        for ((u, &w), kv) in u2.iter_mut().zip(b).zip(&kv2) {
            *u = w / kv;
        }
        for k in 0..rank {
            let gk = alpha.max(g_tilde[k] * q3_1[k]);
            q3_1[k] = g_tilde[k] * q3_1[k] / gk;
            g_tilde[k] = gk;
        }
        kernel_t_times(slice(&k1), rank, &u1, &mut t1);
        kernel_t_times(slice(&k2), rank, &u2, &mut t2);
        for k in 0..rank {
            let prod1 = v1[k] * q1[k] * t1[k];
            let prod2 = v2[k] * q2[k] * t2[k];
            g[k] = (g_tilde[k] * q3_2[k] * prod1 * prod2).cbrt();
            let (new_v1, new_v2) = (g[k] / t1[k], g[k] / t2[k]);
            q1[k] = v1[k] * q1[k] / new_v1;
            q2[k] = v2[k] * q2[k] / new_v2;
            q3_2[k] = g_tilde[k] * q3_2[k] / g[k];
            v1[k] = new_v1;
            v2[k] = new_v2;
            g_tilde[k] = g[k];
        }
        kernel_times(slice(&k1), rank, &v1, &mut kv1);
        kernel_times(slice(&k2), rank, &v2, &mut kv2);
        let l1 = |u: &[f64], kv: &[f64], w: &[f64]| -> f64 {
            u.iter()
                .zip(kv)
                .zip(w)
                .map(|((u, kv), w)| (u * kv - w).abs())
                .sum()
        };
        let err = l1(&u1, &kv1, a) + l1(&u2, &kv2, b);
        if !err.is_finite() {
            return Err(breakdown("the projection onto the couplings is not finite"));
        }
        if err <= opts.stop_thr_dykstra {
            converged = true;
            break;
        }
    }
    Ok(Projection {
        q: scale_factor(k1, ln_k1, &u1, &v1),
        r: scale_factor(k2, ln_k2, &u2, &v2),
        g: Array1::from(g),
        iterations,
        converged,
    })
}

/// `(P 1, Pᵀ 1)` for `P = Q diag(1/g) Rᵀ`.
fn plan_marginals(q: &Array2<f64>, r: &Array2<f64>, g: &Array1<f64>) -> (Array1<f64>, Array1<f64>) {
    let rows = q.dot(&(r.sum_axis(Axis(0)) / g));
    let cols = r.dot(&(q.sum_axis(Axis(0)) / g));
    (rows, cols)
}

/// `sum_ik (F1 F2ᵀ)²_ik w_i w_k = <F1ᵀ diag(w) F1, F2ᵀ diag(w) F2>` in `O(n k²)`.
fn squared_quad_form(f1: &Array2<f64>, f2: &Array2<f64>, w: &Array1<f64>) -> f64 {
    let w1 = f1 * &w.view().insert_axis(Axis(1));
    let w2 = f2 * &w.view().insert_axis(Axis(1));
    (f1.t().dot(&w1) * f2.t().dot(&w2)).sum()
}

/// `(pᵀ (A∘A) p, qᵀ (B∘B) q, <P, A P B>)` for the plan's own marginals `p`, `q`.
fn objective_terms(
    prob: &Problem,
    q: &Array2<f64>,
    r: &Array2<f64>,
    g: &Array1<f64>,
) -> (f64, f64, f64) {
    let (p_plan, q_plan) = plan_marginals(q, r, g);
    let term_a = squared_quad_form(&prob.a1, &prob.a2, &p_plan);
    let term_b = squared_quad_form(&prob.b1, &prob.b2, &q_plan);
    // <P, A P B> = tr(D (Qᵀ A Q) D (Rᵀ B R)).
    let dinv = g.mapv(f64::recip);
    let u = prob.a1.t().dot(q).t().dot(&prob.a2.t().dot(q)); // Qᵀ A Q
    let v = r.t().dot(&prob.b1).dot(&prob.b2.t().dot(r)); // Rᵀ B R
    let cross = (&u * &v.t())
        .indexed_iter()
        .map(|((k, l), x)| x * dinv[k] * dinv[l])
        .sum();
    (term_a, term_b, cross)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    fn dense_sqdist(x: &Array2<f64>) -> Array2<f64> {
        let n = x.nrows();
        Array2::from_shape_fn((n, n), |(i, k)| {
            let d = &x.row(i) - &x.row(k);
            d.dot(&d)
        })
    }

    #[test]
    fn factors_reproduce_the_squared_distances() {
        let x = array![[1e3, 2.0], [1e3 + 1.0, -1.0], [1e3 - 0.5, 0.25], [1e3, 0.0]];
        for rescale in [false, true] {
            let f = SqEuclidFactors::new(&x, rescale).unwrap();
            let d = f.f1.dot(&f.f2.t()) / f.scale;
            let err = (&d - &dense_sqdist(&x)).fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(err < 1e-12, "rescale {rescale}: {err}");
        }
        // POT's scales: 1 / sqrt(max [|x|², 1, -2x]) and 1 / sqrt(max [1, |x|², x]).
        let f = SqEuclidFactors::new(&x, true).unwrap();
        let max_sq = 1001.0f64.powi(2) + 1.0; // the second point
        assert!((f.scale - 1.0 / max_sq).abs() < 1e-18);
    }

    #[test]
    fn objective_terms_match_the_dense_objective() {
        let xs = array![[0.0, 0.0], [1.0, 0.5], [0.2, 2.0], [3.0, 1.0], [1.5, 1.5]];
        let xt = array![[0.0], [1.0], [2.5], [0.7]];
        let prob = Problem::new(xs.view(), xt.view(), None, None, false).unwrap();
        let (q, r, g) = random_start(&prob.p, &prob.q, 3, 7);
        let (ta, tb, cross) = objective_terms(&prob, &q, &r, &g);
        let p = (&q / &g).dot(&r.t());
        let (c1, c2) = (dense_sqdist(&xs), dense_sqdist(&xt));
        let mut dense = 0.0;
        for i in 0..5 {
            for j in 0..4 {
                for k in 0..5 {
                    for l in 0..4 {
                        dense += (c1[[i, k]] - c2[[j, l]]).powi(2) * p[[i, j]] * p[[k, l]];
                    }
                }
            }
        }
        let ours = ta + tb - 2.0 * cross;
        assert!((ours - dense).abs() < 1e-12 * dense, "{ours} vs {dense}");
    }

    #[test]
    fn dykstra_lands_on_the_couplings() {
        let prob = Problem::new(
            array![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [2.0, 2.0]].view(),
            array![[0.0], [1.0], [3.0]].view(),
            Some(array![0.1, 0.2, 0.3, 0.4].view()),
            None,
            true,
        )
        .unwrap();
        let (q, r, g) = random_start(&prob.p, &prob.q, 2, 1);
        let opts = LowRankOptions {
            stop_thr_dykstra: 1e-12,
            ..Default::default()
        };
        let (q, r) = (Factor::new(q), Factor::new(r));
        let (sq, sr) = (q.spare(), r.spare());
        let step = mirror_step(&prob, &q, &r, &g, 0.0, None, [sq.ln, sr.ln]).unwrap();
        let proj = dykstra(step, &prob.p, &prob.q, &opts, [sq.x, sr.x]).unwrap();
        // The closed-form logarithms are those of the entries.
        for f in [&proj.q, &proj.r] {
            let err = (&f.x.mapv(f64::ln) - &f.ln).fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(err < 1e-12, "{err}");
        }
        assert!(proj.converged);
        let err = |x: Array1<f64>, y: &Array1<f64>| (&x - y).fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(err(proj.q.x.sum_axis(Axis(1)), &prob.p) < 1e-12);
        assert!(err(proj.r.x.sum_axis(Axis(1)), &prob.q) < 1e-12);
        assert!(err(proj.q.x.sum_axis(Axis(0)), &proj.g) < 1e-14);
        assert!(err(proj.r.x.sum_axis(Axis(0)), &proj.g) < 1e-14);
        assert!(proj.g.iter().all(|&v| v >= opts.alpha));
    }
}
