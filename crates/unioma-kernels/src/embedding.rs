//! The embedding kernel `K_z` of an encoder's outputs and the square-loss GW term
//! `d = GW(C*, K_z)` at a coupling held fixed, with its gradient with respect to the raw
//! embeddings in closed form: what a training step needs from `K_z`, in one pass on the host
//! instead of an autodiff graph of `N x N` operations.
//!
//! Rows are L2-normalised (`zn = z / max(|z|, 1e-12)`); `K_z` is RBF on
//! `d² = max(2 - 2 znᵢ·znⱼ, 0)` with `gamma = min(1 / median(d²), gamma_max)` (the median of the
//! `N (N - 1) / 2` pairwise values, held constant in the gradient), or `(1 + cos) / 2`.
//!
//! ```
//! use ndarray::array;
//! use unioma_kernels::embedding::{fixed_plan_term, Kernel};
//! let z = array![[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]];
//! let cstar = array![[1.0, 0.2, 0.5], [0.2, 1.0, 0.5], [0.5, 0.5, 1.0]];
//! let t = fixed_plan_term(cstar.view(), z.view(), None, Kernel::Cosine).unwrap();
//! assert!(t.value >= 0.0 && t.grad.dim() == (3, 2));
//! ```

use std::sync::OnceLock;

use ndarray::{Array2, ArrayView2, Axis};

use crate::error::{check_finite, KernelError, Result};

/// Below this norm a row is divided by it instead (torch's `clamp_min(1e-12)`).
pub const MIN_NORM: f64 = 1e-12;

/// Which `K_z`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Kernel {
    /// RBF on unit rows, median-heuristic gamma capped at `gamma_max`.
    ///
    /// Why the cap: freshly initialised encoders map all samples to nearly one direction, so
    /// the median distance is tiny and the median heuristic's gamma huge; the GW term's
    /// gradient grows with gamma and then swamps the contrastive loss.
    Rbf {
        /// The largest gamma (the trainer's `structure.embedding_gamma_max`, 16).
        gamma_max: f64,
    },
    /// `(1 + cos) / 2`.
    Cosine,
}

impl Kernel {
    fn check(self) -> Result<()> {
        match self {
            Kernel::Rbf { gamma_max } if !(gamma_max.is_finite() && gamma_max > 0.0) => {
                Err(KernelError::InvalidOption {
                    name: "gamma_max",
                    reason: format!("must be positive and finite, got {gamma_max}"),
                })
            }
            _ => Ok(()),
        }
    }
}

/// Unit rows `zn` of `z` and the norms they were divided by (clamped at [`MIN_NORM`]).
pub fn unit_rows(z: ArrayView2<'_, f64>) -> (Array2<f64>, Vec<f64>) {
    let norms: Vec<f64> = z
        .rows()
        .into_iter()
        .map(|r| r.dot(&r).sqrt().max(MIN_NORM))
        .collect();
    let mut zn = z.to_owned();
    for (mut row, &s) in zn.rows_mut().into_iter().zip(&norms) {
        row /= s;
    }
    (zn, norms)
}

/// The gradient with respect to `z` of a function of `zn = unit_rows(z)`, given its gradient
/// `g` with respect to `zn`: `(g - zn (zn·g)) / |z|` per row (`g / MIN_NORM` where the norm
/// was clamped: there `zn` is `z` scaled, not projected).
pub fn unit_rows_backward(
    zn: ArrayView2<'_, f64>,
    norms: &[f64],
    g: ArrayView2<'_, f64>,
) -> Array2<f64> {
    let mut out = g.to_owned();
    for ((mut o, u), &s) in out.rows_mut().into_iter().zip(zn.rows()).zip(norms) {
        if s > MIN_NORM {
            let radial = u.dot(&o);
            o.scaled_add(-radial, &u);
        }
        o /= s;
    }
    out
}

/// `f` of the upper triangle (with the diagonal) of a row-major `n x n` matrix; the lower
/// triangle left at zero.
fn upper_of(g: &[f64], n: usize, f: impl Fn(f64) -> f64) -> Array2<f64> {
    let mut out = Array2::zeros((n, n));
    let o = out.as_slice_mut().expect("standard layout");
    for i in 0..n {
        for j in i..n {
            o[i * n + j] = f(g[i * n + j]);
        }
    }
    out
}

