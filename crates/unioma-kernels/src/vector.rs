//! Kernels on feature vectors: RBF with per-dimension standardisation and the median
//! heuristic, cosine and linear; normalisation to unit diagonal.

use ndarray::{Array1, Array2, ArrayView2, Axis};
use serde::{Deserialize, Serialize};

use crate::error::{check_finite, max_abs, pow2_scale, KernelError, Result};

/// Per-dimension standardisation, fitted on a training split and applied to any split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Standardizer {
    /// Mean of each dimension.
    pub mean: Vec<f64>,
    /// Standard deviation of each dimension (1 where the dimension is constant).
    pub std: Vec<f64>,
}

impl Standardizer {
    /// Fits on `x` (N×D, finite). Columns of extreme magnitude (beyond about 1e120 or below
    /// 1e-120) are measured in a scaled domain (divided by a power of two, exactly), so their
    /// mean and deviation are right instead of overflowing; a deviation beyond `f64::MAX` is
    /// refused.
    pub fn fit(x: ArrayView2<'_, f64>) -> Result<Self> {
        check_features("X", x)?;
        let n = x.nrows() as f64;
        let mut mean = Vec::with_capacity(x.ncols());
        let mut std = Vec::with_capacity(x.ncols());
        for (d, col) in x.columns().into_iter().enumerate() {
            let s = pow2_scale(max_abs(col.iter().copied()));
            let m = col.iter().map(|v| v / s).sum::<f64>() / n;
            let var = col.iter().map(|v| (v / s - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
            // A constant column (up to round-off of its mean) is left unscaled.
            let sd = var.sqrt();
            let sd = if sd > 1e-12 * m.abs().max(1.0) {
                sd * s
            } else {
                1.0
            };
            if !sd.is_finite() {
                return Err(KernelError::Range {
                    name: "X",
                    reason: format!(
                        "column {d}: the standard deviation exceeds f64's range (values up to {:e}); rescale the features",
                        max_abs(col.iter().copied())
                    ),
                });
            }
            mean.push(m * s);
            std.push(sd);
        }
        Ok(Standardizer { mean, std })
    }

    /// `(x - mean) / std`, checking the dimension count.
    pub fn transform(&self, x: ArrayView2<'_, f64>) -> Result<Array2<f64>> {
        check_features("X", x)?;
        if x.ncols() != self.mean.len() {
            return Err(KernelError::Shape {
                name: "X",
                got: x.shape().to_vec(),
                expected: format!("(N, {}) as fitted", self.mean.len()),
            });
        }
        let mut out = x.to_owned();
        for mut row in out.rows_mut() {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                let d = *v - m;
                // Halving both terms is exact and keeps the difference of two values near
                // f64::MAX finite.
                *v = if d.is_finite() {
                    d / s
                } else {
                    (*v / 2.0 - m / 2.0) / (s / 2.0)
                };
            }
        }
        Ok(out)
    }
}

fn check_features(name: &'static str, x: ArrayView2<'_, f64>) -> Result<()> {
    if x.nrows() == 0 || x.ncols() == 0 {
        return Err(KernelError::Empty { name });
    }
    check_finite(name, &x)
}

/// Squared Euclidean distances between the rows of `x`. Columns are centred first: distances
/// do not change, and the Gram-matrix form no longer cancels catastrophically on features with
/// a large offset. Distances beyond `f64::MAX` are `inf` (see [`rbf_kernel`], which works in
/// a scaled domain instead).
pub fn squared_distances(x: ArrayView2<'_, f64>) -> Array2<f64> {
    let (d2, s) = scaled_squared_distances(x);
    if s == 1.0 {
        d2
    } else {
        d2.mapv(|v| v * s * s)
    }
}

/// Squared distances of `x / s` and the power of two `s` (1 for ordinary magnitudes).
fn scaled_squared_distances(x: ArrayView2<'_, f64>) -> (Array2<f64>, f64) {
    let s = pow2_scale(max_abs(x.iter().copied()));
    if s == 1.0 {
        (unscaled_squared_distances(x), 1.0)
    } else {
        (unscaled_squared_distances(x.mapv(|v| v / s).view()), s)
    }
}

fn unscaled_squared_distances(x: ArrayView2<'_, f64>) -> Array2<f64> {
    let mean = x
        .mean_axis(Axis(0))
        .unwrap_or_else(|| Array1::zeros(x.ncols()));
    let xc = &x - &mean;
    let g = xc.dot(&xc.t());
    let n = x.nrows();
    Array2::from_shape_fn((n, n), |(i, j)| {
        if i == j {
            0.0
        } else {
            (g[[i, i]] + g[[j, j]] - 2.0 * g[[i, j]]).max(0.0)
        }
    })
}

/// `1 / median` of the off-diagonal squared distances.
pub fn median_gamma(d2: &Array2<f64>) -> Result<f64> {
    let n = d2.nrows();
    median_gamma_of(
        (0..n)
            .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
            .map(|(i, j)| d2[[i, j]])
            .collect(),
    )
}

/// `1 / median` of the pairwise squared distances `upper` (each pair once, in any order): what
/// [`median_gamma`] computes from the upper triangle of a distance matrix.
///
/// ```
/// use unioma_kernels::vector::median_gamma_of;
/// assert_eq!(median_gamma_of(vec![4.0, 1.0, 2.0]).unwrap(), 0.5);
/// assert_eq!(median_gamma_of(vec![4.0, 1.0, 3.0, 2.0]).unwrap(), 0.4);
/// ```
pub fn median_gamma_of(mut upper: Vec<f64>) -> Result<f64> {
    if upper.is_empty() {
        return Err(KernelError::Bandwidth("needs at least two samples".into()));
    }
    let mid = upper.len() / 2;
    upper.select_nth_unstable_by(mid, f64::total_cmp);
    let med = if upper.len() % 2 == 1 {
        upper[mid]
    } else {
        let lower = upper[..mid]
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lower + upper[mid])
    };
    if med > 0.0 {
        Ok(1.0 / med)
    } else {
        Err(KernelError::Bandwidth(
            "the median squared distance is 0 (most samples coincide); pass a gamma".into(),
        ))
    }
}

