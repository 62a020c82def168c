//! Structure metrics between two similarity matrices of the same samples: linear CKA, k-NN
//! overlap, the GW distance (from the GW core) and the trace term `tr(Kx T Ky Tᵀ)`.

use ndarray::{Array2, ArrayView2};
use unioma_ot::{gromov_wasserstein, GwOptions};

use crate::error::{check_finite, max_abs, pow2_scale, KernelError, Result};

fn square(name: &'static str, k: ArrayView2<'_, f64>) -> Result<usize> {
    let (r, c) = k.dim();
    if r == 0 {
        return Err(KernelError::Empty { name });
    }
    if r != c {
        return Err(KernelError::Shape {
            name,
            got: vec![r, c],
            expected: "a square matrix".into(),
        });
    }
    check_finite(name, &k)?;
    Ok(r)
}

fn same_size(a: ArrayView2<'_, f64>, b: ArrayView2<'_, f64>) -> Result<usize> {
    let n = square("K1", a)?;
    let m = square("K2", b)?;
    if n != m {
        return Err(KernelError::Shape {
            name: "K2",
            got: vec![m, m],
            expected: format!("({n}, {n}) like K1"),
        });
    }
    Ok(n)
}

fn centre(k: ArrayView2<'_, f64>) -> Array2<f64> {
    let n = k.nrows() as f64;
    let rows = k.sum_axis(ndarray::Axis(1)) / n;
    let cols = k.sum_axis(ndarray::Axis(0)) / n;
    let all = rows.sum() / n;
    Array2::from_shape_fn(k.dim(), |(i, j)| k[[i, j]] - rows[i] - cols[j] + all)
}

/// Linear CKA `<HK1H, HK2H> / (|HK1H| |HK2H|)` (Kornblith et al. 2019), in [0, 1] for PSD
/// kernels; 0 when either centred kernel vanishes.
///
/// ```
/// use ndarray::array;
/// let k = array![[1.0, 0.2, 0.1], [0.2, 1.0, 0.5], [0.1, 0.5, 1.0]];
/// assert!((unioma_kernels::cka(k.view(), k.view()).unwrap() - 1.0).abs() < 1e-12);
/// ```
///
/// CKA does not change when a kernel is scaled, so kernels of extreme magnitude are divided
/// by a power of two first and their products stay within `f64`.
pub fn cka(k1: ArrayView2<'_, f64>, k2: ArrayView2<'_, f64>) -> Result<f64> {
    same_size(k1, k2)?;
    let rescale = |k: ArrayView2<'_, f64>| {
        let s = pow2_scale(max_abs(k.iter().copied()));
        if s == 1.0 {
            centre(k)
        } else {
            centre(k.mapv(|v| v / s).view())
        }
    };
    let (a, b) = (rescale(k1), rescale(k2));
    let ab = (&a * &b).sum();
    let (aa, bb) = ((&a * &a).sum(), (&b * &b).sum());
    if aa <= 0.0 || bb <= 0.0 {
        return Ok(0.0);
    }
    Ok(ab / (aa * bb).sqrt())
}

/// The `k` most similar other samples of each row (ties broken by index).
fn neighbours(kmat: ArrayView2<'_, f64>, k: usize) -> Vec<Vec<usize>> {
    let n = kmat.nrows();
    (0..n)
        .map(|i| {
            let mut idx: Vec<usize> = (0..n).filter(|&j| j != i).collect();
            idx.sort_by(|&a, &b| kmat[[i, b]].total_cmp(&kmat[[i, a]]).then(a.cmp(&b)));
            idx.truncate(k);
            idx
        })
        .collect()
}

/// The k of [`knn_overlap`] used by evaluation unless set.
pub const DEFAULT_KNN: usize = 10;

/// Mean fraction of shared `k` nearest neighbours (by largest similarity) between two kernels
/// ([`DEFAULT_KNN`] is the usual `k`).
pub fn knn_overlap(k1: ArrayView2<'_, f64>, k2: ArrayView2<'_, f64>, k: usize) -> Result<f64> {
    let n = same_size(k1, k2)?;
    if k == 0 || k >= n {
        return Err(KernelError::InvalidOption {
            name: "k",
            reason: format!(
                "must be between 1 and {} for {n} samples, got {k}",
                n.saturating_sub(1)
            ),
        });
    }
    let (a, b) = (neighbours(k1, k), neighbours(k2, k));
    let shared: usize = a
        .iter()
        .zip(&b)
        .map(|(x, y)| x.iter().filter(|j| y.contains(j)).count())
        .sum();
    Ok(shared as f64 / (n * k) as f64)
}

/// `tr(Kx T Ky Tᵀ)` for a coupling `T` (a diagnostic, not a distance: see `docs/method.md`,
/// "Why not the trace form").
pub fn trace_term(
    kx: ArrayView2<'_, f64>,
    ky: ArrayView2<'_, f64>,
    t: ArrayView2<'_, f64>,
) -> Result<f64> {
    let n = square("Kx", kx)?;
    let m = square("Ky", ky)?;
    if t.dim() != (n, m) {
        return Err(KernelError::Shape {
            name: "T",
            got: t.shape().to_vec(),
            expected: format!("({n}, {m})"),
        });
    }
    let v = (&kx.dot(&t).dot(&ky) * &t).sum();
    if !v.is_finite() {
        return Err(KernelError::Range {
            name: "trace term",
            reason: format!(
                "tr(Kx T Ky Tᵀ) exceeds f64's range (kernel entries reach {:e} and {:e}); rescale the kernels",
                max_abs(kx.iter().copied()),
                max_abs(ky.iter().copied())
            ),
        });
    }
    Ok(v)
}

/// Exact square-loss GW between two kernels with uniform marginals.
pub fn gw_structure(kx: ArrayView2<'_, f64>, kz: ArrayView2<'_, f64>) -> Result<f64> {
    square("Kx", kx)?;
    square("Kz", kz)?;
    Ok(gromov_wasserstein(kx, kz, None, None, &GwOptions::default())?.value)
}