/// Side of the square tiles in which the loops below read a matrix's columns: the column
/// reads then stay within a few cache lines.
const TILE: usize = 16;

/// Copies the upper triangle of a row-major `n x n` matrix onto its lower one.
fn mirror_lower(o: &mut [f64], n: usize) {
    for bi in (0..n).step_by(TILE) {
        for bj in (0..=bi).step_by(TILE) {
            for i in bi..(bi + TILE).min(n) {
                for j in bj..(bj + TILE).min(i) {
                    o[i * n + j] = o[j * n + i];
                }
            }
        }
    }
}

/// `o = pᵀ` of a row-major `n x n` matrix.
fn transpose_into(p: &[f64], o: &mut [f64], n: usize) {
    for bi in (0..n).step_by(TILE) {
        for bj in (0..n).step_by(TILE) {
            for i in bi..(bi + TILE).min(n) {
                let row = &mut o[i * n + bj..i * n + (bj + TILE).min(n)];
                for (j, v) in (bj..).zip(row.iter_mut()) {
                    *v = p[j * n + i];
                }
            }
        }
    }
}

/// An embedding kernel with what its gradient needs.
#[derive(Debug, Clone)]
pub struct UnitKernel {
    k: Array2<f64>,
    /// The RBF's clamped squared distances and gamma (`None`: the cosine kernel).
    rbf: Option<(Array2<f64>, f64)>,
}

impl UnitKernel {
    /// `K_z` of unit-row embeddings `zn` (`N x d`), built from the upper triangle of
    /// `zn znᵀ` and mirrored, so exactly symmetric.
    pub fn of(zn: ArrayView2<'_, f64>, kernel: Kernel) -> Self {
        let mut k = Self::upper(zn, kernel);
        k.mirror();
        k
    }

    /// [`UnitKernel::of`] with only the upper triangles (diagonal included) of `K` and `d²`
    /// filled in: what the pairing's term reads.
    fn upper(zn: ArrayView2<'_, f64>, kernel: Kernel) -> Self {
        let n = zn.nrows();
        let mut gram = zn.dot(&zn.t());
        // ndarray returns some products (one-column `zn`) in column-major order.
        if !gram.is_standard_layout() {
            gram = gram.as_standard_layout().into_owned();
        }
        let g = gram.as_slice().expect("standard layout");
        let gamma_max = match kernel {
            Kernel::Cosine => {
                return UnitKernel {
                    k: upper_of(g, n, |g| (g + 1.0) / 2.0),
                    rbf: None,
                }
            }
            Kernel::Rbf { gamma_max } => gamma_max,
        };
        // `d²` over the upper triangle in place of the Gram matrix, row by row, collecting the
        // median's candidates on the way. `+ 0.0` makes a clamped -0.0 into +0.0: then the
        // bits of every value order as the values do, and the median is an integer selection.
        let mut d2 = gram;
        let ds = d2.as_slice_mut().expect("standard layout");
        let mut upper: Vec<u64> = Vec::with_capacity(n * n.saturating_sub(1) / 2);
        for i in 0..n {
            let row = &mut ds[i * n + i..(i + 1) * n];
            for v in row.iter_mut() {
                *v = (2.0 - 2.0 * *v).max(0.0) + 0.0;
            }
            upper.extend(row[1..].iter().map(|d| d.to_bits()));
        }
        let med = if upper.is_empty() {
            1.0
        } else {
            let mid = upper.len() / 2;
            f64::from_bits(*upper.select_nth_unstable(mid).1)
        };
        drop(upper);
        let gamma = (1.0 / med.max(1e-12)).min(gamma_max);
        // The exp of the upper triangle (mirrored by `mirror`): `exp_in_place` maps equal
        // values to equal values wherever they sit, so `K` is what a pass over the whole
        // matrix gives, exactly symmetric.
        let mut k = Array2::<f64>::zeros((n, n));
        let ks = k.as_slice_mut().expect("standard layout");
        for i in 0..n {
            let (from, to) = (i * n + i, (i + 1) * n);
            for (kv, &d) in ks[from..to].iter_mut().zip(&ds[from..to]) {
                *kv = -gamma * d;
            }
            unioma_ot::exp_in_place(&mut ks[from..to]);
        }
        UnitKernel {
            k,
            rbf: Some((d2, gamma)),
        }
    }

