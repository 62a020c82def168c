//! Linear baselines on raw features: PCA and regularised canonical correlation analysis
//! (Hotelling 1936; ridge on each covariance as in Vinod 1976), the classic way to align two
//! views linearly before cross-modal retrieval.

use nalgebra::{DMatrix, SymmetricEigen};
use ndarray::{Array1, Array2, ArrayView2, Axis};

use crate::{EvalError, Result};

fn check(x: ArrayView2<'_, f64>, what: &'static str) -> Result<()> {
    if x.nrows() < 2 || x.ncols() == 0 {
        return Err(EvalError::Shape {
            what,
            reason: format!("needs at least 2 rows and 1 column, got {:?}", x.shape()),
        });
    }
    if let Some(row) = x
        .rows()
        .into_iter()
        .position(|r| r.iter().any(|v| !v.is_finite()))
    {
        return Err(EvalError::NonFinite { what, row });
    }
    Ok(())
}

/// The column means and the centred rows.
fn centred(x: ArrayView2<'_, f64>) -> (Array1<f64>, Array2<f64>) {
    let mean = x.mean_axis(Axis(0)).expect("rows checked");
    let c = &x - &mean;
    (mean, c)
}

/// Centred covariance `XᵀX / (n - 1)` and the column means.
fn covariance(x: ArrayView2<'_, f64>) -> (Array1<f64>, Array2<f64>) {
    let (mean, c) = centred(x);
    let cov = c.t().dot(&c) / (x.nrows() - 1) as f64;
    (mean, cov)
}

fn to_na(x: &Array2<f64>) -> DMatrix<f64> {
    DMatrix::from_fn(x.nrows(), x.ncols(), |i, j| x[[i, j]])
}

fn from_na(x: &DMatrix<f64>) -> Array2<f64> {
    Array2::from_shape_fn((x.nrows(), x.ncols()), |(i, j)| x[(i, j)])
}

/// Principal components fitted on one matrix, applied to any other with the same columns.
#[derive(Debug, Clone)]
pub struct Pca {
    mean: Array1<f64>,
    /// `(d, k)`: the leading eigenvectors of the covariance, largest first.
    components: Array2<f64>,
    /// Their eigenvalues (variances).
    pub variances: Vec<f64>,
}

impl Pca {
    /// Fits the `k` leading components of the rows of `x` (fewer when `x` has fewer columns
    /// or rows).
    ///
    /// ```
    /// use ndarray::array;
    /// let x = array![[0.0, 0.0], [1.0, 1.0], [2.0, 2.1], [3.0, 2.9]];
    /// let p = unioma_eval::cca::Pca::fit(x.view(), 1).unwrap();
    /// assert!(p.variances[0] > 3.0);
    /// ```
    pub fn fit(x: ArrayView2<'_, f64>, k: usize) -> Result<Self> {
        check(x, "pca input")?;
        let (mean, cov) = covariance(x);
        let eig = SymmetricEigen::new(to_na(&cov));
        let mut order: Vec<usize> = (0..eig.eigenvalues.len()).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let k = k.min(x.ncols()).min(x.nrows() - 1).max(1);
        let components =
            Array2::from_shape_fn((x.ncols(), k), |(i, j)| eig.eigenvectors[(i, order[j])]);
        let variances = order[..k].iter().map(|&j| eig.eigenvalues[j]).collect();
        Ok(Pca {
            mean,
            components,
            variances,
        })
    }

    /// Projects rows onto the components.
    pub fn transform(&self, x: ArrayView2<'_, f64>) -> Result<Array2<f64>> {
        if x.ncols() != self.mean.len() {
            return Err(EvalError::Shape {
                what: "pca transform",
                reason: format!("fitted on {} columns, got {}", self.mean.len(), x.ncols()),
            });
        }
        Ok((&x - &self.mean).dot(&self.components))
    }
}

/// Inverse square root of a symmetric positive definite matrix.
fn inv_sqrt(c: &Array2<f64>) -> Array2<f64> {
    let eig = SymmetricEigen::new(to_na(c));
    let d = DMatrix::from_diagonal(&eig.eigenvalues.map(|v| 1.0 / v.max(1e-300).sqrt()));
    from_na(&(&eig.eigenvectors * d * eig.eigenvectors.transpose()))
}

/// Regularised CCA between two views with paired rows.
#[derive(Debug, Clone)]
pub struct Cca {
    mean_x: Array1<f64>,
    mean_y: Array1<f64>,
    wx: Array2<f64>,
    wy: Array2<f64>,
    /// Canonical correlations on the fitting data, largest first.
    pub correlations: Vec<f64>,
}

