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
use unioma_io::NameKind;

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

/// An array read from `.npy` or CSV: floats, or integers kept exact (label files).
enum Loaded {
    Float(ArrayD<f64>),
    Int(ArrayD<i64>),
}

impl Loaded {
    fn shape(&self) -> &[usize] {
        match self {
            Loaded::Float(a) => a.shape(),
            Loaded::Int(a) => a.shape(),
        }
    }

    fn floats(self) -> ArrayD<f64> {
        match self {
            Loaded::Float(a) => a,
            Loaded::Int(a) => a.mapv(|v| v as f64),
        }
    }
}

fn read_npy(path: &Path) -> Result<Loaded> {
    use ndarray_npy::ReadNpyError;
    let open = || {
        std::fs::File::open(path)
            .map(std::io::BufReader::new)
            .map_err(|e| DataError::Io {
                path: path.to_path_buf(),
                action: "read",
                source: e,
            })
    };
    let bad = |e: ReadNpyError| DataError::Field {
        path: path.to_path_buf(),
        field: "(file)".into(),
        reason: format!("not a readable .npy array ({e})"),
    };
    // The header's shape against the file's length and the memory budget, before the reader
    // allocates what the header declares.
    unioma_io::npy::check_npy(path)?;
    // Try the element types in turn; only a descriptor mismatch moves on to the next one, so a
    // truncated or corrupt file reports its own error.
    match ArrayD::<f64>::read_npy(open()?) {
        Ok(a) => return Ok(Loaded::Float(a)),
        Err(ReadNpyError::WrongDescriptor(_)) => {}
        Err(e) => return Err(bad(e)),
    }
    match ArrayD::<f32>::read_npy(open()?) {
        Ok(a) => return Ok(Loaded::Float(a.mapv(f64::from))),
        Err(ReadNpyError::WrongDescriptor(_)) => {}
        Err(e) => return Err(bad(e)),
    }
    match ArrayD::<i64>::read_npy(open()?) {
        Ok(a) => return Ok(Loaded::Int(a)),
        Err(ReadNpyError::WrongDescriptor(_)) => {}
        Err(e) => return Err(bad(e)),
    }
    ArrayD::<i32>::read_npy(open()?)
        .map(|a| Loaded::Int(a.mapv(i64::from)))
        .map_err(|e| DataError::Field {
            path: path.to_path_buf(),
            field: "(file)".into(),
            reason: format!("not a float64/float32/int64/int32 .npy array ({e})"),
        })
}

fn read_csv(path: &Path) -> Result<Loaded> {
    let bad = |reason: String| DataError::Field {
        path: path.to_path_buf(),
        field: "(file)".into(),
        reason,
    };
    // At most one number per two bytes of text, 8 bytes each in memory (x2 for the copy).
    let len = std::fs::metadata(path)
        .map_err(|e| DataError::Io {
            path: path.to_path_buf(),
            action: "read",
            source: e,
        })?
        .len();
    unioma_io::budget::check(format!("{} (CSV values)", path.display()), 8 * len as u128)?;
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(false)
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| bad(e.to_string()))?;
    let mut rows: Vec<Vec<f64>> = Vec::new();
    for (r, rec) in rdr.records().enumerate() {
        let rec = rec.map_err(|e| bad(e.to_string()))?;
        let cells: Vec<&str> = rec.iter().collect();
        // The first line is a header only when none of its cells is a number.
        if r == 0
            && cells
                .iter()
                .all(|c| !c.is_empty() && c.parse::<f64>().is_err())
        {
            continue;
        }
        let mut row = Vec::with_capacity(cells.len());
        for (k, c) in cells.iter().enumerate() {
            if c.is_empty() {
                row.push(f64::NAN);
            } else {
                row.push(
                    c.parse::<f64>()
                        .map_err(|e| bad(format!("row {}, column {}: '{c}': {e}", r + 1, k + 1)))?,
                );
            }
        }
        rows.push(row);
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
        .map(Loaded::Float)
        .map_err(|e| bad(e.to_string()))
}

fn read_array(path: &Path) -> Result<Loaded> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("npy") => read_npy(path),
        Some("csv") => read_csv(path),
        _ => Err(DataError::Field {
            path: path.to_path_buf(),
            field: "(file)".into(),
            reason: "expected a .npy or .csv file".into(),
        }),
    }
}