    /// Copies the upper triangles of `K` (and `d²`) onto the lower ones.
    fn mirror(&mut self) {
        let n = self.k.nrows();
        mirror_lower(self.k.as_slice_mut().expect("standard layout"), n);
        if let Some((d2, _)) = self.rbf.as_mut() {
            mirror_lower(d2.as_slice_mut().expect("standard layout"), n);
        }
    }

    /// The pairing's term from the upper triangles alone: with `S = (C* + C*ᵀ) / N²` and
    /// uniform `q = 1 / N`, the value `Σ_ij (C*_ij - K_ij)² / N²` and the symmetric `A` of
    /// [`UnitKernel::gradient`], in one pass over `16 x 16` tiles of the upper triangle
    /// (each tile's mirror image read and written through a small transposed copy, so every
    /// inner loop runs over contiguous memory). Returns `(value, 2 A zn)`.
    fn pairing_term(&self, zn: ArrayView2<'_, f64>, c: &[f64]) -> (f64, Array2<f64>) {
        let n = self.k.nrows();
        let w = 1.0 / (n * n) as f64;
        let k = self.k.as_slice().expect("standard layout");
        let rbf = self
            .rbf
            .as_ref()
            .map(|(d2, gamma)| (d2.as_slice().expect("standard layout"), *gamma));
        let mut a = Array2::<f64>::zeros((n, n));
        let o = a.as_slice_mut().expect("standard layout");
        // Squared errors summed per tile column: lanes that vectorise, not one chain of adds.
        let (mut acc, mut diagonal) = ([0.0f64; TILE], 0.0);
        // `ct[r][s] = C*_ji` and `at[r][s] = A_ji` for `i = bi + r`, `j = bj + s`.
        let (mut ct, mut at) = ([[0.0f64; TILE]; TILE], [[0.0f64; TILE]; TILE]);
        for bi in (0..n).step_by(TILE) {
            let ei = (bi + TILE).min(n);
            for bj in (bi..n).step_by(TILE) {
                let ej = (bj + TILE).min(n);
                for j in bj..ej {
                    for i in bi..ei {
                        ct[i - bi][j - bj] = c[j * n + i];
                    }
                }
                for i in bi..ei {
                    let r = i - bi;
                    // On a diagonal tile, the entries right of the diagonal.
                    let from = if bi == bj { i + 1 } else { bj };
                    let (s0, row) = (from - bj, i * n);
                    let (kr, cr) = (&k[row + from..row + ej], &c[row + from..row + ej]);
                    let (ctr, atr) = (&ct[r][s0..ej - bj], &mut at[r][s0..ej - bj]);
                    let or = &mut o[row + from..row + ej];
                    let accr = &mut acc[s0..ej - bj];
                    for (((e, &kij), &cij), &cji) in accr.iter_mut().zip(kr).zip(cr).zip(ctr) {
                        let (e1, e2) = (cij - kij, cji - kij);
                        *e += e1 * e1 + e2 * e2;
                    }
                    match rbf {
                        None => {
                            for ((((a, t), &kij), &cij), &cji) in
                                or.iter_mut().zip(atr.iter_mut()).zip(kr).zip(cr).zip(ctr)
                            {
                                *a = 0.5 * w * (2.0 * kij - cij - cji);
                                *t = *a;
                            }
                        }
                        Some((d2, gamma)) => {
                            let dr = &d2[row + from..row + ej];
                            for (((((a, t), &kij), &cij), &cji), &d) in or
                                .iter_mut()
                                .zip(atr.iter_mut())
                                .zip(kr)
                                .zip(cr)
                                .zip(ctr)
                                .zip(dr)
                            {
                                let slope = if d > 0.0 { 2.0 * gamma * kij } else { 0.0 };
                                *a = slope * w * (2.0 * kij - cij - cji);
                                *t = *a;
                            }
                        }
                    }
                }
                for j in bj..ej {
                    let s = j - bj;
                    for i in bi..ei.min(j) {
                        o[j * n + i] = at[i - bi][s];
                    }
                }
            }
            for i in bi..ei {
                let e = c[i * n + i] - k[i * n + i];
                diagonal += e * e;
            }
        }
        let sum = acc.iter().sum::<f64>() + diagonal;
        (sum * w, a.dot(&zn) * 2.0)
    }