/// `exp(-gamma ||x_i - x_j||²)` on rows of `x` as given (standardise first where wanted);
/// `gamma` by the median heuristic when `None`. Returns the kernel and the gamma used.
///
/// Inputs of extreme magnitude (beyond about 1e120 or below 1e-120) are handled in a scaled
/// domain, where the kernel is computed exactly as for ordinary inputs; when the median
/// heuristic's gamma itself is outside `f64`'s normal range in the input's units, the kernel
/// is refused with [`KernelError::Range`] (standardise the features instead).
///
/// ```
/// use ndarray::array;
/// let x = array![[0.0], [1.0], [3.0]];
/// let (k, g) = unioma_kernels::rbf_kernel(x.view(), Some(0.5)).unwrap();
/// assert_eq!(g, 0.5);
/// assert!((k[[0, 1]] - (-0.5f64).exp()).abs() < 1e-15);
/// ```
pub fn rbf_kernel(x: ArrayView2<'_, f64>, gamma: Option<f64>) -> Result<(Array2<f64>, f64)> {
    check_features("X", x)?;
    if let Some(g) = gamma {
        if !(g.is_finite() && g > 0.0) {
            return Err(KernelError::InvalidOption {
                name: "gamma",
                reason: format!("must be finite and > 0, got {g}"),
            });
        }
    }
    let (d2, s) = scaled_squared_distances(x);
    if s == 1.0 {
        let gamma = match gamma {
            Some(g) => g,
            None => median_gamma(&d2)?,
        };
        let mut k = d2.mapv(|d| -gamma * d);
        unioma_ot::exp_in_place(k.as_slice_mut().expect("standard layout"));
        refuse_rounded_to_constant(&k, &d2, "the RBF kernel's gamma", gamma)?;
        return Ok((k, gamma));
    }
    // gamma ||x_i - x_j||² = (gamma s²) ||x_i/s - x_j/s||².
    let (gamma_s, gamma) = match gamma {
        Some(g) => (g * s * s, g),
        None => {
            let gs = median_gamma(&d2)?;
            let g = gs / s / s;
            if !g.is_normal() {
                return Err(KernelError::Range {
                    name: "X",
                    reason: format!(
                        "features reach {:e}: the median-heuristic gamma ({gs:e} / {s:e}²) is outside f64's range; standardise the features (no --raw) or pass a gamma",
                        max_abs(x.iter().copied())
                    ),
                });
            }
            (gs, g)
        }
    };
    let k = d2.mapv(|d| if d == 0.0 { 1.0 } else { (-gamma_s * d).exp() });
    refuse_rounded_to_constant(&k, &d2, "the RBF kernel's gamma", gamma)?;
    Ok((k, gamma))
}

