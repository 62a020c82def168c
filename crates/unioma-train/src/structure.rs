//! The UniOMA structural term (`docs/method.md`): stage 1 builds each modality's input kernel and
//! their weighted GW barycenter `C*`; stage 2 builds the embedding kernels `K_z^m` of the
//! encoders' detached embeddings, solves `T_m = argmin GW(C*, K_z^m)` (or holds the pairing), and
//! forms `d_m = sum(C*² p pᵀ) + sum(K_z² q qᵀ) - 2 sum(K_z ⊙ T_mᵀ C* T_m)` with `T_m` held fixed,
//! its gradient with respect to the embeddings in closed form ([`gw_terms`]).

use ndarray::{Array2, ArrayD, ArrayView2, Axis, Ix4};
use rayon::prelude::*;
use unioma_data::{ModalityKind, ModalitySpec};
use unioma_kernels::{pooled_pixels, rbf_kernel, unit_diagonal, Standardizer, Tck, TckOptions};
use unioma_ot::{gw_barycenter_from, BarycenterInput, BarycenterOptions, CouplingStart, GwOptions};

use burn::tensor::Tensor;

use crate::config::{CouplingInit, Couplings, EmbeddingKernel, SeriesKernel, StructureConfig};
use crate::error::{Result, TrainError};
use crate::objectives::{constant, values};

/// How a modality's input kernel is computed from its per-sample features.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputKernel {
    /// RBF with the median heuristic on standardised features.
    Rbf,
    /// TCK: `F Fᵀ` of normalised posterior features, divided by its diagonal.
    Tck,
}

/// Per-sample input features of one modality over one split.
#[derive(Debug, Clone)]
pub struct InputFeatures {
    /// Kernel applied to `features`.
    pub kernel: InputKernel,
    /// `(N, F)` features.
    pub features: Array2<f64>,
    /// The whole split's TCK kernel, when precomputed ([`InputFeatures::precompute`]).
    pub gram: Option<Array2<f64>>,
    /// The whole split's squared distances, for RBF, when precomputed.
    pub distances: Option<Array2<f64>>,
}

/// Largest split whose TCK kernel or RBF distances are precomputed (`N²` f64 entries: 128 MiB).
pub const PRECOMPUTE_MAX_ROWS: usize = 4096;

impl InputFeatures {
    /// Features with the kernel to apply.
    pub fn new(kernel: InputKernel, features: Array2<f64>) -> Self {
        InputFeatures {
            kernel,
            features,
            gram: None,
            distances: None,
        }
    }

    /// Computes the split's whole TCK kernel, or for RBF its squared distances, once: a batch's
    /// `F Fᵀ` (TCK posteriors are thousands of columns wide) or distances (hundreds, on vector
    /// data) otherwise dominate stage 1, and a lookup costs nothing. The RBF gamma stays the
    /// batch's median heuristic. Splits above [`PRECOMPUTE_MAX_ROWS`] rows stay per batch, and
    /// so do distances beyond f64's range (the per-batch path rescales).
    pub fn precompute(&mut self) {
        if self.features.nrows() > PRECOMPUTE_MAX_ROWS {
            return;
        }
        let f = &self.features;
        match self.kernel {
            InputKernel::Tck => self.gram = Some(unit_diagonal(&f.dot(&f.t()))),
            InputKernel::Rbf => {
                let d2 = unioma_kernels::vector::squared_distances(f.view());
                self.distances = d2.iter().all(|d| d.is_finite()).then_some(d2);
            }
        }
    }

    /// The input kernel `K_x` of the split rows `rows`: symmetric, in [0, 1], unit diagonal.
    pub fn kernel_of(&self, rows: &[usize]) -> Result<Array2<f64>> {
        if let Some(g) = &self.gram {
            return Ok(Array2::from_shape_fn((rows.len(), rows.len()), |(i, j)| {
                g[[rows[i], rows[j]]]
            }));
        }
        if let Some(d) = &self.distances {
            // The upper triangle only: the kernel is symmetric.
            let n = rows.len();
            let upper: Vec<f64> = (0..n)
                .flat_map(|i| {
                    let row = d.row(rows[i]);
                    rows[i + 1..].iter().map(move |&r| row[r])
                })
                .collect();
            let gamma = unioma_kernels::vector::median_gamma_of(upper.clone())?;
            if gamma.is_normal() {
                let mut k = Array2::ones((n, n));
                let mut pair = 0;
                for i in 0..n {
                    for j in i + 1..n {
                        let v = (-gamma * upper[pair]).exp();
                        k[[i, j]] = v;
                        k[[j, i]] = v;
                        pair += 1;
                    }
                }
                return Ok(k);
            }
        }
        let f = self.features.select(Axis(0), rows);
        Ok(match self.kernel {
            InputKernel::Rbf => rbf_kernel(f.view(), None)?.0,
            InputKernel::Tck => unit_diagonal(&f.dot(&f.t())),
        })
    }
}

/// Fits the feature maps of one modality on the train split and applies them to every split.
pub struct FeatureMap {
    kind: MapKind,
}

enum MapKind {
    Standardise { pool: usize, st: Standardizer },
    Tck(Box<Tck>),
}

/// Options of the input feature maps.
#[derive(Debug, Clone)]
pub struct FeatureOptions {
    /// Average pooling of images before the RBF.
    pub image_pool: usize,
    /// The kernel of series (TCK, or RBF on the flattened series).
    pub series: SeriesKernel,
    /// TCK options (seeded).
    pub tck: TckOptions,
}