    /// `K_z`.
    pub fn kernel(&self) -> &Array2<f64> {
        &self.k
    }

    /// Consumes `self` for `K_z`.
    pub fn into_kernel(self) -> Array2<f64> {
        self.k
    }

    /// The RBF's gamma (`None` for the cosine kernel).
    pub fn gamma(&self) -> Option<f64> {
        self.rbf.as_ref().map(|(_, g)| *g)
    }

    /// `∂d/∂zn` of `d = Σ_ij K_ij² q_i q_j - 2 <K, P> + c` at a fixed plan with column
    /// marginals `q` (`P = Tᵀ C* T`), gamma held: `2 A zn` with
    /// `A_ij = (∂K_ij/∂G_ij) (2 q_i q_j K_ij - P_ij - P_ji)` for the Gram matrix
    /// `G = zn znᵀ`. The diagonal is left out: its gradient is radial, which the
    /// normalisation's backward removes; `d²`'s clamp at 0 passes no gradient where two
    /// embeddings coincide.
    pub fn gradient(&self, zn: ArrayView2<'_, f64>, pull: &Array2<f64>, q: &[f64]) -> Array2<f64> {
        let n = self.k.nrows();
        let p = pull.as_standard_layout();
        let p = p.as_slice().expect("standard layout");
        let mut a = Array2::<f64>::zeros((n, n));
        let o = a.as_slice_mut().expect("standard layout");
        transpose_into(p, o, n);
        for (v, &x) in o.iter_mut().zip(p) {
            *v += x;
        }
        self.gradient_from(zn, a, q)
    }

    /// `2 A zn` with `A` made in place of `S = P + Pᵀ` (exactly symmetric, as addition
    /// commutes), row by row over contiguous memory.
    fn gradient_from(&self, zn: ArrayView2<'_, f64>, mut a: Array2<f64>, q: &[f64]) -> Array2<f64> {
        let n = self.k.nrows();
        let k = self.k.as_slice().expect("standard layout");
        let o = a.as_slice_mut().expect("standard layout");
        let rbf = self
            .rbf
            .as_ref()
            .map(|(d2, gamma)| (d2.as_slice().expect("standard layout"), *gamma));
        for i in 0..n {
            let (row, krow) = (&mut o[i * n..(i + 1) * n], &k[i * n..(i + 1) * n]);
            let qi = q[i];
            match rbf {
                None => {
                    for ((a, &kij), &qj) in row.iter_mut().zip(krow).zip(q) {
                        *a = 0.5 * (2.0 * (qi * qj) * kij - *a);
                    }
                }
                Some((d2, gamma)) => {
                    let drow = &d2[i * n..(i + 1) * n];
                    for (((a, &kij), &qj), &d) in row.iter_mut().zip(krow).zip(q).zip(drow) {
                        let slope = if d > 0.0 { 2.0 * gamma * kij } else { 0.0 };
                        *a = slope * (2.0 * (qi * qj) * kij - *a);
                    }
                }
            }
            row[i] = 0.0;
        }
        a.dot(&zn) * 2.0
    }
}

/// The GW term of one modality's embeddings and its gradient ([`fixed_plan_term`]; `K_z`
/// is [`Embeddings::kernel`]).
#[derive(Debug, Clone)]
pub struct FixedPlanTerm {
    /// `d = GW(C*, K_z)` at the plan.
    pub value: f64,
    /// `∂d/∂z` with respect to the raw (not normalised) embeddings, `N x d`.
    pub grad: Array2<f64>,
}

/// One modality's embeddings made ready for [`Embeddings::term`]: checked, their unit rows
/// and `K_z`, so a caller that solves for the plan against `K_z` builds the kernel once.
#[derive(Debug, Clone)]
pub struct Embeddings {
    zn: Array2<f64>,
    norms: Vec<f64>,
    /// The upper triangles only: the pairing's term needs no more.
    unit: UnitKernel,
    /// The whole `K_z`, made when asked for.
    full: OnceLock<Array2<f64>>,
}

