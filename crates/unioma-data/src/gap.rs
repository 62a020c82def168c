//! The controlled structural-gap set (the paper's Fig. 1): `M` vector modalities paired
//! instance by instance, where ONE modality (`clustered`) additionally carries latent cluster
//! structure that the others (`plain_1`, `plain_2`, ...) do not show, and optionally a
//! pure-noise modality (`noise`) independent of everything.
//!
//! Generative model (the exact definition, also in `docs/dataset.md`): per instance `i`
//! (a group of `views` samples), a latent instance code `u_i ~ N(0, I_8)` shared by every
//! modality and a cluster `c_i = i mod K`; the cluster position
//! `s_i = sep · e_{c_i} + sigma_w · eps_i` in `R^K` (orthogonal, equidistant centres). Each
//! modality `m` has a fixed random matrix `Q_m` (`D x L_m`, orthonormal columns, so distances
//! are kept exactly) and every sample `j` of instance `i` is
//!
//! ```text
//! clustered:  x = Q_c [s_i ; u_i]        + sigma_n · n_j
//! plain_k:    x = Q_k [leak · s_i ; u_i] + sigma_n · n_j     (leak = 0: the cluster is absent)
//! noise:      x = sqrt(8 / D) · n_j                          (independent of everything)
//! ```
//!
//! with `n_j ~ N(0, I_D)` fresh per sample and modality. Contrastive alignment only needs
//! what the modalities share (`u_i`), so it is free to discard the clusters of `clustered`;
//! the input kernel of `clustered` shows them, so the GW barycenter `C*` does too.
//! Targets: `cluster` (class, the latent `c_i`: the exact ground truth of the structure
//! metrics) and `instance` (group: retrieval relevance, pair discrimination and the splits).

use std::collections::BTreeMap;

use ndarray::{Array1, ArrayD, IxDyn};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result};
use crate::manifest::{
    Manifest, ModalityKind, ModalitySpec, Provenance, TargetKind, TargetSpec, FORMAT,
};
use crate::store::{Split, TargetData};

/// Generator name in provenance.
pub const GENERATOR: &str = "unioma-gap";
const VERSION: &str = "1";
/// Dimension of the shared instance code `u_i`.
pub const INSTANCE_DIM: usize = 8;

/// Parameters of the generator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GapConfig {
    /// Samples to generate (rounded up to whole instances of `views` samples).
    pub samples: usize,
    /// Seed.
    pub seed: u64,
    /// Latent clusters `K` (2 to `dim`).
    pub clusters: usize,
    /// Paired modalities (the clustered one and `modalities - 1` plain ones; at least 2).
    pub modalities: usize,
    /// Also write a pure-noise modality `noise` (independent of everything).
    pub noise_modality: bool,
    /// Samples per instance (the group size of `instance`; at least 2 so pairs exist).
    pub views: usize,
    /// Observed dimension `D` of every modality (at least `K + 8`).
    pub dim: usize,
    /// Distance of each cluster centre from the origin along its own axis (`sep`).
    pub separation: f64,
    /// Spread within a cluster (`sigma_w`).
    pub cluster_spread: f64,
    /// Per-sample noise of the paired modalities (`sigma_n`).
    pub noise: f64,
    /// Cluster signal in the plain modalities (`leak`; 0 = absent).
    pub leak: f64,
    /// Fractions of instances for train and val (test gets the rest).
    pub split: (f64, f64),
}

impl Default for GapConfig {
    fn default() -> Self {
        GapConfig {
            samples: 2000,
            seed: 0,
            clusters: 4,
            modalities: 3,
            noise_modality: false,
            views: 4,
            dim: 32,
            separation: 6.0,
            cluster_spread: 0.5,
            noise: 0.3,
            leak: 0.0,
            split: (0.7, 0.15),
        }
    }
}

/// Names of the modalities [`generate`] writes for `config`, in order.
pub fn modality_names(config: &GapConfig) -> Vec<String> {
    let mut names = vec!["clustered".to_string()];
    names.extend((1..config.modalities).map(|k| format!("plain_{k}")));
    if config.noise_modality {
        names.push("noise".into());
    }
    names
}

