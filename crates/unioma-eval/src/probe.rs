//! Linear probes on frozen embeddings.

use nalgebra::DMatrix;
use ndarray::{Array1, Array2, ArrayView2, Axis};

use crate::{EvalError, Result};

/// Penalties tried by [`ridge_probe`].
pub const RIDGE_PENALTIES: [f64; 9] = [1e-4, 1e-3, 1e-2, 1e-1, 1.0, 1e1, 1e2, 1e3, 1e4];

/// Outcome of a ridge probe.
#[derive(Debug, Clone, PartialEq)]
pub struct RidgeResult {
    /// Penalty chosen on the validation split.
    pub penalty: f64,
    /// Validation MSE at that penalty (targets standardised with train statistics).
    pub val_mse: f64,
    /// Test MSE (same units).
    pub test_mse: f64,
}

fn check(what: &'static str, x: ArrayView2<'_, f64>) -> Result<()> {
    if let Some((row, _)) = x
        .rows()
        .into_iter()
        .enumerate()
        .find(|(_, r)| r.iter().any(|v| !v.is_finite()))
    {
        return Err(EvalError::NonFinite { what, row });
    }
    Ok(())
}

/// Column means and standard deviations (1 for constant columns).
fn stats(x: ArrayView2<'_, f64>) -> (Array1<f64>, Array1<f64>) {
    let mean = x.mean_axis(Axis(0)).expect("non-empty");
    let std = x
        .std_axis(Axis(0), 0.0)
        .mapv(|s| if s > 1e-12 { s } else { 1.0 });
    (mean, std)
}

fn standardise(x: ArrayView2<'_, f64>, mean: &Array1<f64>, std: &Array1<f64>) -> Array2<f64> {
    (&x - mean) / std
}

fn to_na(x: &Array2<f64>) -> DMatrix<f64> {
    DMatrix::from_fn(x.nrows(), x.ncols(), |i, j| x[[i, j]])
}

/// Ridge regression from `x` to `y` fitted on train, penalty chosen on validation, scored on
/// test. Features and targets are standardised with train statistics; an intercept is fitted
/// (unpenalised, through the centring).
///
/// ```
/// use ndarray::Array2;
/// let x = Array2::from_shape_fn((40, 2), |(i, j)| ((i * 7 + j * 3) % 11) as f64);
/// let y = x.dot(&ndarray::array![[2.0], [-1.0]]);
/// let r = unioma_eval::probe::ridge_probe(
///     (x.view(), y.view()), (x.view(), y.view()), (x.view(), y.view())).unwrap();
/// assert!(r.test_mse < 1e-6);
/// ```
pub fn ridge_probe(
    train: (ArrayView2<'_, f64>, ArrayView2<'_, f64>),
    val: (ArrayView2<'_, f64>, ArrayView2<'_, f64>),
    test: (ArrayView2<'_, f64>, ArrayView2<'_, f64>),
) -> Result<RidgeResult> {
    let d = train.0.ncols();
    let t = train.1.ncols();
    for (name, (x, y)) in [("train", train), ("val", val), ("test", test)] {
        if x.nrows() != y.nrows() || x.nrows() == 0 {
            return Err(EvalError::Shape {
                what: "ridge probe",
                reason: format!(
                    "{name}: {} feature rows and {} target rows",
                    x.nrows(),
                    y.nrows()
                ),
            });
        }
        if x.ncols() != d || y.ncols() != t {
            return Err(EvalError::Shape {
                what: "ridge probe",
                reason: format!(
                    "{name}: {} features / {} targets, train has {d} / {t}",
                    x.ncols(),
                    y.ncols()
                ),
            });
        }
        check("features", x)?;
        check("targets", y)?;
    }
    let (xm, xs) = stats(train.0);
    let (ym, ys) = stats(train.1);
    let prep = |(x, y): (ArrayView2<'_, f64>, ArrayView2<'_, f64>)| {
        (
            to_na(&standardise(x, &xm, &xs)),
            to_na(&standardise(y, &ym, &ys)),
        )
    };
    let (xtr, ytr) = prep(train);
    let (xva, yva) = prep(val);
    let (xte, yte) = prep(test);
    let gram = xtr.transpose() * &xtr;
    let xty = xtr.transpose() * &ytr;
    let mse = |x: &DMatrix<f64>, y: &DMatrix<f64>, w: &DMatrix<f64>| {
        (x * w - y).norm_squared() / (y.nrows() * y.ncols()) as f64
    };
    let mut best: Option<(f64, f64, DMatrix<f64>)> = None;
    for &pen in &RIDGE_PENALTIES {
        // Penalty scaled by the number of rows so that its meaning does not change with N.
        let a = &gram + DMatrix::identity(d, d) * (pen * xtr.nrows() as f64);
        let Some(chol) = a.cholesky() else { continue };
        let w = chol.solve(&xty);
        let v = mse(&xva, &yva, &w);
        if best.as_ref().is_none_or(|b| v < b.1) {
            best = Some((pen, v, w));
        }
    }
    let (penalty, val_mse, w) = best.ok_or_else(|| EvalError::Shape {
        what: "ridge probe",
        reason: "no penalty gave a solvable system".into(),
    })?;
    Ok(RidgeResult {
        penalty,
        val_mse,
        test_mse: mse(&xte, &yte, &w),
    })
}

