//! Stage 1's inputs: per-sample features of each modality (standardised, pooled pixels, or TCK
//! posteriors), fitted on the train split, and the input kernel `K_x` of a batch's rows.

use ndarray::{Array2, ArrayD, Axis, Ix4};
use rayon::prelude::*;
use unioma_data::{ModalityKind, ModalitySpec};
use unioma_kernels::{pooled_pixels, rbf_kernel, unit_diagonal, Standardizer, Tck, TckOptions};

use crate::config::SeriesKernel;
use crate::error::{Result, TrainError};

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
