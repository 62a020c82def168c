//! Input checks shared by every solver: shapes, finiteness, marginals.

use ndarray::{ArrayView1, ArrayView2};

use crate::error::{OtError, Result};

/// Tolerance on `|sum(p) - 1|` for a marginal to count as normalised.
pub const MARGINAL_SUM_TOL: f64 = 1e-8;

/// How far from 1 the sum of a marginal of `n` entries may be: [`MARGINAL_SUM_TOL`], or the
/// rounding of `n` float32 entries normalised in float32 (`n` float32 epsilons) when that is
/// larger. Accepted marginals are renormalised in float64, so plans' marginals stay exact.
///
/// ```
/// assert_eq!(unioma_ot::marginal_sum_tol(0), 1e-8);
/// assert!(unioma_ot::marginal_sum_tol(1000) > 1e-4);
/// ```
pub fn marginal_sum_tol(n: usize) -> f64 {
    MARGINAL_SUM_TOL.max(n as f64 * f32::EPSILON as f64)
}

/// Magnitudes beyond `2^400` (about 1e120) or below `2^-400` are computed in a scaled domain.
const SAFE_EXP: i32 = 400;

/// A power of two to divide values of largest magnitude `max_abs` by: 1 in the safe range
/// (ordinary inputs are used exactly as given), else about `max_abs`. Dividing by a power of
/// two is exact (only underflowing digits are lost), and the exact solvers' plans do not change
/// under a common scaling; squares and sums of squares of the scaled values stay within `f64`.
///
/// ```
/// assert_eq!(unioma_ot::pow2_scale(3.0), 1.0);
/// assert_eq!(unioma_ot::pow2_scale(1e300), 2f64.powi(996));
/// ```
pub fn pow2_scale(max_abs: f64) -> f64 {
    if !(max_abs.is_finite() && max_abs > 0.0) {
        return 1.0;
    }
    let e = max_abs.log2().floor() as i32;
    if (-SAFE_EXP..=SAFE_EXP).contains(&e) {
        1.0
    } else {
        2f64.powi(e.clamp(-1022, 1023))
    }
}

/// The position of the first NaN or infinite value of `values`, if any.
///
/// Scans blocks branch-free (they vectorise) and looks for the position only in a block that
/// holds one: a check of every input that costs a fraction of a pass over it.
///
/// ```
/// assert_eq!(unioma_ot::first_non_finite(&[1.0, 2.0, 3.0]), None);
/// assert_eq!(unioma_ot::first_non_finite(&[1.0, f64::NAN, f64::INFINITY]), Some(1));
/// ```
pub fn first_non_finite(values: &[f64]) -> Option<usize> {
    const BLOCK: usize = 256;
    values.chunks(BLOCK).enumerate().find_map(|(b, block)| {
        let bad = block.iter().fold(false, |bad, v| bad | !is_finite_bits(*v));
        bad.then(|| b * BLOCK + block.iter().position(|v| !v.is_finite()).unwrap_or(0))
    })
}

/// `v.is_finite()` as an integer comparison of its bits (which LLVM vectorises in a fold).
#[inline(always)]
fn is_finite_bits(v: f64) -> bool {
    (v.to_bits() & 0x7fff_ffff_ffff_ffff) < 0x7ff0_0000_0000_0000
}

/// Largest finite magnitude over matrices (0 when none).
pub(crate) fn max_abs<'a>(ms: impl IntoIterator<Item = ArrayView2<'a, f64>>) -> f64 {
    let mut m = 0.0f64;
    for a in ms {
        let v = match a.as_slice() {
            Some(s) => max_abs_slice(s),
            None => a.iter().fold(0.0, |m, &v| pick_abs(m, v)),
        };
        m = m.max(v);
    }
    m
}

/// `max(m, |v|)` over finite `v` only, as a select (vectorises; `|v| < INFINITY` skips NaN).
#[inline(always)]
fn pick_abs(m: f64, v: f64) -> f64 {
    let a = v.abs();
    if a < f64::INFINITY && a > m {
        a
    } else {
        m
    }
}

/// Largest finite magnitude of a slice (0 when none), in eight lanes.
pub(crate) fn max_abs_slice(s: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let mut chunks = s.chunks_exact(8);
    for c in &mut chunks {
        for (m, &v) in acc.iter_mut().zip(c) {
            *m = pick_abs(*m, v);
        }
    }
    let tail = chunks.remainder().iter().fold(0.0, |m, &v| pick_abs(m, v));
    acc.iter().fold(tail, |a, &v| a.max(v))
}

/// A square structure matrix copied to contiguous row-major storage, checked finite.
pub(crate) fn square_matrix(
    name: &'static str,
    c: ArrayView2<'_, f64>,
) -> Result<(Vec<f64>, usize)> {
    let (rows, cols) = c.dim();
    if rows == 0 || cols == 0 {
        return Err(OtError::Empty { name });
    }
    if rows != cols {
        return Err(OtError::NotSquare { name, rows, cols });
    }
    let data = finite_matrix(name, c)?;
    Ok((data, rows))
}