impl Embeddings {
    /// Unit rows and `K_z` of the raw embeddings `z` (`n x d`). Errors: an empty or
    /// non-finite `z`, a bad `gamma_max`.
    pub fn new(z: ArrayView2<'_, f64>, kernel: Kernel) -> Result<Self> {
        kernel.check()?;
        if z.nrows() == 0 || z.ncols() == 0 {
            return Err(KernelError::Empty { name: "z" });
        }
        check_finite("z", &z)?;
        let (zn, norms) = unit_rows(z);
        let unit = UnitKernel::upper(zn.view(), kernel);
        Ok(Embeddings {
            zn,
            norms,
            unit,
            full: OnceLock::new(),
        })
    }

    /// `K_z` (exactly symmetric).
    pub fn kernel(&self) -> &Array2<f64> {
        self.full.get_or_init(|| {
            let (mut k, n) = (self.unit.k.clone(), self.unit.k.nrows());
            mirror_lower(k.as_slice_mut().expect("standard layout"), n);
            k
        })
    }

    /// [`fixed_plan_term`] of these embeddings.
    pub fn term(
        mut self,
        cstar: ArrayView2<'_, f64>,
        plan: Option<ArrayView2<'_, f64>>,
    ) -> Result<FixedPlanTerm> {
        let n = cstar.nrows();
        if cstar.ncols() != n || n == 0 {
            return Err(KernelError::Shape {
                name: "cstar",
                got: cstar.shape().to_vec(),
                expected: "a non-empty square matrix".into(),
            });
        }
        check_finite("cstar", &cstar)?;
        let rows = self.zn.nrows();
        if let Some(t) = plan {
            if t.dim() != (n, rows) {
                return Err(KernelError::Shape {
                    name: "plan",
                    got: t.shape().to_vec(),
                    expected: format!("({n}, {rows}): consensus rows x embedding rows"),
                });
            }
            check_finite("plan", &t)?;
            if let Some((idx, &v)) = t.indexed_iter().find(|(_, &v)| v < 0.0) {
                return Err(KernelError::Range {
                    name: "plan",
                    reason: format!("negative mass {v} at {idx:?}"),
                });
            }
        } else if rows != n {
            return Err(KernelError::Shape {
                name: "z",
                got: self.zn.shape().to_vec(),
                expected: format!("{n} rows (the pairing of samples with the {n} x {n} consensus)"),
            });
        }
        let (value, g_zn) = match plan {
            None => {
                let c = cstar.as_standard_layout();
                self.unit
                    .pairing_term(self.zn.view(), c.as_slice().expect("standard layout"))
            }
            Some(t) => {
                self.unit.mirror();
                let k = self.unit.kernel();
                let p = t.sum_axis(Axis(1));
                let q = t.sum_axis(Axis(0));
                let pull = t.t().dot(&cstar).dot(&t);
                let cross: f64 = k.iter().zip(pull.iter()).map(|(a, b)| a * b).sum();
                let value = squares_form(cstar, p.as_slice().expect("contiguous"))
                    + squares_form(k.view(), q.as_slice().expect("contiguous"))
                    - 2.0 * cross;
                (
                    value,
                    self.unit
                        .gradient(self.zn.view(), &pull, q.as_slice().expect("contiguous")),
                )
            }
        };
        let grad = unit_rows_backward(self.zn.view(), &self.norms, g_zn.view());
        Ok(FixedPlanTerm { value, grad })
    }
}

/// `Σ_ij M_ij² w_i w_j`.
fn squares_form(m: ArrayView2<'_, f64>, w: &[f64]) -> f64 {
    m.outer_iter()
        .zip(w)
        .map(|(row, wi)| wi * row.iter().zip(w).map(|(v, wj)| v * v * wj).sum::<f64>())
        .sum()
}

