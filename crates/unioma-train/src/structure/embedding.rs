//! The embedding kernel `K_z` of unit-row embeddings, and its gradient at a fixed plan.

use ndarray::{Array2, ArrayView2};

use crate::config::EmbeddingKernel;

/// embeddings), on the host: RBF on `d² = max(2 - 2 zᵢ·zⱼ, 0)` with
/// `gamma = min(1 / median(d²), gamma_max)`, or `(1 + cos) / 2`.
///
/// Why the cap: freshly initialised encoders map all samples to nearly one direction, so the
/// median distance is tiny and the median heuristic's gamma huge; the GW term's gradient grows
/// with gamma and then swamps the contrastive loss, which stalls at ln N (seen on the built-in
/// data: no decrease in 50 steps uncapped; with a cap of 16 both losses fall).
///
/// ```
/// use ndarray::array;
/// use unioma_train::config::EmbeddingKernel;
/// use unioma_train::structure::embedding_kernel;
/// let z = array![[1.0, 0.0], [0.0, 1.0]];
/// let k = embedding_kernel(z.view(), EmbeddingKernel::Cosine, 16.0);
/// assert_eq!(k, array![[1.0, 0.5], [0.5, 1.0]]);
/// ```
pub fn embedding_kernel(
    zn: ArrayView2<'_, f64>,
    kernel: EmbeddingKernel,
    gamma_max: f64,
) -> Array2<f64> {
    UnitKernel::of(zn, kernel, gamma_max).k
}

/// `f` of the upper triangle (with the diagonal) of a row-major `n x n` matrix, mirrored.
fn mirrored(g: &[f64], n: usize, f: impl Fn(f64) -> f64) -> Array2<f64> {
    let mut out = Array2::zeros((n, n));
    let o = out.as_slice_mut().expect("standard layout");
    for i in 0..n {
        for j in i..n {
            o[i * n + j] = f(g[i * n + j]);
        }
        for j in 0..i {
            o[i * n + j] = o[j * n + i];
        }
    }
    out
}

/// An embedding kernel with what its gradient needs.
pub(super) struct UnitKernel {
    /// `K_z`, symmetric by construction.
    pub(super) k: Array2<f64>,
    /// The RBF's clamped squared distances and gamma (`None`: the cosine kernel).
    pub(super) rbf: Option<(Array2<f64>, f64)>,
}

impl UnitKernel {
    /// Built from the upper triangle of `zn znᵀ` and mirrored; the RBF's median is that of the
    /// `N (N - 1) / 2` pairwise squared distances.
    pub(super) fn of(zn: ArrayView2<'_, f64>, kernel: EmbeddingKernel, gamma_max: f64) -> Self {
        let n = zn.nrows();
        let gram = zn.dot(&zn.t());
        let g = gram.as_slice().expect("standard layout");
        if kernel == EmbeddingKernel::Cosine {
            return UnitKernel {
                k: mirrored(g, n, |g| (g + 1.0) / 2.0),
                rbf: None,
            };
        }
        let d2 = mirrored(g, n, |g| (2.0 - 2.0 * g).max(0.0));
        let ds = d2.as_slice().expect("standard layout");
        let mut upper: Vec<f64> = (0..n)
            .flat_map(|i| (i + 1..n).map(move |j| ds[i * n + j]))
            .collect();
        let med = if upper.is_empty() {
            1.0
        } else {
            let mid = upper.len() / 2;
            *upper.select_nth_unstable_by(mid, f64::total_cmp).1
        };
        let gamma = (1.0 / med.max(1e-12)).min(gamma_max);
        let k = mirrored(ds, n, |d| (-gamma * d).exp());
        UnitKernel {
            k,
            rbf: Some((d2, gamma)),
        }
    }

    /// `∂d/∂zn` of `d = q² ΣK² - 2 <K, P> + c` at a fixed plan (`P = Tᵀ C* T`), gamma held
    /// (the median is a statistic of detached values, as it always was): `2 A zn` with
    /// `A_ij = (∂K_ij/∂G_ij) (2 q² K_ij - P_ij - P_ji)` for the Gram matrix `G = zn znᵀ`. The
    /// diagonal is left out: its gradient is radial, which the normalisation's backward removes;
    /// `d²`'s clamp at 0 passes no gradient where two embeddings coincide.
    pub(super) fn gradient(
        &self,
        zn: ArrayView2<'_, f64>,
        pull: &Array2<f64>,
        q: f64,
    ) -> Array2<f64> {
        let n = self.k.nrows();
        let (k, p) = (
            self.k.as_slice().expect("standard layout"),
            pull.as_slice().expect("standard layout"),
        );
        let rbf = self
            .rbf
            .as_ref()
            .map(|(d2, gamma)| (d2.as_slice().expect("standard layout"), *gamma));
        let mut a = Array2::<f64>::zeros((n, n));
        let o = a.as_slice_mut().expect("standard layout");
        for i in 0..n {
            for j in i + 1..n {
                let kij = k[i * n + j];
                let slope = match rbf {
                    None => 0.5,
                    Some((d2, gamma)) if d2[i * n + j] > 0.0 => 2.0 * gamma * kij,
                    Some(_) => 0.0,
                };
                let v = slope * (2.0 * q * q * kij - p[i * n + j] - p[j * n + i]);
                o[i * n + j] = v;
                o[j * n + i] = v;
            }
        }
        a.dot(&zn) * 2.0
    }
}