impl Cca {
    /// Fits `k` canonical directions. Each covariance gets `ridge * trace / d` added to its
    /// diagonal, so the fit is defined when a view has more columns than rows.
    ///
    /// ```
    /// use ndarray::Array2;
    /// // y's first column is x's second: a perfect canonical correlation.
    /// let x = Array2::from_shape_fn((50, 2), |(i, j)| ((i * 7 + j * 13) % 11) as f64);
    /// let y = Array2::from_shape_fn((50, 2), |(i, j)| if j == 0 { x[[i, 1]] } else { ((i * 5) % 3) as f64 });
    /// let c = unioma_eval::cca::Cca::fit(x.view(), y.view(), 1, 1e-9).unwrap();
    /// assert!(c.correlations[0] > 0.999);
    /// ```
    pub fn fit(
        x: ArrayView2<'_, f64>,
        y: ArrayView2<'_, f64>,
        k: usize,
        ridge: f64,
    ) -> Result<Self> {
        check(x, "cca x")?;
        check(y, "cca y")?;
        if x.nrows() != y.nrows() {
            return Err(EvalError::Shape {
                what: "cca",
                reason: format!("x has {} rows, y {}", x.nrows(), y.nrows()),
            });
        }
        if !(ridge >= 0.0 && ridge.is_finite()) {
            return Err(EvalError::Shape {
                what: "cca ridge",
                reason: format!("must be finite and >= 0, got {ridge}"),
            });
        }
        let (mean_x, cx) = centred(x);
        let (mean_y, cy) = centred(y);
        let scale = 1.0 / (x.nrows() - 1) as f64;
        let mut cxx = cx.t().dot(&cx) * scale;
        let mut cyy = cy.t().dot(&cy) * scale;
        let cxy = cx.t().dot(&cy) * scale;
        for c in [&mut cxx, &mut cyy] {
            let d = c.nrows();
            let r = ridge * c.diag().sum() / d as f64 + 1e-12;
            for i in 0..d {
                c[[i, i]] += r;
            }
        }
        let (sx, sy) = (inv_sqrt(&cxx), inv_sqrt(&cyy));
        let m = sx.dot(&cxy).dot(&sy);
        let svd = to_na(&m).svd(true, true);
        let (u, vt) = (svd.u.expect("asked for u"), svd.v_t.expect("asked for v"));
        let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
        order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
        let k = k.min(order.len()).max(1);
        let ux = Array2::from_shape_fn((u.nrows(), k), |(i, j)| u[(i, order[j])]);
        let vy = Array2::from_shape_fn((vt.ncols(), k), |(i, j)| vt[(order[j], i)]);
        Ok(Cca {
            mean_x,
            mean_y,
            wx: sx.dot(&ux),
            wy: sy.dot(&vy),
            correlations: order[..k].iter().map(|&j| svd.singular_values[j]).collect(),
        })
    }

    fn project(mean: &Array1<f64>, w: &Array2<f64>, v: ArrayView2<'_, f64>) -> Result<Array2<f64>> {
        if v.ncols() != mean.len() {
            return Err(EvalError::Shape {
                what: "cca transform",
                reason: format!("fitted on {} columns, got {}", mean.len(), v.ncols()),
            });
        }
        Ok((&v - mean).dot(w))
    }

    /// Canonical variates of x rows.
    pub fn transform_x(&self, x: ArrayView2<'_, f64>) -> Result<Array2<f64>> {
        Self::project(&self.mean_x, &self.wx, x)
    }

    /// Canonical variates of y rows.
    pub fn transform_y(&self, y: ArrayView2<'_, f64>) -> Result<Array2<f64>> {
        Self::project(&self.mean_y, &self.wy, y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn noise(n: usize, d: usize, seed: u64) -> Array2<f64> {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        Array2::from_shape_fn((n, d), |_| r.random::<f64>() - 0.5)
    }

    #[test]
    fn recovers_a_shared_latent_and_whitens_the_variates() {
        // x and y are different random linear maps of one 2-D latent, plus noise.
        let z = noise(400, 2, 1);
        let x = z.dot(&noise(2, 6, 2)) + noise(400, 6, 3) * 0.05;
        let y = z.dot(&noise(2, 5, 4)) + noise(400, 5, 5) * 0.05;
        let c = Cca::fit(x.view(), y.view(), 3, 1e-6).unwrap();
        assert!(
            c.correlations[0] > 0.95 && c.correlations[1] > 0.9,
            "{:?}",
            c.correlations
        );
        assert!(c.correlations[2] < 0.3, "{:?}", c.correlations);
        let (u, v) = (
            c.transform_x(x.view()).unwrap(),
            c.transform_y(y.view()).unwrap(),
        );
        let n = (u.nrows() - 1) as f64;
        let cu = u.t().dot(&u) / n;
        let cuv = u.t().dot(&v) / n;
        for i in 0..3 {
            assert!((cu[[i, i]] - 1.0).abs() < 1e-3, "unit variance: {cu}");
            assert!((cuv[[i, i]] - c.correlations[i]).abs() < 1e-3);
            for j in 0..3 {
                if i != j {
                    assert!(cu[[i, j]].abs() < 1e-3 && cuv[[i, j]].abs() < 1e-3);
                }
            }
        }
    }

    #[test]
    fn independent_views_have_small_correlations() {
        let c = Cca::fit(noise(500, 4, 7).view(), noise(500, 4, 8).view(), 4, 0.0).unwrap();
        assert!(c.correlations[0] < 0.25, "{:?}", c.correlations);
    }

    #[test]
    fn pca_orders_components_by_variance_and_checks_columns() {
        let mut x = noise(300, 3, 9);
        x.column_mut(1).mapv_inplace(|v| v * 10.0);
        let p = Pca::fit(x.view(), 2).unwrap();
        assert!(p.variances[0] > 5.0 && p.variances[1] < 0.2);
        let t = p.transform(x.view()).unwrap();
        assert_eq!(t.shape(), &[300, 2]);
        assert!(p.transform(noise(3, 4, 1).view()).is_err());
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let mut x = noise(10, 2, 1);
        x[[4, 1]] = f64::NAN;
        assert!(matches!(
            Cca::fit(x.view(), noise(10, 2, 2).view(), 1, 0.1),
            Err(EvalError::NonFinite { row: 4, .. })
        ));
        assert!(Cca::fit(noise(10, 2, 1).view(), noise(9, 2, 2).view(), 1, 0.1).is_err());
        assert!(Cca::fit(noise(10, 2, 1).view(), noise(10, 2, 2).view(), 1, f64::NAN).is_err());
    }
}