fn to_f64(x: &ArrayD<f32>) -> ArrayD<f64> {
    x.mapv(f64::from)
}

fn flat(x: &ArrayD<f64>) -> Array2<f64> {
    let n = x.shape()[0];
    let d = x.len() / n.max(1);
    x.to_shape((n, d)).expect("contiguous rows").to_owned()
}

fn image4(spec: &ModalitySpec, x: &ArrayD<f64>) -> Result<ndarray::Array4<f64>> {
    let n = x.shape()[0];
    let shape = match spec.shape.as_slice() {
        [c, h, w] => (n, *c, *h, *w),
        [h, w] => (n, 1, *h, *w),
        _ => {
            return Err(TrainError::invalid(
                "data.modalities",
                format!("image modality `{}` has shape {:?}", spec.name, spec.shape),
            ))
        }
    };
    Ok(x.to_shape(shape)
        .expect("contiguous images")
        .to_owned()
        .into_dimensionality::<Ix4>()
        .expect("rank 4"))
}

impl FeatureMap {
    /// Fits on the train tensor of the modality; returns the map and the train features.
    pub fn fit(
        spec: &ModalitySpec,
        train: &ArrayD<f32>,
        opts: &FeatureOptions,
    ) -> Result<(Self, InputFeatures)> {
        let x = to_f64(train);
        match spec.kind {
            ModalityKind::Series if opts.series == SeriesKernel::Tck => {
                let x3 = x
                    .clone()
                    .into_dimensionality::<ndarray::Ix3>()
                    .map_err(|_| {
                        TrainError::invalid(
                            "data.modalities",
                            format!("series `{}` is not (N, T, V)", spec.name),
                        )
                    })?;
                let (tck, features) = Tck::fit(x3.view(), &opts.tck)?;
                Ok((
                    FeatureMap {
                        kind: MapKind::Tck(Box::new(tck)),
                    },
                    InputFeatures::new(InputKernel::Tck, features),
                ))
            }
            _ => {
                let pool = if spec.kind == ModalityKind::Image {
                    opts.image_pool
                } else {
                    1
                };
                let raw = Self::raw(spec, &x, pool)?;
                let st = Standardizer::fit(raw.view())?;
                let features = st.transform(raw.view())?;
                Ok((
                    FeatureMap {
                        kind: MapKind::Standardise { pool, st },
                    },
                    InputFeatures::new(InputKernel::Rbf, features),
                ))
            }
        }
    }

    /// A map from a saved TCK model (resuming a run skips the fit).
    pub fn from_tck(tck: Tck) -> Self {
        FeatureMap {
            kind: MapKind::Tck(Box::new(tck)),
        }
    }

    /// The fitted TCK, if this map is one.
    pub fn tck(&self) -> Option<&Tck> {
        match &self.kind {
            MapKind::Tck(t) => Some(t),
            MapKind::Standardise { .. } => None,
        }
    }

    fn raw(spec: &ModalitySpec, x: &ArrayD<f64>, pool: usize) -> Result<Array2<f64>> {
        Ok(match spec.kind {
            ModalityKind::Image => pooled_pixels(image4(spec, x)?.view(), pool)?,
            _ => flat(x),
        })
    }

    /// Features of another split.
    pub fn apply(&self, spec: &ModalitySpec, x: &ArrayD<f32>) -> Result<InputFeatures> {
        let x = to_f64(x);
        Ok(match &self.kind {
            MapKind::Tck(tck) => {
                let x3 = x.into_dimensionality::<ndarray::Ix3>().map_err(|_| {
                    TrainError::invalid(
                        "data.modalities",
                        format!("series `{}` is not (N, T, V)", spec.name),
                    )
                })?;
                InputFeatures::new(InputKernel::Tck, tck.features(x3.view())?)
            }
            MapKind::Standardise { pool, st } => InputFeatures::new(
                InputKernel::Rbf,
                st.transform(Self::raw(spec, &x, *pool)?.view())?,
            ),
        })
    }
}

/// Stage 1: the consensus `C*` (`N x N`) of the input kernels with weights `lambda`; modality
/// m's kernel is at batch positions `rows[m]`. With `barycenter_couplings = solved` the
/// weighted GW barycenter; with `pairing` the barycenter at couplings held at the pairing of
/// samples, which is closed form: `C* = sum_m lambda_m T_m K_m T_mᵀ ⊘ (p pᵀ)`, i.e.
/// `sum_m lambda_m K_m` when every modality has every row.
pub fn consensus(
    kernels: &[Array2<f64>],
    rows: &[Vec<usize>],
    lambda: &[f64],
    size: usize,
    opts: &StructureOptions,
) -> Result<Array2<f64>> {
    if opts.barycenter_couplings == Couplings::Pairing {
        let mut c = Array2::<f64>::zeros((size, size));
        for ((k, r), l) in kernels.iter().zip(rows).zip(lambda) {
            let t = held_pairing(size, r, "structure.barycenter_couplings").map_err(|source| {
                TrainError::Ot {
                    stage: "barycenter of the input kernels".into(),
                    source,
                }
            })?;
            let n2 = (size * size) as f64;
            c.scaled_add(l * n2, &push_forward(&t, k));
        }
        return Ok(c);
    }
    let inputs: Vec<BarycenterInput<'_>> = kernels
        .iter()
        .map(|k| BarycenterInput {
            c: k.view(),
            p: None,
        })
        .collect();
    // The pairing start where every modality's rows allow one (else `p qᵀ` for that one).
    let starts: Vec<Option<Array2<f64>>> = rows
        .iter()
        .map(|r| match opts.barycenter_start {
            CouplingInit::Pairing => pairing_coupling(size, r),
            CouplingInit::Product => None,
        })
        .collect();
    let starts: Vec<Option<ArrayView2<'_, f64>>> = starts
        .iter()
        .map(|s| s.as_ref().map(|s| s.view()))
        .collect();
    let bopts = BarycenterOptions {
        max_iter: opts.barycenter_iters,
        gw: opts.gw_options(),
        start: CouplingStart::Warm,
        final_cold_restart: false,
        parallel: opts.parallel,
        ..BarycenterOptions::default()
    };
    let r = gw_barycenter_from(&inputs, lambda, size, None, &starts, &bopts).map_err(|source| {
        TrainError::Ot {
            stage: "barycenter of the input kernels".into(),
            source,
        }
    })?;
    Ok(r.c)
}