/// The GW term at the pairing of samples of unit-row embeddings `zn` (`N x d`, rows already
/// normalised, as a trainer that normalises in its graph holds them) against `C*` (`N x N`):
/// `d = Σ_ij (C*_ij - K_ij)² / N²` and `∂d/∂zn`, gamma held; what [`fixed_plan_term`] computes
/// at the pairing before the normalisation's backward, from the upper triangles of `K_z` alone.
/// Errors: a `C*` that is not `N x N` or not finite, a bad `gamma_max`.
///
/// ```
/// use ndarray::array;
/// use unioma_kernels::embedding::{pairing_term_of_unit_rows, Kernel};
/// let zn = array![[1.0, 0.0], [0.0, 1.0]];
/// let cstar = array![[1.0, 0.5], [0.5, 1.0]];
/// let (d, grad) = pairing_term_of_unit_rows(cstar.view(), zn.view(), Kernel::Cosine).unwrap();
/// assert_eq!(d, 0.0);
/// assert!(grad.iter().all(|g| *g == 0.0));
/// ```
pub fn pairing_term_of_unit_rows(
    cstar: ArrayView2<'_, f64>,
    zn: ArrayView2<'_, f64>,
    kernel: Kernel,
) -> Result<(f64, Array2<f64>)> {
    kernel.check()?;
    let n = zn.nrows();
    if cstar.dim() != (n, n) || n == 0 {
        return Err(KernelError::Shape {
            name: "cstar",
            got: cstar.shape().to_vec(),
            expected: format!("({n}, {n}): the pairing of samples with {n} embeddings"),
        });
    }
    check_finite("cstar", &cstar)?;
    check_finite("zn", &zn)?;
    let c = cstar.as_standard_layout();
    let zn = zn.as_standard_layout();
    Ok(UnitKernel::upper(zn.view(), kernel)
        .pairing_term(zn.view(), c.as_slice().expect("standard layout")))
}

