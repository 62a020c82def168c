//! The generic importer: per-modality `.npy` or CSV files plus label files become a dataset,
//! split by group (trajectory, object, recording) so no group spans two splits.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ndarray::{Array1, ArrayD, Axis, IxDyn};
use ndarray_npy::ReadNpyExt;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::{DataError, Result};
use crate::manifest::{
    Manifest, ModalityKind, ModalitySpec, Provenance, TargetKind, TargetSpec, FORMAT,
};
use crate::store::{Split, TargetData};

/// One input file and the kind it is read as (`None`: inferred from the array's rank).
#[derive(Debug, Clone, PartialEq)]
pub struct Source<K> {
    /// Name in the dataset.
    pub name: String,
    /// `.npy` or `.csv` file.
    pub path: PathBuf,
    /// Kind.
    pub kind: K,
}

/// What to import.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportSpec {
    /// Dataset name.
    pub name: String,
    /// Modalities; `kind` `None` infers vector (rank 2), series (rank 3), image (rank 4).
    pub modalities: Vec<Source<Option<ModalityKind>>>,
    /// Targets.
    pub targets: Vec<Source<TargetKind>>,
    /// Group ids per sample (`None`: every sample is its own group).
    pub group: Option<PathBuf>,
    /// Fractions of groups for train, val, test (summing to 1).
    pub split: (f64, f64, f64),
    /// Seed of the split.
    pub seed: u64,
}

fn read_array(path: &Path) -> Result<ArrayD<f64>> {
    let io = |e: std::io::Error| DataError::Io {
        path: path.to_path_buf(),
        action: "read",
        source: e,
    };
    let bad = |reason: String| DataError::Field {
        path: path.to_path_buf(),
        field: "(file)".into(),
        reason,
    };
    match path.extension().and_then(|e| e.to_str()) {
        Some("npy") => {
            let open = || {
                std::fs::File::open(path)
                    .map(std::io::BufReader::new)
                    .map_err(io)
            };
            if let Ok(a) = ArrayD::<f64>::read_npy(open()?) {
                return Ok(a);
            }
            if let Ok(a) = ArrayD::<f32>::read_npy(open()?) {
                return Ok(a.mapv(f64::from));
            }
            if let Ok(a) = ArrayD::<i64>::read_npy(open()?) {
                return Ok(a.mapv(|v| v as f64));
            }
            ArrayD::<i32>::read_npy(open()?)
                .map(|a| a.mapv(f64::from))
                .map_err(|e| bad(format!("not a float or integer .npy array ({e})")))
        }
        Some("csv") => {
            let mut rdr = csv::ReaderBuilder::new()
                .has_headers(false)
                .trim(csv::Trim::All)
                .from_path(path)
                .map_err(|e| bad(e.to_string()))?;
            let mut rows: Vec<Vec<f64>> = Vec::new();
            for (r, rec) in rdr.records().enumerate() {
                let rec = rec.map_err(|e| bad(e.to_string()))?;
                let row: std::result::Result<Vec<f64>, _> = rec
                    .iter()
                    .map(|c| {
                        if c.is_empty() {
                            Ok(f64::NAN)
                        } else {
                            c.parse::<f64>()
                        }
                    })
                    .collect();
                match row {
                    Ok(v) => rows.push(v),
                    // A first line that is not numeric is a header.
                    Err(_) if r == 0 => continue,
                    Err(e) => return Err(bad(format!("row {}: {e}", r + 1))),
                }
            }
            let width = rows.first().map_or(0, |r| r.len());
            if let Some(k) = rows.iter().position(|r| r.len() != width) {
                return Err(bad(format!(
                    "row {} has {} columns, the first has {width}",
                    k + 1,
                    rows[k].len()
                )));
            }
            let n = rows.len();
            ArrayD::from_shape_vec(IxDyn(&[n, width]), rows.into_iter().flatten().collect())
                .map_err(|e| bad(e.to_string()))
        }
        _ => Err(bad("expected a .npy or .csv file".into())),
    }
}

/// Every file must hold as many samples as the first one read.
fn check_rows(n: &mut Option<(usize, PathBuf)>, rows: usize, path: &Path) -> Result<()> {
    match n {
        Some((m, first)) if *m != rows => Err(DataError::Field {
            path: path.to_path_buf(),
            field: "(rows)".into(),
            reason: format!("{rows} samples, but {} has {m}", first.display()),
        }),
        Some(_) => Ok(()),
        None => {
            *n = Some((rows, path.to_path_buf()));
            Ok(())
        }
    }
}