/// Solver settings of the structural term.
#[derive(Debug, Clone, Copy)]
pub struct StructureOptions {
    /// Outer barycenter iterations.
    pub barycenter_iters: usize,
    /// Frank–Wolfe cap of each GW solve.
    pub gw_max_iter: usize,
    /// Embedding kernel: RBF (median heuristic) or `(1 + cos) / 2`.
    pub embedding_kernel: EmbeddingKernel,
    /// Largest gamma of the embedding RBF.
    pub embedding_gamma_max: f64,
    /// Start of the alignment couplings: the pairing of samples or `p qᵀ`.
    pub coupling_start: CouplingInit,
    /// Couplings solved (exact GW) or held at the pairing of samples.
    pub couplings: Couplings,
    /// The barycenter's couplings: solved (the GW barycenter) or held at the pairing.
    pub barycenter_couplings: Couplings,
    /// Start of the solved barycenter's first coupling solves.
    pub barycenter_start: CouplingInit,
    /// Stage 1's modalities (input kernels, barycenter solves) on rayon's threads; else one
    /// after the other on the calling thread. Same results either way.
    pub parallel: bool,
}

impl StructureOptions {
    /// The solver settings of a `[structure]` config.
    pub fn of(c: &StructureConfig) -> Self {
        StructureOptions {
            barycenter_iters: c.barycenter_iters,
            gw_max_iter: c.gw_max_iter,
            embedding_kernel: c.embedding_kernel,
            embedding_gamma_max: c.embedding_gamma_max,
            coupling_start: c.coupling_start,
            couplings: c.couplings,
            barycenter_couplings: c.barycenter_couplings,
            barycenter_start: c.barycenter_start,
            parallel: true,
        }
    }

    fn gw_options(&self) -> GwOptions {
        GwOptions {
            max_iter: self.gw_max_iter,
            symmetry: unioma_ot::Symmetry::Symmetric,
            ..GwOptions::default()
        }
    }
}

/// The embedding kernel `K_z` of `(N, d)` embeddings with unit rows (the objectives' normalised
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
struct UnitKernel {
    /// `K_z`, symmetric by construction.
    k: Array2<f64>,
    /// The RBF's clamped squared distances and gamma (`None`: the cosine kernel).
    rbf: Option<(Array2<f64>, f64)>,
}