/// `d = Σ_ijkl (C*_ik - K_jl)² T_ij T_kl` for the embedding kernel `K_z` of the raw
/// embeddings `z` (`n x d`) against the consensus `C*` (`N x N`), at the plan `T` (`N x n`,
/// its marginals its own) or, with `None`, at the pairing of samples (`T = I / N`, where `d`
/// is the mean squared entrywise difference); with `∂d/∂z`, the plan and gamma held. A plan
/// from a solver depends on `K_z` only through its optimality, so by the envelope theorem this
/// is the gradient of the optimal value wherever the optimal plan is unique.
///
/// Errors name the argument: non-square or non-finite `cstar`, empty or non-finite `z`, a plan
/// of the wrong shape, non-finite or negative, a pairing with `z`'s rows not `N`, a bad
/// `gamma_max`.
pub fn fixed_plan_term(
    cstar: ArrayView2<'_, f64>,
    z: ArrayView2<'_, f64>,
    plan: Option<ArrayView2<'_, f64>>,
    kernel: Kernel,
) -> Result<FixedPlanTerm> {
    Embeddings::new(z, kernel)?.term(cstar, plan)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(rows: usize, cols: usize, seed: u64) -> Array2<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Array2::from_shape_fn((rows, cols), |_| rng.random_range(-1.0..1.0))
    }

    fn consensus(n: usize, seed: u64) -> Array2<f64> {
        let x = random(n, 3, seed);
        let (zn, _) = unit_rows(x.view());
        UnitKernel::of(zn.view(), Kernel::Rbf { gamma_max: 4.0 }).into_kernel()
    }

    /// Central differences of `fixed_plan_term`'s value against its gradient, gamma held
    /// (the median is recomputed at each probe, so the probes stay small and away from
    /// median swaps by using the cosine kernel or a capped gamma).
    fn check_gradient(kernel: Kernel, plan: Option<Array2<f64>>, seed: u64) {
        let n = 7;
        let c = consensus(n, seed);
        let z = random(n, 4, seed + 100);
        let t =
            fixed_plan_term(c.view(), z.view(), plan.as_ref().map(|p| p.view()), kernel).unwrap();
        let h = 1e-6;
        for i in 0..n {
            for j in 0..4 {
                let (mut up, mut down) = (z.clone(), z.clone());
                up[[i, j]] += h;
                down[[i, j]] -= h;
                let f = |z: &Array2<f64>| {
                    fixed_plan_term(c.view(), z.view(), plan.as_ref().map(|p| p.view()), kernel)
                        .unwrap()
                        .value
                };
                let fd = (f(&up) - f(&down)) / (2.0 * h);
                assert!(
                    (fd - t.grad[[i, j]]).abs() <= 1e-7 * (1.0 + fd.abs()),
                    "{kernel:?} at ({i}, {j}): finite difference {fd}, gradient {}",
                    t.grad[[i, j]]
                );
            }
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        // A gamma cap below every probe's median heuristic keeps gamma fixed.
        let capped = Kernel::Rbf { gamma_max: 0.3 };
        check_gradient(Kernel::Cosine, None, 1);
        check_gradient(capped, None, 2);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut plan = Array2::from_shape_fn((7, 7), |_| rng.random_range(0.0..1.0));
        plan /= plan.sum();
        check_gradient(Kernel::Cosine, Some(plan.clone()), 3);
        check_gradient(capped, Some(plan), 4);
    }

    #[test]
    fn pairing_equals_the_identity_plan() {
        // Sizes below, at and across the pairing pass's tiles; a consensus that is not
        // symmetric too (its transpose is read through the tiles' copies).
        for (n, seed) in [(6, 5), (16, 7), (37, 9), (50, 11)] {
            let mut c = consensus(n, seed);
            let skewed = &c + &(random(n, n, seed + 1) * 0.1);
            let z = random(n, 3, seed + 2);
            let eye = Array2::<f64>::eye(n) / n as f64;
            for kernel in [Kernel::Rbf { gamma_max: 16.0 }, Kernel::Cosine] {
                for cstar in [&c, &skewed] {
                    let a = fixed_plan_term(cstar.view(), z.view(), None, kernel).unwrap();
                    let b =
                        fixed_plan_term(cstar.view(), z.view(), Some(eye.view()), kernel).unwrap();
                    assert!(
                        (a.value - b.value).abs() < 1e-14 * (1.0 + b.value),
                        "n = {n}, {kernel:?}: {} against {}",
                        a.value,
                        b.value
                    );
                    let scale = 1.0 + b.grad.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                    assert!(
                        (&a.grad - &b.grad).iter().all(|d| d.abs() < 1e-13 * scale),
                        "n = {n}, {kernel:?}: gradients differ"
                    );
                }
            }
            // Two equal embeddings (d² = 0, no gradient through the clamp) at the pairing.
            c[[0, 1]] = 0.5;
            let mut z2 = z.clone();
            let row = z2.row(1).to_owned();
            z2.row_mut(0).assign(&row);
            let kernel = Kernel::Rbf { gamma_max: 16.0 };
            let a = fixed_plan_term(c.view(), z2.view(), None, kernel).unwrap();
            let b = fixed_plan_term(c.view(), z2.view(), Some(eye.view()), kernel).unwrap();
            assert!((a.value - b.value).abs() < 1e-14 * (1.0 + b.value));
            assert!((&a.grad - &b.grad).iter().all(|d| d.abs() < 1e-12));
        }
    }

    #[test]
    fn the_unit_row_pairing_term_is_the_kernels_gradient_at_c_over_n_squared() {
        for (n, seed) in [(7, 1), (37, 2)] {
            let (zn, _) = unit_rows(random(n, 5, seed).view());
            let cstar = &consensus(n, seed + 10) + &(random(n, n, seed + 20) * 0.05);
            for kernel in [Kernel::Rbf { gamma_max: 16.0 }, Kernel::Cosine] {
                let (d, g) = pairing_term_of_unit_rows(cstar.view(), zn.view(), kernel).unwrap();
                let k = UnitKernel::of(zn.view(), kernel);
                let w = 1.0 / (n * n) as f64;
                let want: f64 = (&cstar - k.kernel()).iter().map(|e| e * e).sum::<f64>() * w;
                let pull = &cstar * w;
                let want_g = k.gradient(zn.view(), &pull, &vec![1.0 / n as f64; n]);
                assert!(
                    (d - want).abs() <= 1e-14 * want,
                    "{kernel:?}: {d} against {want}"
                );
                let scale = want_g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                assert!((&g - &want_g).iter().all(|e| e.abs() <= 1e-13 * scale));
            }
        }
        let (zn, _) = unit_rows(random(4, 2, 3).view());
        let e = pairing_term_of_unit_rows(consensus(5, 1).view(), zn.view(), Kernel::Cosine);
        assert!(e
            .unwrap_err()
            .to_string()
            .contains("cstar has shape [5, 5]"));
    }

    #[test]
    fn the_kernel_is_whole_and_symmetric_before_and_after_a_term() {
        let z = random(37, 4, 21);
        let e = Embeddings::new(z.view(), Kernel::Rbf { gamma_max: 16.0 }).unwrap();
        let (zn, _) = unit_rows(z.view());
        let whole = UnitKernel::of(zn.view(), Kernel::Rbf { gamma_max: 16.0 }).into_kernel();
        assert_eq!(e.kernel(), &whole);
        assert_eq!(e.kernel(), &e.kernel().t());
    }

    #[test]
    fn one_dimensional_embeddings_make_a_kernel() {
        // ndarray returns the Gram matrix of a one-column `zn` in column-major order.
        let z = Array2::from_shape_vec((4, 1), vec![1.0, -2.0, 0.5, 3.0]).unwrap();
        for kernel in [Kernel::Rbf { gamma_max: 16.0 }, Kernel::Cosine] {
            let e = Embeddings::new(z.view(), kernel).unwrap();
            let k = e.kernel().clone();
            // Unit rows of one column are +-1: the kernel is 1 for equal signs.
            assert_eq!(k[[0, 2]], 1.0);
            assert!(k[[0, 1]] < 1.0 && (k[[0, 1]] - k[[1, 0]]).abs() == 0.0);
            let t = e.term(consensus(4, 3).view(), None).unwrap();
            assert!(t.value.is_finite() && t.grad.dim() == (4, 1));
        }
    }

    #[test]
    fn kernel_reference_values() {
        // Unit rows at 90 degrees: d² = 2, cos = 0. Median of one pair is 2: gamma 1/2.
        let zn = array![[1.0, 0.0], [0.0, 1.0]];
        let rbf = UnitKernel::of(zn.view(), Kernel::Rbf { gamma_max: 16.0 });
        assert_eq!(rbf.gamma(), Some(0.5));
        assert!((rbf.kernel()[[0, 1]] - (-1.0f64).exp()).abs() < 1e-15);
        let cos = UnitKernel::of(zn.view(), Kernel::Cosine);
        assert_eq!(cos.kernel(), &array![[1.0, 0.5], [0.5, 1.0]]);
        // Exactly symmetric, at a size whose rows end in a partial vector of exps.
        let k = UnitKernel::of(random(37, 5, 3).view(), Kernel::Rbf { gamma_max: 16.0 });
        assert_eq!(k.kernel(), &k.kernel().t());
        // Unit rows scaled by 3 have the same kernel; the gradient is 1/3 and tangential.
        let c = array![[1.0, 0.9], [0.9, 1.0]];
        let a = fixed_plan_term(c.view(), zn.view(), None, Kernel::Cosine).unwrap();
        let b = fixed_plan_term(c.view(), (zn.clone() * 3.0).view(), None, Kernel::Cosine).unwrap();
        assert_eq!(a.value, b.value);
        assert!((&a.grad - &(b.grad.clone() * 3.0))
            .iter()
            .all(|d| d.abs() < 1e-15));
        for (g, u) in a.grad.rows().into_iter().zip(zn.rows()) {
            assert!(g.dot(&u).abs() < 1e-15);
        }
    }

    #[test]
    fn refusals_name_the_argument() {
        let c = consensus(4, 1);
        let z = random(4, 2, 2);
        let k = Kernel::Cosine;
        let mut bad = z.clone();
        bad[[2, 1]] = f64::NAN;
        let e = fixed_plan_term(c.view(), bad.view(), None, k).unwrap_err();
        assert!(e.to_string().starts_with("z has a non-finite value"), "{e}");
        let e = fixed_plan_term(c.view(), random(5, 2, 3).view(), None, k).unwrap_err();
        assert!(e.to_string().contains("z has shape [5, 2]"), "{e}");
        let e =
            fixed_plan_term(c.view(), z.view(), Some(Array2::zeros((4, 3)).view()), k).unwrap_err();
        assert!(e.to_string().contains("plan has shape [4, 3]"), "{e}");
        let mut neg = Array2::<f64>::eye(4) / 4.0;
        neg[[0, 1]] = -0.1;
        let e = fixed_plan_term(c.view(), z.view(), Some(neg.view()), k).unwrap_err();
        assert!(e.to_string().contains("plan: negative mass"), "{e}");
        let e =
            fixed_plan_term(c.view(), z.view(), None, Kernel::Rbf { gamma_max: 0.0 }).unwrap_err();
        assert!(e.to_string().contains("gamma_max"), "{e}");
        let wide = Array2::<f64>::zeros((4, 3));
        let e = fixed_plan_term(wide.view(), z.view(), None, k).unwrap_err();
        assert!(e.to_string().contains("cstar has shape [4, 3]"), "{e}");
    }
}