fn invalid(name: &'static str, reason: String) -> DataError {
    DataError::InvalidOption { name, reason }
}

fn check(config: &GapConfig) -> Result<()> {
    let k = config.clusters;
    if k < 2 {
        return Err(invalid("clusters", format!("need at least 2, got {k}")));
    }
    if config.modalities < 2 {
        return Err(invalid(
            "modalities",
            format!(
                "need at least 2 paired modalities (the clustered one and a plain one), got {}",
                config.modalities
            ),
        ));
    }
    if config.views < 2 {
        return Err(invalid(
            "views",
            format!("need at least 2 samples per instance, got {}", config.views),
        ));
    }
    if config.dim < k + INSTANCE_DIM {
        return Err(invalid(
            "dim",
            format!(
                "the observed dimension {} must hold the {k} cluster and {INSTANCE_DIM} instance dimensions",
                config.dim
            ),
        ));
    }
    for (name, v) in [
        ("separation", config.separation),
        ("cluster_spread", config.cluster_spread),
        ("noise", config.noise),
        ("leak", config.leak),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(invalid(name, format!("must be finite and >= 0, got {v}")));
        }
    }
    let (tr, va) = config.split;
    if !(tr > 0.0 && va >= 0.0 && tr + va < 1.0) {
        return Err(invalid(
            "split",
            format!("train {tr} and val {va} must be > 0, >= 0 and leave room for test"),
        ));
    }
    Ok(())
}

/// A standard normal draw (Box–Muller; one value per call keeps the stream simple).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// `d x l` with orthonormal columns (Gram–Schmidt on Gaussian columns), row-major.
fn orthonormal(d: usize, l: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let mut cols: Vec<Vec<f64>> = Vec::with_capacity(l);
    while cols.len() < l {
        let mut v: Vec<f64> = (0..d).map(|_| normal(rng)).collect();
        for c in &cols {
            let dot: f64 = v.iter().zip(c).map(|(a, b)| a * b).sum();
            for (a, b) in v.iter_mut().zip(c) {
                *a -= dot * b;
            }
        }
        let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        if norm > 1e-6 {
            cols.push(v.into_iter().map(|a| a / norm).collect());
        }
    }
    let mut q = vec![0.0; d * l];
    for (j, c) in cols.iter().enumerate() {
        for (i, &v) in c.iter().enumerate() {
            q[i * l + j] = v;
        }
    }
    q
}

fn manifest(config: &GapConfig, sizes: BTreeMap<String, usize>) -> Manifest {
    Manifest {
        format: FORMAT.into(),
        name: "gap".into(),
        modalities: modality_names(config)
            .into_iter()
            .map(|name| ModalitySpec {
                name,
                kind: ModalityKind::Vector,
                shape: vec![config.dim],
                missing: false,
            })
            .collect(),
        targets: vec![
            TargetSpec {
                name: "cluster".into(),
                kind: TargetKind::Class,
                shape: vec![],
                classes: Some(config.clusters),
            },
            TargetSpec {
                name: "instance".into(),
                kind: TargetKind::Group,
                shape: vec![],
                classes: None,
            },
        ],
        splits: sizes,
        provenance: Provenance {
            generator: GENERATOR.into(),
            version: VERSION.into(),
            seed: config.seed,
            parameters: serde_json::to_value(config).expect("config serialises"),
        },
    }
}