/// A kernel whose every entry rounded to 1 although some points differ (a gamma so small that
/// `exp(-gamma d)` is 1 in f64) says nothing about the points: refused, as documented.
fn refuse_rounded_to_constant(
    k: &Array2<f64>,
    d2: &Array2<f64>,
    what: &str,
    gamma: f64,
) -> Result<()> {
    if k.iter().all(|&v| v == 1.0) && d2.iter().any(|&d| d > 0.0) {
        return Err(KernelError::Range {
            name: "X",
            reason: format!(
                "{what} {gamma:e} is so small that every entry of the kernel is 1 in f64 (a constant kernel); use a larger gamma or the median heuristic"
            ),
        });
    }
    Ok(())
}

/// Cosine similarity `<x_i, x_j> / (|x_i| |x_j|)`; a zero row is similar only to itself.
///
/// Rows of extreme magnitude are rescaled by a power of two first (the cosine does not change),
/// so their norms do not overflow or underflow.
pub fn cosine_kernel(x: ArrayView2<'_, f64>) -> Result<Array2<f64>> {
    check_features("X", x)?;
    let scales: Vec<f64> = x
        .rows()
        .into_iter()
        .map(|r| pow2_scale(max_abs(r.iter().copied())))
        .collect();
    let scaled;
    let x = if scales.iter().all(|&s| s == 1.0) {
        x
    } else {
        let mut y = x.to_owned();
        for (mut r, s) in y.rows_mut().into_iter().zip(&scales) {
            r.mapv_inplace(|v| v / s);
        }
        scaled = y;
        scaled.view()
    };
    let norms: Array1<f64> = x.rows().into_iter().map(|r| r.dot(&r).sqrt()).collect();
    let g = x.dot(&x.t());
    let n = x.nrows();
    Ok(Array2::from_shape_fn((n, n), |(i, j)| {
        if norms[i] > 0.0 && norms[j] > 0.0 {
            g[[i, j]] / (norms[i] * norms[j])
        } else if i == j {
            1.0
        } else {
            0.0
        }
    }))
}

/// Linear kernel `<x_i, x_j>`; refused with [`KernelError::Range`] when an inner product of
/// the (finite) inputs exceeds `f64`'s range.
pub fn linear_kernel(x: ArrayView2<'_, f64>) -> Result<Array2<f64>> {
    check_features("X", x)?;
    let k = x.dot(&x.t());
    if k.iter().all(|&v| v == 0.0) && x.iter().any(|&v| v != 0.0) {
        return Err(KernelError::Range {
            name: "X",
            reason: format!(
                "the linear kernel's inner products underflow to 0 in f64 (features reach only {:e}): every entry is 0; rescale or standardise the features",
                max_abs(x.iter().copied())
            ),
        });
    }
    if k.iter().any(|v| !v.is_finite()) {
        return Err(KernelError::Range {
            name: "X",
            reason: format!(
                "the linear kernel's inner products exceed f64's range (features reach {:e}); rescale or standardise the features",
                max_abs(x.iter().copied())
            ),
        });
    }
    Ok(k)
}

/// `K_ij / sqrt(K_ii K_jj)`, so the diagonal is 1 (entries with a non-positive diagonal are 0).
pub fn unit_diagonal(k: &Array2<f64>) -> Array2<f64> {
    let d: Vec<f64> = k
        .diag()
        .iter()
        .map(|v| if *v > 0.0 { v.sqrt() } else { 0.0 })
        .collect();
    Array2::from_shape_fn(k.dim(), |(i, j)| {
        if d[i] > 0.0 && d[j] > 0.0 {
            k[[i, j]] / (d[i] * d[j])
        } else {
            0.0
        }
    })
}