/// Any matrix copied to contiguous row-major storage, checked finite.
pub(crate) fn finite_matrix(name: &'static str, c: ArrayView2<'_, f64>) -> Result<Vec<f64>> {
    let cols = c.ncols();
    let data: Vec<f64> = match c.as_slice() {
        Some(s) => s.to_vec(),
        None => c.iter().copied().collect(),
    };
    if let Some(k) = first_non_finite(&data) {
        return Err(OtError::NonFinite {
            name,
            index: (k / cols.max(1), k % cols.max(1)),
            value: data[k],
        });
    }
    Ok(data)
}

/// A marginal of length `n`: uniform when absent; positive, finite and summing to one otherwise.
/// The returned vector is rescaled to sum to one in floating point.
pub(crate) fn marginal(
    name: &'static str,
    p: Option<ArrayView1<'_, f64>>,
    n: usize,
    against: &'static str,
) -> Result<Vec<f64>> {
    let Some(p) = p else {
        return Ok(vec![1.0 / n as f64; n]);
    };
    marginal_slice(name, &p.to_vec(), n, against)
}

/// As [`marginal`], for a slice.
pub(crate) fn marginal_slice(
    name: &'static str,
    p: &[f64],
    n: usize,
    against: &'static str,
) -> Result<Vec<f64>> {
    if p.len() != n {
        return Err(OtError::ShapeMismatch {
            name,
            got: p.len(),
            expected: n,
            against,
        });
    }
    for (i, &v) in p.iter().enumerate() {
        if !v.is_finite() {
            return Err(OtError::NonFinite {
                name,
                index: (i, 0),
                value: v,
            });
        }
        if v <= 0.0 {
            return Err(OtError::NonPositiveMass {
                name,
                index: i,
                value: v,
            });
        }
    }
    let sum: f64 = p.iter().sum();
    let tol = marginal_sum_tol(p.len());
    if (sum - 1.0).abs() > tol {
        return Err(OtError::NotNormalised { name, sum, tol });
    }
    Ok(p.iter().map(|v| v / sum).collect())
}

/// Checks that `plan` (row-major with `n2` columns) has finite, non-negative entries and row
/// sums `p` (the semi-relaxed problems' start plans, whose columns are free).
pub(crate) fn plan_rows(plan: &[f64], p: &[f64], n2: usize, tol: f64) -> Result<()> {
    // `0 <= v <= MAX` is false for NaN, infinities and negatives: one branch-free pass.
    let in_range = |v: f64| (0.0..=f64::MAX).contains(&v);
    let bad = plan.iter().fold(false, |bad, v| bad | !in_range(*v));
    if let Some(k) = bad.then(|| plan.iter().position(|v| !in_range(*v)).unwrap_or(0)) {
        return Err(OtError::InvalidOption {
            name: "init",
            reason: format!(
                "plan entry ({}, {}) is {}; entries must be finite and >= 0",
                k / n2,
                k % n2,
                plan[k]
            ),
        });
    }
    let row_err = plan
        .chunks_exact(n2)
        .zip(p)
        .map(|(r, pi)| (crate::linalg::sum(r) - pi).abs())
        .fold(0.0, f64::max);
    if row_err > tol {
        return Err(OtError::InfeasibleInit {
            axis: "row",
            error: row_err,
            tol,
        });
    }
    Ok(())
}

/// A matrix of shape `(n1, n2)` copied to contiguous row-major storage, checked finite
/// (the feature cost `M` of the fused problems).
pub(crate) fn cost_matrix(
    name: &'static str,
    m: ArrayView2<'_, f64>,
    n1: usize,
    n2: usize,
) -> Result<Vec<f64>> {
    let (rows, cols) = m.dim();
    if (rows, cols) != (n1, n2) {
        return Err(OtError::MatrixShape {
            name,
            rows,
            cols,
            expected_rows: n1,
            expected_cols: n2,
            expected_from: "rows of C1 by rows of C2",
        });
    }
    finite_matrix(name, m)
}

/// The trade-off `alpha` of a fused problem, in `[0, 1]`.
pub(crate) fn alpha(alpha: f64) -> Result<()> {
    if (0.0..=1.0).contains(&alpha) {
        Ok(())
    } else {
        Err(OtError::InvalidOption {
            name: "alpha",
            reason: format!("must be in [0, 1] (the weight of the GW term), got {alpha}"),
        })
    }
}

/// Checks that `plan` (n1×n2, row-major) has row sums `p` and column sums `q`.
pub(crate) fn plan_marginals(plan: &[f64], p: &[f64], q: &[f64], tol: f64) -> Result<()> {
    let (n1, n2) = (p.len(), q.len());
    plan_rows(plan, p, n2, tol)?;
    let mut col = vec![0.0; n2];
    for r in plan.chunks_exact(n2).take(n1) {
        for (c, v) in col.iter_mut().zip(r) {
            *c += v;
        }
    }
    let col_err = col
        .iter()
        .zip(q)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    if col_err > tol {
        return Err(OtError::InfeasibleInit {
            axis: "column",
            error: col_err,
            tol,
        });
    }
    Ok(())
}