impl UnitKernel {
    /// Built from the upper triangle of `zn znᵀ` and mirrored; the RBF's median is that of the
    /// `N (N - 1) / 2` pairwise squared distances.
    fn of(zn: ArrayView2<'_, f64>, kernel: EmbeddingKernel, gamma_max: f64) -> Self {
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
    fn gradient(&self, zn: ArrayView2<'_, f64>, pull: &Array2<f64>, q: f64) -> Array2<f64> {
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

/// The pairing coupling of `n` batch positions with a modality's rows at positions `rows`
/// (sorted): each position sends its mass `1/n` to the row at or before it (the first row
/// takes the positions before it). `None` unless every row then receives exactly
/// `1/rows.len()` (all rows, or every k-th row of a batch of k * rows.len()).
pub fn pairing_coupling(n: usize, rows: &[usize]) -> Option<Array2<f64>> {
    let col = pairing_columns(n, rows)?;
    let mut t = Array2::zeros((n, rows.len()));
    for (p, &c) in col.iter().enumerate() {
        t[[p, c]] = 1.0 / n as f64;
    }
    Some(t)
}

/// The row each batch position is paired with ([`pairing_coupling`]'s single non-zero per row).
fn pairing_columns(n: usize, rows: &[usize]) -> Option<Vec<usize>> {
    let nm = rows.len();
    if nm == 0 || !n.is_multiple_of(nm) {
        return None;
    }
    let mut col = Vec::with_capacity(n);
    let mut c = 0;
    for p in 0..n {
        while c + 1 < nm && rows[c + 1] <= p {
            c += 1;
        }
        col.push(c);
    }
    let mut count = vec![0usize; nm];
    col.iter().for_each(|&c| count[c] += 1);
    count.iter().all(|&k| k == n / nm).then_some(col)
}

/// A coupling held for the GW term: dense, or with one non-zero per row (the pairing, a
/// permutation plan), where `Tᵀ C T` is a gather.
enum Plan {
    Dense(Array2<f64>),
    Assigned {
        col: Vec<usize>,
        mass: Vec<f64>,
        cols: usize,
    },
}

impl Plan {
    fn of(t: Array2<f64>) -> Self {
        match row_assignment(&t) {
            Some((col, mass)) => Plan::Assigned {
                col,
                mass,
                cols: t.ncols(),
            },
            None => Plan::Dense(t),
        }
    }

    /// `Tᵀ C T` (`nm x nm`).
    fn pull_back(&self, c: &Array2<f64>) -> Array2<f64> {
        match self {
            Plan::Dense(t) => t.t().dot(c).dot(t),
            Plan::Assigned { col, mass, cols } => {
                let mut g = Array2::zeros((*cols, *cols));
                for (i, c_row) in c.rows().into_iter().enumerate() {
                    for (k, &v) in c_row.iter().enumerate() {
                        g[[col[i], col[k]]] += mass[i] * mass[k] * v;
                    }
                }
                g
            }
        }
    }
}

/// `(col, mass)` of each row when every row of `t` has exactly one non-zero (the shape of the
/// pairing coupling, and of a permutation plan), so products with `t` are gathers, O(N²)
/// instead of dense O(N³) products.
fn row_assignment(t: &Array2<f64>) -> Option<(Vec<usize>, Vec<f64>)> {
    let mut col = Vec::with_capacity(t.nrows());
    let mut mass = Vec::with_capacity(t.nrows());
    for row in t.rows() {
        let mut nz = row.iter().enumerate().filter(|(_, v)| **v != 0.0);
        let (j, &w) = nz.next()?;
        if nz.next().is_some() {
            return None;
        }
        col.push(j);
        mass.push(w);
    }
    Some((col, mass))
}

/// `Tᵀ C T` (`nm x nm`) for a coupling `t` (`n x nm`) and `C` (`n x n`).
#[cfg(test)]
fn pull_back(t: &Array2<f64>, c: &Array2<f64>) -> Array2<f64> {
    Plan::of(t.clone()).pull_back(c)
}

/// `T K Tᵀ` (`n x n`) for a coupling `t` (`n x nm`) and `K` (`nm x nm`).
fn push_forward(t: &Array2<f64>, k: &Array2<f64>) -> Array2<f64> {
    let Some((col, mass)) = row_assignment(t) else {
        return t.dot(k).dot(&t.t());
    };
    let n = t.nrows();
    Array2::from_shape_fn((n, n), |(i, l)| mass[i] * mass[l] * k[[col[i], col[l]]])
}

/// [`pairing_coupling`] for a config key that holds couplings at the pairing (`key`): its
/// absence is that key's error.
fn held_pairing(
    n: usize,
    rows: &[usize],
    key: &'static str,
) -> std::result::Result<Array2<f64>, unioma_ot::OtError> {
    pairing_coupling(n, rows).ok_or_else(|| uneven_rows(n, rows.len(), key))
}

fn uneven_rows(n: usize, rows: usize, key: &'static str) -> unioma_ot::OtError {
    unioma_ot::OtError::InvalidOption {
        name: key,
        reason: format!(
            "`pairing` needs each modality's rows spread evenly over the batch ({rows} of {n})"
        ),
    }
}

/// The GW terms `d_m` (one scalar tensor each) of the embedding kernels of unit-row embeddings
/// `zn` against `C*`, with the couplings held fixed: [`detach`], [`host_terms`] on `pool` (else
/// the caller's rayon pool), then [`graph_terms`]. The trainer runs the three apart, the host
/// work beside the objective's loss.
pub fn gw_terms(
    cstar: &Array2<f64>,
    zn: &[Tensor<2>],
    rows: &[Vec<usize>],
    opts: &StructureOptions,
    pool: Option<&rayon::ThreadPool>,
) -> Result<GwTerms> {
    let hosts = detach(zn);
    let host = match pool {
        Some(p) => p.install(|| host_terms(cstar, &hosts, rows, opts))?,
        None => host_terms(cstar, &hosts, rows, opts)?,
    };
    Ok(GwTerms {
        terms: graph_terms(zn, &host),
        values: host.iter().map(|h| h.value).collect(),
    })
}

/// The embeddings' values on the host, `(rows, dim)` each.
pub fn detach(zn: &[Tensor<2>]) -> Vec<Array2<f64>> {
    zn.iter().map(detach_one).collect()
}

/// One modality's embeddings on the host, `(rows, dim)`.
pub fn detach_one(z: &Tensor<2>) -> Array2<f64> {
    let [m, d] = z.dims();
    Array2::from_shape_vec((m, d), values(z.clone().detach())).expect("(rows, dim) data")
}

/// Each modality's GW term against `C*` ([`host_term`]), on rayon's threads.
pub fn host_terms(
    cstar: &Array2<f64>,
    zn: &[Array2<f64>],
    rows: &[Vec<usize>],
    opts: &StructureOptions,
) -> Result<Vec<HostTerm>> {
    zn.par_iter()
        .zip(rows.par_iter())
        .enumerate()
        .map(|(m, (z, r))| host_term(cstar, z, r, opts).map_err(|e| ot_error(m, e)))
        .collect()
}

/// One modality's GW term `d_m` against `C*` and its gradient with respect to the unit-row
/// embeddings `zn` (host values): `K_z^m` from `zn`, the coupling solved (exact GW, started from
/// the pairing of samples with [`CouplingInit::Pairing`], else from `p qᵀ`) or held at the
/// pairing, then the value and `∂d_m/∂zn_m` in closed form with the coupling held. `rows` are
/// the modality's batch positions.
pub fn host_term(
    cstar: &Array2<f64>,
    zn: &Array2<f64>,
    rows: &[usize],
    opts: &StructureOptions,
) -> std::result::Result<HostTerm, unioma_ot::OtError> {
    let n = cstar.nrows();
    let k = UnitKernel::of(zn.view(), opts.embedding_kernel, opts.embedding_gamma_max);
    // The value is the solver's for solved couplings; at the held pairing it follows from
    // `Tᵀ C* T` below.
    let (plan, value) = match opts.couplings {
        Couplings::Solved => {
            let start = match opts.coupling_start {
                CouplingInit::Pairing => pairing_coupling(n, rows),
                CouplingInit::Product => None,
            };
            let r = unioma_ot::gromov_wasserstein_from(
                cstar.view(),
                k.k.view(),
                None,
                None,
                start.as_ref().map(|s| s.view()),
                &opts.gw_options(),
            )?;
            (Plan::of(r.plan), Some(r.value))
        }
        Couplings::Pairing => {
            let col = pairing_columns(n, rows)
                .ok_or_else(|| uneven_rows(n, rows.len(), "structure.couplings"))?;
            let (mass, cols) = (vec![1.0 / n as f64; n], rows.len());
            (Plan::Assigned { col, mass, cols }, None)
        }
    };
    let q = 1.0 / k.k.nrows() as f64;
    let pull = plan.pull_back(cstar);
    // Square loss at a plan with marginals p, q: sum C*² p p + sum K² q q - 2 <K, G>.
    let value = value.unwrap_or_else(|| {
        let c_term: f64 = cstar.iter().map(|c| c * c).sum::<f64>() / (n * n) as f64;
        let kk: f64 = k.k.iter().map(|v| v * v).sum();
        let kg: f64 = k.k.iter().zip(pull.iter()).map(|(a, b)| a * b).sum();
        c_term + q * q * kk - 2.0 * kg
    });
    let grad = k.gradient(zn.view(), &pull, q);
    let offset = value - (zn * &grad).sum();
    Ok(HostTerm {
        value,
        grad,
        offset,
    })
}

/// `d_m + <zn_m - zn_m⁰, ∂d_m/∂zn_m>` per modality in the graph (`zn_m⁰` the values the host
/// terms were computed from): the value `d_m` and the gradient of the kernel built in the graph,
/// with one product per modality instead of that kernel's `N x N` ops forward and back, and
/// only `N x d` values crossing the device boundary each way.
pub fn graph_terms(zn: &[Tensor<2>], host: &[HostTerm]) -> Vec<Tensor<1>> {
    zn.iter()
        .zip(host)
        .map(|(z, h)| {
            let grad = constant(h.grad.iter().copied().collect(), z.dims(), z);
            (z.clone() * grad).sum().add_scalar(h.offset)
        })
        .collect()
}

/// One modality's GW term computed on the host ([`host_terms`]).
#[derive(Debug, Clone)]
pub struct HostTerm {
    /// `d_m`.
    pub value: f64,
    /// `∂d_m/∂zn_m`, `(rows, dim)`.
    pub grad: Array2<f64>,
    /// `d_m - <zn_m⁰, ∂d_m/∂zn_m>`: what [`graph_terms`] adds so its value is `d_m`.
    pub offset: f64,
}

/// A failed GW term of modality `m`.
pub fn ot_error(m: usize, source: unioma_ot::OtError) -> TrainError {
    TrainError::Ot {
        stage: format!("GW coupling of modality {m}"),
        source,
    }
}

/// What [`gw_terms`] returns.
pub struct GwTerms {
    /// `d_m` per modality, in the graph (couplings held fixed).
    pub terms: Vec<Tensor<1>>,
    /// The value of each `d_m`, computed on the host in f64 (the graph's equals it to the
    /// device's rounding).
    pub values: Vec<f64>,
}

/// The input kernels of every modality at its split rows, on rayon's threads when `parallel`,
/// else one after the other on the calling thread.
pub fn input_kernels(
    features: &[&InputFeatures],
    rows: &[Vec<usize>],
    parallel: bool,
) -> Result<Vec<Array2<f64>>> {
    let kernel = |(f, r): (&&InputFeatures, &Vec<usize>)| f.kernel_of(r);
    if parallel {
        features
            .par_iter()
            .zip(rows.par_iter())
            .map(kernel)
            .collect()
    } else {
        features.iter().zip(rows).map(kernel).collect()
    }
}

/// Each modality's split rows in a batch (the rows its features are indexed by).
pub fn split_rows(specs: &[ModalitySpec], batch: &unioma_data::Batch) -> Vec<Vec<usize>> {
    specs
        .iter()
        .map(|s| {
            batch.rows[&s.name]
                .iter()
                .map(|&p| batch.indices[p])
                .collect()
        })
        .collect()
}

/// The result of stage 1 for one batch.
#[derive(Debug, Clone)]
pub struct Stage1 {
    /// The consensus `C*` (`N x N`).
    pub cstar: Array2<f64>,
    /// Seconds spent on the input kernels.
    pub kernel_seconds: f64,
    /// Seconds spent on the barycenter.
    pub barycenter_seconds: f64,
}

/// Stage 1 of a batch: each modality's input kernel at its rows, and their barycenter at
/// weights `lambda`.
pub fn stage1(
    features: &[InputFeatures],
    specs: &[ModalitySpec],
    opts: &StructureOptions,
    batch: &unioma_data::Batch,
    lambda: &[f64],
) -> Result<Stage1> {
    let t0 = std::time::Instant::now();
    let rows = split_rows(specs, batch);
    let feats: Vec<&InputFeatures> = features.iter().collect();
    let kernels = input_kernels(&feats, &rows, opts.parallel)?;
    let t1 = std::time::Instant::now();
    // The barycenter wants batch positions, the kernels split rows.
    let positions: Vec<Vec<usize>> = specs.iter().map(|s| batch.rows[&s.name].clone()).collect();
    let cstar = consensus(&kernels, &positions, lambda, batch.indices.len(), opts)?;
    Ok(Stage1 {
        cstar,
        kernel_seconds: (t1 - t0).as_secs_f64(),
        barycenter_seconds: t1.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objectives::l2_normalise;
    use burn::tensor::{DType, TensorData};

    /// f64 on the CPU; f32 on GPU test devices (wgpu has no f64 on most adapters), where a
    /// tolerance widens to `f32_tol`.
    fn precision(tol: f64, f32_tol: f64) -> (DType, f64) {
        if crate::device::test_choice() == crate::config::ComputeDevice::Cpu {
            (DType::F64, tol)
        } else {
            (DType::F32, f32_tol)
        }
    }

    fn cloud(n: usize, d: usize, seed: u64) -> Array2<f64> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        Array2::from_shape_fn((n, d), |_| rng.random::<f64>() - 0.5)
    }

    fn opts() -> StructureOptions {
        StructureOptions {
            barycenter_iters: 5,
            gw_max_iter: 1000,
            embedding_kernel: EmbeddingKernel::Rbf,
            embedding_gamma_max: 1e12,
            coupling_start: CouplingInit::Product,
            couplings: Couplings::Solved,
            barycenter_couplings: Couplings::Solved,
            barycenter_start: CouplingInit::Product,
            parallel: true,
        }
    }

    /// Stage 1's barycenter on rayon's threads or one modality after the other (the trainer's
    /// choice on two threads): the same `C*`, bit for bit, from either start.
    #[test]
    fn consensus_is_the_same_in_parallel_and_serially() {
        let n = 24;
        let ks: Vec<Array2<f64>> = (0..4)
            .map(|s| {
                rbf_kernel(cloud(n, 2 + s % 2, 50 + s as u64).view(), None)
                    .unwrap()
                    .0
            })
            .collect();
        let rows = vec![(0..n).collect::<Vec<usize>>(); 4];
        let lambda = [0.4, 0.3, 0.2, 0.1];
        for start in [CouplingInit::Pairing, CouplingInit::Product] {
            let at = |parallel| StructureOptions {
                barycenter_start: start,
                parallel,
                ..opts()
            };
            let par = consensus(&ks, &rows, &lambda, n, &at(true)).unwrap();
            let ser = consensus(&ks, &rows, &lambda, n, &at(false)).unwrap();
            assert_eq!(par, ser, "{start:?}");
        }
    }

    #[test]
    fn the_barycenter_started_at_the_pairing_ends_at_or_below_the_pairing_objective() {
        let n = 16;
        let ks: Vec<Array2<f64>> = (0..3)
            .map(|s| rbf_kernel(cloud(n, 3, 30 + s).view(), None).unwrap().0)
            .collect();
        let rows = vec![(0..n).collect::<Vec<usize>>(); 3];
        let lambda = [0.5, 0.3, 0.2];
        let objective = |c: &Array2<f64>| -> f64 {
            // Each GW from the pairing (Frank–Wolfe only descends from its start).
            ks.iter()
                .zip(lambda)
                .map(|(k, l)| {
                    let t = pairing_coupling(n, &rows[0]).unwrap();
                    let r = unioma_ot::gromov_wasserstein_from(
                        c.view(),
                        k.view(),
                        None,
                        None,
                        Some(t.view()),
                        &opts().gw_options(),
                    )
                    .unwrap();
                    l * r.value
                })
                .sum()
        };
        let at = |couplings, start| StructureOptions {
            barycenter_couplings: couplings,
            barycenter_start: start,
            ..opts()
        };
        let held = consensus(
            &ks,
            &rows,
            &lambda,
            n,
            &at(Couplings::Pairing, CouplingInit::Pairing),
        );
        let pairing_objective: f64 = ks
            .iter()
            .zip(lambda)
            .map(|(k, l)| {
                let t = Array2::<f64>::eye(n) / n as f64;
                let c = held.as_ref().unwrap();
                l * unioma_ot::gw_value(c.view(), k.view(), t.view(), unioma_ot::Loss::Square)
                    .unwrap()
            })
            .sum();
        let solved = consensus(
            &ks,
            &rows,
            &lambda,
            n,
            &at(Couplings::Solved, CouplingInit::Pairing),
        )
        .unwrap();
        assert!(
            objective(&solved) <= pairing_objective + 1e-12,
            "{} vs {pairing_objective}",
            objective(&solved)
        );
    }

    /// `d` of the embeddings `z` (rows normalised here) at a fixed plan and kernel bandwidth.
    fn term_at(
        z: &Array2<f64>,
        cstar: &Array2<f64>,
        plan: &Array2<f64>,
        gamma: Option<f64>,
    ) -> f64 {
        let zn = z / &z
            .map_axis(Axis(1), |r| r.dot(&r).sqrt())
            .insert_axis(Axis(1));
        let g = zn.dot(&zn.t());
        let k = match gamma {
            Some(gamma) => g.mapv(|g| (-gamma * (2.0 - 2.0 * g).max(0.0)).exp()),
            None => g.mapv(|g| (g + 1.0) / 2.0),
        };
        unioma_ot::gw_value(cstar.view(), k.view(), plan.view(), unioma_ot::Loss::Square).unwrap()
    }

    /// The graph term's value equals the host value, and its gradient (through the graph's
    /// normalisation) the finite differences of `d` with the plan and gamma held.
    fn check_term_and_gradient(kernel: EmbeddingKernel, couplings: Couplings, rows: Vec<usize>) {
        let device = crate::device::test_device().autodiff();
        let (dtype, tol) = precision(1e-10, 1e-5);
        let (n, nm, d) = (12, rows.len(), 4);
        let cstar = rbf_kernel(cloud(n, 3, 1).view(), None).unwrap().0;
        let z0 = cloud(nm, d, 2);
        let z = Tensor::<2>::from_data(
            TensorData::new(z0.iter().copied().collect::<Vec<_>>(), [nm, d]),
            (&device, dtype),
        )
        .require_grad();
        let o = StructureOptions {
            embedding_kernel: kernel,
            couplings,
            ..opts()
        };
        let GwTerms {
            terms,
            values: vals,
            ..
        } = gw_terms(
            &cstar,
            &[l2_normalise(z.clone())],
            std::slice::from_ref(&rows),
            &o,
            None,
        )
        .unwrap();
        let graph = values(terms[0].clone())[0];
        assert!((graph - vals[0]).abs() < tol, "{graph} vs {}", vals[0]);
        let g = values(z.grad(&terms[0].backward()).unwrap());

        let zn0 = &z0
            / &z0
                .map_axis(Axis(1), |r| r.dot(&r).sqrt())
                .insert_axis(Axis(1));
        let uk = UnitKernel::of(zn0.view(), kernel, o.embedding_gamma_max);
        let plan = match couplings {
            Couplings::Solved => {
                unioma_ot::gromov_wasserstein(
                    cstar.view(),
                    uk.k.view(),
                    None,
                    None,
                    &o.gw_options(),
                )
                .unwrap()
                .plan
            }
            Couplings::Pairing => pairing_coupling(n, &rows).unwrap(),
        };
        let gamma = uk.rbf.as_ref().map(|r| r.1);
        let exact = term_at(&z0, &cstar, &plan, gamma);
        // f32 devices: the embeddings round at ~6e-8 before the host takes them.
        let exact_tol = precision(1e-12, 1e-6).1;
        assert!(
            (vals[0] - exact).abs() < exact_tol,
            "{} vs {exact}",
            vals[0]
        );
        let h = 1e-6;
        for (i, j) in [(0usize, 0usize), (3, 2), (nm - 1, 3)] {
            let mut zp = z0.clone();
            zp[[i, j]] += h;
            let mut zm = z0.clone();
            zm[[i, j]] -= h;
            let fd = (term_at(&zp, &cstar, &plan, gamma) - term_at(&zm, &cstar, &plan, gamma))
                / (2.0 * h);
            let an = g[i * d + j];
            // f32: the graph's normalisation rounds at ~1e-7 relative per op, FD is in f64.
            let tol = precision(1e-6, 1e-4).1;
            assert!(
                (fd - an).abs() < tol * (1.0 + fd.abs()),
                "{kernel:?} {couplings:?} ({i}, {j}): fd {fd} vs graph {an}"
            );
        }
    }

    #[test]
    fn graph_term_has_the_host_value_and_the_gradient_of_finite_differences() {
        let all: Vec<usize> = (0..12).collect();
        check_term_and_gradient(EmbeddingKernel::Rbf, Couplings::Solved, all.clone());
        check_term_and_gradient(EmbeddingKernel::Cosine, Couplings::Solved, all.clone());
        check_term_and_gradient(EmbeddingKernel::Rbf, Couplings::Pairing, all);
        // A modality on every second batch position (q = 2 / n).
        let half: Vec<usize> = (0..12).step_by(2).collect();
        check_term_and_gradient(EmbeddingKernel::Cosine, Couplings::Pairing, half.clone());
        check_term_and_gradient(EmbeddingKernel::Rbf, Couplings::Pairing, half);
    }

    #[test]
    fn held_pairing_couplings_give_the_entrywise_distance() {
        let device = crate::device::test_device();
        let (dtype, tol) = precision(1e-10, 1e-6);
        let n = 10;
        let cstar = rbf_kernel(cloud(n, 3, 4).view(), None).unwrap().0;
        let z = cloud(n, 3, 5);
        let zn = &z
            / &z.map_axis(Axis(1), |r| r.dot(&r).sqrt())
                .insert_axis(Axis(1));
        let k = embedding_kernel(zn.view(), EmbeddingKernel::Rbf, 1e12);
        let zt = Tensor::<2>::from_data(
            TensorData::new(zn.iter().copied().collect::<Vec<_>>(), [n, 3]),
            (&device, dtype),
        );
        let all: Vec<usize> = (0..n).collect();
        let held = StructureOptions {
            couplings: Couplings::Pairing,
            ..opts()
        };
        let GwTerms {
            terms,
            values: vals,
            ..
        } = gw_terms(
            &cstar,
            std::slice::from_ref(&zt),
            std::slice::from_ref(&all),
            &held,
            None,
        )
        .unwrap();
        // T = I / n: d = sum_ik (C*_ik - K_ik)^2 / n^2.
        let want = (&cstar - &k).mapv(|d| d * d).sum() / (n * n) as f64;
        // f32: the embeddings round at ~6e-8 before the value is taken in f64.
        let exact = precision(1e-12, 1e-6).1;
        assert!((vals[0] - want).abs() < exact, "{} vs {want}", vals[0]);
        assert!((values(terms[0].clone())[0] - want).abs() < tol);
        // The solved coupling can only do better.
        let solved = gw_terms(&cstar, &[zt], &[all], &opts(), None)
            .unwrap()
            .values;
        assert!(solved[0] <= want + exact, "{} vs {want}", solved[0]);
    }

    #[test]
    fn products_with_assignment_couplings_match_the_dense_ones() {
        let c = rbf_kernel(cloud(6, 2, 7).view(), None).unwrap().0;
        let k = rbf_kernel(cloud(3, 2, 8).view(), None).unwrap().0;
        let sparse = pairing_coupling(6, &[0, 2, 4]).unwrap();
        let dense = &sparse * 0.5 + 1.0 / 36.0; // feasible, not an assignment
        assert!(row_assignment(&dense).is_none());
        for t in [&sparse, &dense] {
            let g = pull_back(t, &c);
            let want = t.t().dot(&c).dot(t);
            assert!(g.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-15));
            let h = push_forward(t, &k);
            let want = t.dot(&k).dot(&t.t());
            assert!(h.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-15));
        }
    }

    #[test]
    fn pairing_couplings_are_feasible_or_absent() {
        let t = pairing_coupling(6, &[0, 2, 4]).unwrap();
        assert_eq!(t[[1, 0]], 1.0 / 6.0);
        assert_eq!(t[[5, 2]], 1.0 / 6.0);
        assert!(t
            .sum_axis(Axis(1))
            .iter()
            .all(|r| (r - 1.0 / 6.0).abs() < 1e-15));
        assert_eq!(
            pairing_coupling(3, &[0, 1, 2]).unwrap(),
            Array2::<f64>::eye(3) / 3.0
        );
        assert!(pairing_coupling(5, &[0, 2, 4]).is_none());
        assert!(pairing_coupling(6, &[0, 1, 4]).is_none());
    }

    #[test]
    fn precomputed_rbf_distances_give_the_per_batch_kernel() {
        let mut f = InputFeatures::new(InputKernel::Rbf, cloud(40, 5, 3));
        let rows = [7usize, 0, 31, 12, 5, 39, 20];
        let per_batch = f.kernel_of(&rows).unwrap();
        f.precompute();
        assert!(f.distances.is_some());
        let looked_up = f.kernel_of(&rows).unwrap();
        let diff = (&per_batch - &looked_up)
            .mapv(f64::abs)
            .fold(0.0, |a: f64, &b| a.max(b));
        assert!(diff < 1e-12, "{diff}");
    }

    #[test]
    fn consensus_of_identical_kernels_is_that_kernel() {
        let k = rbf_kernel(cloud(10, 2, 3).view(), None).unwrap().0;
        let all: Vec<usize> = (0..10).collect();
        let rows = [all.clone(), all.clone()];
        let c = consensus(&[k.clone(), k.clone()], &rows, &[0.5, 0.5], 10, &opts()).unwrap();
        assert!((&c - &k).iter().all(|d| d.abs() < 1e-9));
        let held = StructureOptions {
            barycenter_couplings: Couplings::Pairing,
            ..opts()
        };
        let c = consensus(&[k.clone(), k.clone()], &rows, &[0.5, 0.5], 10, &held).unwrap();
        assert!((&c - &k).iter().all(|d| d.abs() < 1e-12));
    }

    #[test]
    fn the_barycenter_at_held_pairing_is_the_weighted_mean_and_minimises_at_that_pairing() {
        let n = 12;
        let ks: Vec<Array2<f64>> = (0..3)
            .map(|s| rbf_kernel(cloud(n, 2, 10 + s).view(), None).unwrap().0)
            .collect();
        let all: Vec<usize> = (0..n).collect();
        let rows = vec![all.clone(); 3];
        let lambda = [0.5, 0.3, 0.2];
        let held = StructureOptions {
            barycenter_couplings: Couplings::Pairing,
            ..opts()
        };
        let c = consensus(&ks, &rows, &lambda, n, &held).unwrap();
        let mean = &ks[0] * 0.5 + &ks[1] * 0.3 + &ks[2] * 0.2;
        assert!((&c - &mean).iter().all(|d| d.abs() < 1e-12));
        // At T = I / n the objective sum_m lambda_m GW_T(C, K_m) is smallest at that C.
        let t = Array2::<f64>::eye(n) / n as f64;
        let objective = |c: &Array2<f64>| -> f64 {
            ks.iter()
                .zip(lambda)
                .map(|(k, l)| {
                    l * unioma_ot::gw_value(c.view(), k.view(), t.view(), unioma_ot::Loss::Square)
                        .unwrap()
                })
                .sum()
        };
        let best = objective(&c);
        for (i, j) in [(0, 1), (3, 7), (11, 2)] {
            let mut other = c.clone();
            other[[i, j]] += 1e-3;
            assert!(objective(&other) > best);
        }
        // A downsampled modality (every second row) keeps the closed form's mass.
        let half: Vec<usize> = (0..n).step_by(2).collect();
        let kh = rbf_kernel(cloud(n / 2, 2, 20).view(), None).unwrap().0;
        let c = consensus(
            &[ks[0].clone(), kh.clone()],
            &[all.clone(), half],
            &[0.5, 0.5],
            n,
            &held,
        )
        .unwrap();
        // Position p sits on row p / 2 of the downsampled modality.
        for p in 0..n {
            for q in 0..n {
                let want = 0.5 * ks[0][[p, q]] + 0.5 * kh[[p / 2, q / 2]];
                assert!((c[[p, q]] - want).abs() < 1e-12, "({p}, {q})");
            }
        }
    }
}