/// Reads the files, checks them against each other and splits by group.
pub fn import(spec: &ImportSpec) -> Result<(Manifest, BTreeMap<String, Split>)> {
    let (tr, va, te) = spec.split;
    if !(tr > 0.0 && va >= 0.0 && te > 0.0 && ((tr + va + te) - 1.0).abs() < 1e-9) {
        return Err(DataError::InvalidOption {
            name: "split",
            reason: format!("fractions {tr}, {va}, {te} must be > 0 (val >= 0) and sum to 1"),
        });
    }
    if spec.modalities.is_empty() {
        return Err(DataError::InvalidOption {
            name: "modality",
            reason: "give at least one --modality NAME=PATH".into(),
        });
    }
    let mut n: Option<(usize, PathBuf)> = None;
    let mut modalities = Vec::new();
    let mut mod_data = BTreeMap::new();
    for src in &spec.modalities {
        let mut a = read_array(&src.path)?;
        let field = |reason: String| DataError::Field {
            path: src.path.clone(),
            field: src.name.clone(),
            reason,
        };
        let kind = match (src.kind, a.ndim()) {
            (Some(k), _) => k,
            (None, 2) => ModalityKind::Vector,
            (None, 3) => ModalityKind::Series,
            (None, 4) => ModalityKind::Image,
            (None, r) => {
                return Err(field(format!(
                    "cannot infer a kind for a rank-{r} array; give NAME=PATH:kind"
                )))
            }
        };
        let want = match kind {
            ModalityKind::Vector => 2,
            ModalityKind::Series => 3,
            ModalityKind::Image => 4,
        };
        if kind == ModalityKind::Image && a.ndim() == 3 {
            let s = a.shape().to_vec();
            a = a
                .into_shape_with_order(IxDyn(&[s[0], 1, s[1], s[2]]))
                .expect("same size");
        }
        if kind == ModalityKind::Vector && a.ndim() == 1 {
            let len = a.len();
            a = a
                .into_shape_with_order(IxDyn(&[len, 1]))
                .expect("same size");
        }
        if a.ndim() != want {
            return Err(field(format!(
                "a {kind:?} modality needs a rank-{want} array, got shape {:?}",
                a.shape()
            )));
        }
        check_rows(&mut n, a.shape()[0], &src.path)?;
        let has_nan = a.iter().any(|v| v.is_nan());
        if a.iter().any(|v| v.is_infinite()) || (has_nan && kind != ModalityKind::Series) {
            return Err(field(format!(
                "non-finite values; only series may hold NaN (missing), not {kind:?} data"
            )));
        }
        modalities.push(ModalitySpec {
            name: src.name.clone(),
            kind,
            shape: a.shape()[1..].to_vec(),
            missing: has_nan,
        });
        mod_data.insert(src.name.clone(), a.mapv(|v| v as f32));
    }
    let mut targets = Vec::new();
    let mut tgt_data = BTreeMap::new();
    let labels_of = |a: &ArrayD<f64>, src: &Path, name: &str| -> Result<Array1<i64>> {
        let flat: Vec<f64> = a.iter().copied().collect();
        if a.ndim() > 2 || (a.ndim() == 2 && a.shape()[1] != 1) {
            return Err(DataError::Field {
                path: src.to_path_buf(),
                field: name.to_string(),
                reason: format!("labels must be one per sample, got shape {:?}", a.shape()),
            });
        }
        if let Some(v) = flat.iter().find(|v| !v.is_finite() || v.fract() != 0.0) {
            return Err(DataError::Field {
                path: src.to_path_buf(),
                field: name.to_string(),
                reason: format!("label {v} is not an integer"),
            });
        }
        Ok(Array1::from_iter(flat.into_iter().map(|v| v as i64)))
    };
    for src in &spec.targets {
        let a = read_array(&src.path)?;
        check_rows(&mut n, a.shape().first().copied().unwrap_or(0), &src.path)?;
        let (t, shape, classes) = match src.kind {
            TargetKind::Regression => {
                let a = if a.ndim() == 1 {
                    a.insert_axis(Axis(1))
                } else {
                    a
                };
                if a.iter().any(|v| !v.is_finite()) {
                    return Err(DataError::Field {
                        path: src.path.clone(),
                        field: src.name.clone(),
                        reason: "non-finite regression target".into(),
                    });
                }
                let shape = a.shape()[1..].to_vec();
                (TargetData::Values(a.mapv(|v| v as f32)), shape, None)
            }
            TargetKind::Class | TargetKind::Group => {
                let l = labels_of(&a, &src.path, &src.name)?;
                if src.kind == TargetKind::Class && l.iter().any(|&v| v < 0) {
                    return Err(DataError::Field {
                        path: src.path.clone(),
                        field: src.name.clone(),
                        reason: "class labels must be >= 0".into(),
                    });
                }
                let classes = (src.kind == TargetKind::Class)
                    .then(|| l.iter().max().map_or(0, |&m| m as usize + 1));
                (TargetData::Labels(l), vec![], classes)
            }
        };
        targets.push(TargetSpec {
            name: src.name.clone(),
            kind: src.kind,
            shape,
            classes,
        });
        tgt_data.insert(src.name.clone(), t);
    }
    let total = n.as_ref().map_or(0, |x| x.0);
    let groups: Array1<i64> = match &spec.group {
        Some(path) => {
            let a = read_array(path)?;
            check_rows(&mut n, a.shape().first().copied().unwrap_or(0), path)?;
            labels_of(&a, path, "group")?
        }
        None => Array1::from_iter(0..total as i64),
    };
    if total < 3 {
        return Err(DataError::InvalidOption {
            name: "samples",
            reason: format!("{total} samples cannot fill three splits"),
        });
    }
    if !tgt_data.contains_key("group") {
        targets.push(TargetSpec {
            name: "group".into(),
            kind: TargetKind::Group,
            shape: vec![],
            classes: None,
        });
        tgt_data.insert("group".into(), TargetData::Labels(groups.clone()));
    }
    let mut distinct: Vec<i64> = groups.to_vec();
    distinct.sort_unstable();
    distinct.dedup();
    if distinct.len() < 3 {
        return Err(DataError::InvalidOption {
            name: "group",
            reason: format!(
                "{} distinct groups cannot fill three splits",
                distinct.len()
            ),
        });
    }
    distinct.shuffle(&mut ChaCha8Rng::seed_from_u64(spec.seed));
    let g = distinct.len();
    let n_tr = ((tr * g as f64).round() as usize).clamp(1, g - 2);
    let n_va = if va > 0.0 {
        ((va * g as f64).round() as usize).clamp(1, g - n_tr - 1)
    } else {
        0
    };
    let split_of: BTreeMap<i64, &str> = distinct
        .iter()
        .enumerate()
        .map(|(r, &id)| {
            (
                id,
                if r < n_tr {
                    "train"
                } else if r < n_tr + n_va {
                    "val"
                } else {
                    "test"
                },
            )
        })
        .collect();
    let mut splits = BTreeMap::new();
    for name in ["train", "val", "test"] {
        let idx: Vec<usize> = (0..total)
            .filter(|&i| split_of[&groups[i]] == name)
            .collect();
        if idx.is_empty() && name == "val" {
            continue;
        }
        splits.insert(
            name.to_string(),
            Split {
                n: idx.len(),
                modalities: mod_data
                    .iter()
                    .map(|(k, a)| (k.clone(), a.select(Axis(0), &idx)))
                    .collect(),
                targets: tgt_data
                    .iter()
                    .map(|(k, t)| (k.clone(), t.select(&idx)))
                    .collect(),
            },
        );
    }
    let files: Vec<String> = spec
        .modalities
        .iter()
        .map(|s| format!("{}={}", s.name, s.path.display()))
        .chain(
            spec.targets
                .iter()
                .map(|s| format!("{}={}", s.name, s.path.display())),
        )
        .collect();
    let manifest = Manifest {
        format: FORMAT.into(),
        name: spec.name.clone(),
        modalities,
        targets,
        splits: splits.iter().map(|(k, s)| (k.clone(), s.n)).collect(),
        provenance: Provenance {
            generator: "unioma-import-arrays".into(),
            version: "1".into(),
            seed: spec.seed,
            parameters: serde_json::json!({"files": files, "group": spec.group.as_ref().map(|p| p.display().to_string()), "split": [tr, va, te]}),
        },
    };
    Ok((manifest, splits))
}