/// Integer labels, one per sample: integer arrays as they are; floats only when integral and
/// exactly representable (|v| <= 2^53).
fn read_labels(path: &Path, name: &str) -> Result<Array1<i64>> {
    let loaded = read_array(path)?;
    let field = |reason: String| DataError::Field {
        path: path.to_path_buf(),
        field: name.to_string(),
        reason,
    };
    let shape = loaded.shape().to_vec();
    if shape.is_empty() || shape.len() > 2 || (shape.len() == 2 && shape[1] != 1) {
        return Err(field(format!(
            "labels must be one per sample, got shape {shape:?}"
        )));
    }
    match loaded {
        Loaded::Int(a) => Ok(Array1::from_iter(a.iter().copied())),
        Loaded::Float(a) => a
            .iter()
            .map(|&v| {
                if v.is_finite() && v.fract() == 0.0 && v.abs() <= 9_007_199_254_740_992.0 {
                    Ok(v as i64)
                } else {
                    Err(field(format!(
                        "label {v} is not an exactly representable integer"
                    )))
                }
            })
            .collect(),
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
    // Names become tensor names and file names downstream: the one rule, before reading
    // anything; a name may be used once across modalities and targets.
    unioma_io::validate_name(NameKind::Dataset, &spec.name)?;
    for m in &spec.modalities {
        unioma_io::validate_name(NameKind::Modality, &m.name)?;
    }
    for t in &spec.targets {
        unioma_io::validate_name(NameKind::Target, &t.name)?;
    }
    let mut seen = std::collections::BTreeSet::new();
    for n in spec
        .modalities
        .iter()
        .map(|m| &m.name)
        .chain(spec.targets.iter().map(|t| &t.name))
    {
        if !seen.insert(n.as_str()) {
            return Err(DataError::InvalidOption {
                name: "modality/target",
                reason: format!("the name '{n}' is given twice"),
            });
        }
    }
    let mut n: Option<(usize, PathBuf)> = None;
    let mut modalities = Vec::new();
    let mut mod_data = BTreeMap::new();
    for src in &spec.modalities {
        let mut a = read_array(&src.path)?.floats();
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
        // (N, H, W) images get a channel axis, (N,) vectors a feature axis; insert_axis works
        // for any memory order (Fortran-order files included).
        if (kind == ModalityKind::Image && a.ndim() == 3)
            || (kind == ModalityKind::Vector && a.ndim() == 1)
        {
            a = a.insert_axis(Axis(1));
        }
        if a.ndim() != want {
            return Err(field(format!(
                "a {kind:?} modality needs a rank-{want} array, got shape {:?}",
                a.shape()
            )));
        }
        if a.shape()[1..].contains(&0) {
            return Err(field(format!(
                "a {kind:?} modality needs a non-empty value per sample, got shape {:?}",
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
    for src in &spec.targets {
        let field = |reason: String| DataError::Field {
            path: src.path.clone(),
            field: src.name.clone(),
            reason,
        };
        let (t, shape, classes) = match src.kind {
            TargetKind::Regression => {
                let a = read_array(&src.path)?.floats();
                if a.ndim() == 0 {
                    return Err(field(
                        "a regression target needs one row per sample, got a scalar".into(),
                    ));
                }
                let a = if a.ndim() == 1 {
                    a.insert_axis(Axis(1))
                } else {
                    a
                };
                check_rows(&mut n, a.shape()[0], &src.path)?;
                if a.iter().any(|v| !v.is_finite()) {
                    return Err(field("non-finite regression target".into()));
                }
                let shape = a.shape()[1..].to_vec();
                (TargetData::Values(a.mapv(|v| v as f32)), shape, None)
            }
            TargetKind::Class | TargetKind::Group => {
                let l = read_labels(&src.path, &src.name)?;
                check_rows(&mut n, l.len(), &src.path)?;
                let classes = if src.kind == TargetKind::Class {
                    if l.iter().any(|&v| v < 0) {
                        return Err(field("class labels must be >= 0".into()));
                    }
                    let c = l.iter().max().map_or(0, |&m| m as usize + 1);
                    if c < 2 {
                        return Err(field(
                            "only one class present; a class target needs at least two".into(),
                        ));
                    }
                    Some(c)
                } else {
                    None
                };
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
    // Split by --group; without it by the one group target given; every sample its own group
    // when there is none. Several group targets need --group to choose (a leak across splits
    // is then still refused on write).
    let group_targets: Vec<&Source<TargetKind>> = spec
        .targets
        .iter()
        .filter(|t| t.kind == TargetKind::Group)
        .collect();
    let groups: Array1<i64> = match (&spec.group, group_targets.as_slice()) {
        (Some(path), _) => {
            let l = read_labels(path, "group")?;
            check_rows(&mut n, l.len(), path)?;
            l
        }
        (None, [one]) => match &tgt_data[&one.name] {
            TargetData::Labels(l) => l.clone(),
            TargetData::Values(_) => unreachable!("group targets are read as labels"),
        },
        (None, []) => Array1::from_iter(0..total as i64),
        (None, _) => {
            return Err(DataError::InvalidOption {
                name: "group",
                reason: format!(
                    "{} group targets given; pass --group to say which one the splits follow",
                    group_targets.len()
                ),
            })
        }
    };
    if total < 3 {
        return Err(DataError::InvalidOption {
            name: "samples",
            reason: format!("{total} samples cannot fill three splits"),
        });
    }
    if (spec.group.is_some() || group_targets.is_empty()) && !tgt_data.contains_key("group") {
        targets.push(TargetSpec {
            name: "group".into(),
            kind: TargetKind::Group,
            shape: vec![],
            classes: None,
        });
        tgt_data.insert("group".into(), TargetData::Labels(groups.clone()));
    }
    let splits = split_by_groups(&groups, spec.split, spec.seed, &mod_data, &tgt_data)?;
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

/// Splits samples by their `groups` (shuffled with `seed`, fractions `split` of the groups for
/// train, val, test), so that no group is in two splits; an empty val split is left out.
pub(crate) fn split_by_groups(
    groups: &Array1<i64>,
    split: (f64, f64, f64),
    seed: u64,
    mod_data: &BTreeMap<String, ndarray::ArrayD<f32>>,
    tgt_data: &BTreeMap<String, TargetData>,
) -> Result<BTreeMap<String, Split>> {
    let (tr, va, _) = split;
    let total = groups.len();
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
    distinct.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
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
    Ok(splits)
}