/// Generates the dataset: its manifest and the `train`, `val` and `test` splits (by
/// instance). The same config gives the same bytes.
pub fn generate(config: &GapConfig) -> Result<(Manifest, BTreeMap<String, Split>)> {
    check(config)?;
    let (k, d, views) = (config.clusters, config.dim, config.views);
    let names = modality_names(config);
    let paired = config.modalities;
    let instances = config.samples.div_ceil(views).max(3);
    // Every value is held twice (generated, then split) before it is written: float32
    // features of every modality, two int64 targets.
    let per_sample = (names.len() * d * 4 + 2 * 8) as u128;
    unioma_io::budget::check(
        format!("gap with {} samples", config.samples),
        (instances as u128 * views as u128)
            .saturating_mul(per_sample)
            .saturating_mul(2),
    )?;
    // The fixed mixing matrices: one stream of their own.
    let mut mix_rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x6A9_0001);
    let lat = k + INSTANCE_DIM;
    let mixes: Vec<Vec<f64>> = (0..paired)
        .map(|_| orthonormal(d, lat, &mut mix_rng))
        .collect();
    let noise_scale = (INSTANCE_DIM as f64 / d as f64).sqrt();
    // Per instance: its own ChaCha8 stream of the seed.
    let mut data: Vec<Vec<f32>> = vec![Vec::with_capacity(instances * views * d); names.len()];
    let mut cluster = Vec::with_capacity(instances * views);
    let mut instance = Vec::with_capacity(instances * views);
    for i in 0..instances {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        rng.set_stream(i as u64);
        let c = i % k;
        let u: Vec<f64> = (0..INSTANCE_DIM).map(|_| normal(&mut rng)).collect();
        let s: Vec<f64> = (0..k)
            .map(|a| {
                let centre = if a == c { config.separation } else { 0.0 };
                centre + config.cluster_spread * normal(&mut rng)
            })
            .collect();
        for _ in 0..views {
            for (m, mix) in mixes.iter().enumerate() {
                let leak = if m == 0 { 1.0 } else { config.leak };
                let z: Vec<f64> = s
                    .iter()
                    .map(|v| leak * v)
                    .chain(u.iter().copied())
                    .collect();
                for row in 0..d {
                    let x: f64 = mix[row * lat..(row + 1) * lat]
                        .iter()
                        .zip(&z)
                        .map(|(a, b)| a * b)
                        .sum::<f64>()
                        + config.noise * normal(&mut rng);
                    data[m].push(x as f32);
                }
            }
            if config.noise_modality {
                for _ in 0..d {
                    data[paired].push((noise_scale * normal(&mut rng)) as f32);
                }
            }
            cluster.push(c as i64);
            instance.push(i as i64);
        }
    }
    // Split by instance.
    let which = crate::push::split_groups(instances, config.split, config.seed ^ 0x6A9_5117);
    let mut splits = BTreeMap::new();
    for split in ["train", "val", "test"] {
        let rows: Vec<usize> = (0..instance.len())
            .filter(|&r| which[instance[r] as usize] == split)
            .collect();
        if rows.is_empty() && split == "val" {
            continue;
        }
        let n = rows.len();
        let mut modalities = BTreeMap::new();
        for (m, name) in names.iter().enumerate() {
            let v: Vec<f32> = rows
                .iter()
                .flat_map(|&r| data[m][r * d..(r + 1) * d].iter().copied())
                .collect();
            modalities.insert(
                name.clone(),
                ArrayD::from_shape_vec(IxDyn(&[n, d]), v).expect("sizes match"),
            );
        }
        let mut targets = BTreeMap::new();
        targets.insert(
            "cluster".into(),
            TargetData::Labels(Array1::from_iter(rows.iter().map(|&r| cluster[r]))),
        );
        targets.insert(
            "instance".into(),
            TargetData::Labels(Array1::from_iter(rows.iter().map(|&r| instance[r]))),
        );
        splits.insert(
            split.to_string(),
            Split {
                n,
                modalities,
                targets,
            },
        );
    }
    let sizes = splits.iter().map(|(k, s)| (k.clone(), s.n)).collect();
    Ok((manifest(config, sizes), splits))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(x: &ArrayD<f32>) -> Vec<Vec<f64>> {
        let d = x.shape()[1];
        x.as_slice()
            .expect("standard layout")
            .chunks(d)
            .map(|r| r.iter().map(|&v| v as f64).collect())
            .collect()
    }

    fn labels(t: &TargetData) -> Vec<i64> {
        match t {
            TargetData::Labels(l) => l.to_vec(),
            TargetData::Values(_) => panic!("labels expected"),
        }
    }

    fn dist2(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum()
    }

    /// Between-cluster over within-cluster variance (traces).
    fn fisher_ratio(x: &[Vec<f64>], y: &[i64], k: usize) -> f64 {
        let d = x[0].len();
        let mean = |idx: &mut dyn Iterator<Item = &Vec<f64>>| {
            let mut m = vec![0.0; d];
            let mut n = 0.0;
            for r in idx {
                for (a, b) in m.iter_mut().zip(r) {
                    *a += b;
                }
                n += 1.0;
            }
            (m.into_iter().map(|a| a / n).collect::<Vec<_>>(), n)
        };
        let (all, _) = mean(&mut x.iter());
        let (mut between, mut within) = (0.0, 0.0);
        for c in 0..k as i64 {
            let (mc, n) = mean(&mut x.iter().zip(y).filter(|(_, &l)| l == c).map(|p| p.0));
            between += n * dist2(&mc, &all);
            within += x
                .iter()
                .zip(y)
                .filter(|(_, &l)| l == c)
                .map(|(r, _)| dist2(r, &mc))
                .sum::<f64>();
        }
        between / within
    }

    /// Nearest class mean fitted on train, accuracy on test.
    fn centroid_accuracy(
        train: (&[Vec<f64>], &[i64]),
        test: (&[Vec<f64>], &[i64]),
        k: usize,
    ) -> f64 {
        let d = train.0[0].len();
        let mut means = vec![vec![0.0; d]; k];
        let mut counts = vec![0.0; k];
        for (r, &l) in train.0.iter().zip(train.1) {
            for (a, b) in means[l as usize].iter_mut().zip(r) {
                *a += b;
            }
            counts[l as usize] += 1.0;
        }
        for (m, n) in means.iter_mut().zip(&counts) {
            m.iter_mut().for_each(|a| *a /= n);
        }
        let hits = test
            .0
            .iter()
            .zip(test.1)
            .filter(|(r, &l)| {
                let best = (0..k)
                    .min_by(|&a, &b| dist2(r, &means[a]).total_cmp(&dist2(r, &means[b])))
                    .expect("k >= 2");
                best == l as usize
            })
            .count();
        hits as f64 / test.0.len() as f64
    }

    /// Fraction of samples whose nearest other sample (same split, same modality) is of the
    /// same instance.
    fn nn_same_instance(x: &[Vec<f64>], g: &[i64]) -> f64 {
        let hits = (0..x.len())
            .filter(|&i| {
                let j = (0..x.len())
                    .filter(|&j| j != i)
                    .min_by(|&a, &b| dist2(&x[i], &x[a]).total_cmp(&dist2(&x[i], &x[b])))
                    .expect("two samples");
                g[i] == g[j]
            })
            .count();
        hits as f64 / x.len() as f64
    }

    #[test]
    fn shapes_targets_and_splits_by_instance() {
        let cfg = GapConfig {
            samples: 201,
            noise_modality: true,
            ..Default::default()
        };
        let (m, splits) = generate(&cfg).unwrap();
        let names: Vec<&str> = m.modalities.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["clustered", "plain_1", "plain_2", "noise"]);
        assert_eq!(m.target("cluster").unwrap().classes, Some(4));
        let total: usize = splits.values().map(|s| s.n).sum();
        assert_eq!(total, 204, "rounded up to whole instances of 4");
        let mut seen = BTreeMap::new();
        for (name, s) in &splits {
            for x in s.modalities.values() {
                assert_eq!(x.shape(), &[s.n, 32]);
                assert!(x.iter().all(|v| v.is_finite()));
            }
            for g in labels(&s.targets["instance"]) {
                assert_eq!(
                    *seen.entry(g).or_insert(name.clone()),
                    *name,
                    "instance {g}"
                );
            }
            assert!(labels(&s.targets["cluster"])
                .iter()
                .all(|&c| (0..4).contains(&c)));
        }
        assert_eq!(seen.len(), 51);
        // What write_dataset accepts, Dataset::open reads back.
        let dir = tempfile::tempdir().unwrap();
        crate::write_dataset(dir.path(), &m, &splits).unwrap();
        let ds = crate::Dataset::open(dir.path()).unwrap();
        assert_eq!(ds.manifest, m);
        // Bad options name themselves.
        for (bad, key) in [
            (
                GapConfig {
                    clusters: 1,
                    ..cfg.clone()
                },
                "clusters",
            ),
            (
                GapConfig {
                    clusters: 30,
                    ..cfg.clone()
                },
                "dim",
            ),
            (
                GapConfig {
                    modalities: 1,
                    ..cfg.clone()
                },
                "modalities",
            ),
            (
                GapConfig {
                    views: 1,
                    ..cfg.clone()
                },
                "views",
            ),
        ] {
            let e = generate(&bad).unwrap_err().to_string();
            assert!(e.contains(key), "{e}");
        }
    }

    #[test]
    fn same_seed_same_bytes_other_seed_other_bytes() {
        let write = |seed: u64| {
            let dir = tempfile::tempdir().unwrap();
            let (m, s) = generate(&GapConfig {
                samples: 120,
                seed,
                noise_modality: true,
                ..Default::default()
            })
            .unwrap();
            crate::write_dataset(dir.path(), &m, &s).unwrap();
            let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir.path())
                .unwrap()
                .map(|e| {
                    let p = e.unwrap().path();
                    (
                        p.file_name().unwrap().to_string_lossy().into_owned(),
                        std::fs::read(&p).unwrap(),
                    )
                })
                .collect();
            files.sort();
            files
        };
        let (a, b, c) = (write(7), write(7), write(8));
        assert_eq!(a.len(), 4, "manifest + three splits");
        assert_eq!(a, b);
        let train = |f: &[(String, Vec<u8>)]| {
            f.iter()
                .find(|(n, _)| n == "train.safetensors")
                .unwrap()
                .1
                .clone()
        };
        assert_ne!(train(&a), train(&c));
    }

    #[test]
    fn only_the_clustered_modality_shows_the_clusters_and_noise_is_independent() {
        let cfg = GapConfig {
            samples: 800,
            seed: 3,
            noise_modality: true,
            ..Default::default()
        };
        let (_, splits) = generate(&cfg).unwrap();
        let (tr, te) = (&splits["train"], &splits["test"]);
        let (ytr, yte) = (
            labels(&tr.targets["cluster"]),
            labels(&te.targets["cluster"]),
        );
        let chance = 1.0 / cfg.clusters as f64;
        for name in ["clustered", "plain_1", "plain_2", "noise"] {
            let (xtr, xte) = (rows(&tr.modalities[name]), rows(&te.modalities[name]));
            let ratio = fisher_ratio(&xtr, &ytr, cfg.clusters);
            let acc = centroid_accuracy((&xtr, &ytr), (&xte, &yte), cfg.clusters);
            let nn = nn_same_instance(&xte, &labels(&te.targets["instance"]));
            if name == "clustered" {
                assert!(ratio > 1.5, "{name}: between/within {ratio}");
                assert!(acc > 0.95, "{name}: centroid accuracy {acc}");
            } else {
                assert!(ratio < 0.05, "{name}: between/within {ratio}");
                assert!(
                    (acc - chance).abs() < 0.15,
                    "{name}: centroid accuracy {acc}"
                );
            }
            if name == "noise" {
                // 3 same-instance neighbours among ~120: chance is about 2.5 %.
                assert!(nn < 0.1, "{name}: nearest neighbour same instance {nn}");
            } else {
                assert!(nn > 0.8, "{name}: nearest neighbour same instance {nn}");
            }
        }
        // With leak the plain modalities show the clusters too.
        let (_, leaky) = generate(&GapConfig {
            leak: 1.0,
            ..cfg.clone()
        })
        .unwrap();
        let x = rows(&leaky["train"].modalities["plain_1"]);
        let y = labels(&leaky["train"].targets["cluster"]);
        assert!(fisher_ratio(&x, &y, cfg.clusters) > 1.5);
    }
}