/// `[x_1 | x_2 | ...]` column-wise.
pub fn concat(parts: &[Array2<f64>]) -> Array2<f64> {
    let views: Vec<ArrayView2<'_, f64>> = parts.iter().map(|p| p.view()).collect();
    ndarray::concatenate(Axis(1), &views).expect("same rows")
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn recovers_a_known_linear_map_and_picks_a_small_penalty() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let mut make = |n: usize| {
            let x = Array2::from_shape_fn((n, 5), |_| rng.random::<f64>() - 0.5);
            let w = ndarray::array![[1.0, 0.0], [2.0, 1.0], [0.0, -1.0], [0.5, 0.5], [0.0, 0.0]];
            let noise = Array2::from_shape_fn((n, 2), |_| 0.01 * (rng.random::<f64>() - 0.5));
            let y = x.dot(&w) + noise + 3.0;
            (x, y)
        };
        let (a, b, c) = (make(200), make(100), make(100));
        let r = ridge_probe(
            (a.0.view(), a.1.view()),
            (b.0.view(), b.1.view()),
            (c.0.view(), c.1.view()),
        )
        .unwrap();
        assert!(r.test_mse < 1e-3, "{r:?}");
        assert!(r.penalty <= 1e-2, "{r:?}");
        // Pure noise features explain nothing: MSE near the target variance (1 after scaling).
        let noise = Array2::from_shape_fn((100, 5), |(i, j)| ((i * 31 + j * 17) % 13) as f64);
        let r = ridge_probe(
            (a.0.view(), a.1.view()),
            (b.0.view(), b.1.view()),
            (noise.view(), c.1.view()),
        )
        .unwrap();
        assert!(r.test_mse > 0.5, "{r:?}");
    }

    #[test]
    fn shape_and_nan_errors() {
        let x = Array2::<f64>::zeros((4, 2));
        let y = Array2::<f64>::zeros((3, 1));
        assert!(ridge_probe(
            (x.view(), y.view()),
            (x.view(), y.view()),
            (x.view(), y.view())
        )
        .is_err());
        let mut xn = Array2::<f64>::zeros((3, 2));
        xn[[1, 0]] = f64::NAN;
        let e = ridge_probe(
            (xn.view(), y.view()),
            (xn.view(), y.view()),
            (xn.view(), y.view()),
        )
        .unwrap_err();
        assert!(e.to_string().contains("row 1"), "{e}");
    }
}
