//! How hard is cross-modal retrieval on a dataset before any training? Raw features (images
//! average-pooled to at most 16 x 16, series and vectors flattened), standardised with train
//! statistics, PCA per modality and a regularised linear CCA per modality pair, all fitted on
//! the train split; test queries of one modality rank the test samples of the other by
//! cosine similarity of their canonical variates, relevant = same group (object).

use ndarray::{Array1, Array2};
use rand::{seq::SliceRandom, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use unioma_data::{DataError, Dataset, ModalityKind, TargetData, TargetKind};
use unioma_eval::cca::{Cca, Pca};
use unioma_eval::retrieval::mean_average_precision;
use unioma_kernels::Standardizer;

use crate::{ExperimentError, Result};

/// Options of [`raw_retrieval`].
#[derive(Debug, Clone)]
pub struct RawRetrievalOptions {
    /// Ordered modality pairs (query, gallery); empty = every ordered pair.
    pub pairs: Vec<(String, String)>,
    /// Principal components kept per modality.
    pub pca: usize,
    /// Canonical directions used for retrieval.
    pub dims: usize,
    /// Ridge on each covariance, relative to its mean variance.
    pub ridge: f64,
    /// Split to retrieve in (fitting is always on `train`).
    pub split: String,
    /// Seed of the chance-level estimate.
    pub seed: u64,
}

impl Default for RawRetrievalOptions {
    fn default() -> Self {
        RawRetrievalOptions {
            pairs: Vec::new(),
            pca: 64,
            dims: 16,
            ridge: 1e-3,
            split: "test".into(),
            seed: 0,
        }
    }
}

/// One retrieval direction.
#[derive(Debug, Clone, Serialize)]
pub struct RawRetrievalRow {
    /// Query modality.
    pub from: String,
    /// Gallery modality.
    pub to: String,
    /// mAP of the CCA variates.
    pub map: f64,
    /// mAP of the same rankings against shuffled gallery labels (mean of 10 draws).
    pub chance: f64,
    /// Leading canonical correlations on train.
    pub correlations: Vec<f64>,
}

/// Raw features of one modality, `(n, d)`.
fn features(kind: ModalityKind, shape: &[usize], data: &ndarray::ArrayD<f32>) -> Array2<f64> {
    let n = data.shape()[0];
    let flat = data
        .to_shape((n, data.len() / n.max(1)))
        .expect("standard layout")
        .mapv(f64::from);
    if kind != ModalityKind::Image {
        return flat;
    }
    let (c, h, w) = (shape[0], shape[1], shape[2]);
    let f = h.div_ceil(16).max(w.div_ceil(16));
    let (ph, pw) = (h.div_ceil(f), w.div_ceil(f));
    let mut out = Array2::zeros((n, c * ph * pw));
    for s in 0..n {
        for ch in 0..c {
            for i in 0..h {
                for j in 0..w {
                    let v = flat[[s, ch * h * w + i * w + j]];
                    out[[s, ch * ph * pw + (i / f) * pw + j / f]] += v;
                }
            }
        }
    }
    // Average over the cells actually covered (edge cells may be partial).
    for ch in 0..c {
        for pi in 0..ph {
            for pj in 0..pw {
                let cells = ((pi * f + f).min(h) - pi * f) * ((pj * f + f).min(w) - pj * f);
                out.column_mut(ch * ph * pw + pi * pw + pj)
                    .mapv_inplace(|v| v / cells as f64);
            }
        }
    }
    out
}

fn labels(split: &unioma_data::Split, name: &str) -> Result<Array1<i64>> {
    match split.targets.get(name) {
        Some(TargetData::Labels(l)) => Ok(l.clone()),
        _ => Err(ExperimentError::Spec {
            origin: format!("group target '{name}'"),
            message: "missing or not integer labels".into(),
        }),
    }
}

/// Retrieval mAP of a linear CCA on raw features, for each requested direction.
pub fn raw_retrieval(ds: &Dataset, opts: &RawRetrievalOptions) -> Result<Vec<RawRetrievalRow>> {
    let m = &ds.manifest;
    let group = m
        .targets
        .iter()
        .find(|t| t.kind == TargetKind::Group)
        .ok_or_else(|| ExperimentError::Spec {
            origin: ds.dir.display().to_string(),
            message: "the dataset has no group target: retrieval needs one (relevant = same group)"
                .into(),
        })?
        .name
        .clone();
    let pairs = if opts.pairs.is_empty() {
        let names: Vec<&str> = m.modalities.iter().map(|s| s.name.as_str()).collect();
        let mut p = Vec::new();
        for a in &names {
            for b in &names {
                if a != b {
                    p.push((a.to_string(), b.to_string()));
                }
            }
        }
        p
    } else {
        opts.pairs.clone()
    };
    for (a, b) in &pairs {
        for name in [a, b] {
            if m.modality(name).is_none() {
                return Err(DataError::Unknown {
                    what: "modality",
                    name: name.clone(),
                    known: m
                        .modalities
                        .iter()
                        .map(|s| s.name.clone())
                        .collect::<Vec<_>>()
                        .join(", "),
                }
                .into());
            }
        }
        if a == b {
            return Err(ExperimentError::Spec {
                origin: format!("pair {a}:{b}"),
                message: "query and gallery modalities must differ".into(),
            });
        }
    }
    if opts.dims == 0 || opts.pca == 0 {
        return Err(ExperimentError::Spec {
            origin: "--dims/--pca".into(),
            message: "must be at least 1".into(),
        });
    }
    let train = ds.load("train")?;
    let test = ds.load(&opts.split)?;
    let test_labels = labels(&test, &group)?;
    // PCA scores per modality, computed once.
    let mut scores = std::collections::BTreeMap::new();
    for (a, b) in &pairs {
        for name in [a, b] {
            if scores.contains_key(name) {
                continue;
            }
            let spec = m.modality(name).expect("checked");
            let tr = features(spec.kind, &spec.shape, &train.modalities[name]);
            let te = features(spec.kind, &spec.shape, &test.modalities[name]);
            let st = Standardizer::fit(tr.view()).map_err(|e| ExperimentError::Spec {
                origin: format!("modality '{name}'"),
                message: e.to_string(),
            })?;
            let (tr, te) = (
                st.transform(tr.view()).expect("fitted on these columns"),
                st.transform(te.view()).map_err(|e| ExperimentError::Spec {
                    origin: format!("modality '{name}' in split '{}'", opts.split),
                    message: e.to_string(),
                })?,
            );
            let pca = Pca::fit(tr.view(), opts.pca)?;
            scores.insert(
                name.clone(),
                (pca.transform(tr.view())?, pca.transform(te.view())?),
            );
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut rows = Vec::new();
    for (a, b) in &pairs {
        let (xa, ta) = &scores[a];
        let (xb, tb) = &scores[b];
        let cca = Cca::fit(xa.view(), xb.view(), opts.dims, opts.ridge)?;
        let (qa, gb) = (cca.transform_x(ta.view())?, cca.transform_y(tb.view())?);
        let map =
            mean_average_precision(qa.view(), test_labels.view(), gb.view(), test_labels.view())?;
        let mut chance = 0.0;
        for _ in 0..10 {
            let mut shuffled = test_labels.to_vec();
            shuffled.shuffle(&mut rng);
            chance += mean_average_precision(
                qa.view(),
                test_labels.view(),
                gb.view(),
                Array1::from(shuffled).view(),
            )?;
        }
        rows.push(RawRetrievalRow {
            from: a.clone(),
            to: b.clone(),
            map,
            chance: chance / 10.0,
            correlations: cca.correlations.clone(),
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::ArrayD;

    #[test]
    fn images_are_average_pooled_to_at_most_16_by_16() {
        // One sample, 2 channels of 34 x 20: pooling factor 3 gives 12 x 7 cells, the last
        // row and column partial.
        let (c, h, w) = (2, 34, 20);
        let data = ArrayD::from_shape_fn(vec![1, c, h, w], |i| {
            (i[1] * 1000 + i[2] * 10 + i[3]) as f32
        });
        let f = features(ModalityKind::Image, &[c, h, w], &data);
        assert_eq!(f.shape(), &[1, c * 12 * 7]);
        // Cell (0, 0) of channel 0: rows 0..3, cols 0..3 -> mean 10 * 1 + 1 = 11.
        assert!((f[[0, 0]] - 11.0).abs() < 1e-9);
        // Last cell of channel 1: rows 33..34, cols 18..20 -> 1000 + 330 + 18.5.
        assert!((f[[0, c * 12 * 7 - 1]] - 1348.5).abs() < 1e-9);
        // Series pass through flattened.
        let s = ArrayD::from_shape_fn(vec![3, 4, 2], |i| i[1] as f32);
        assert_eq!(features(ModalityKind::Series, &[4, 2], &s).shape(), &[3, 8]);
    }
}
