//! Writing and reading datasets: one safetensors file per split, validated against the
//! manifest on open (shapes, dtypes, NaN policy, split disjointness by group).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use ndarray::{Array1, ArrayD, Axis, IxDyn};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result};
use crate::manifest::{Manifest, TargetKind, FORMAT};
use unioma_io::NameKind;

/// Values of one target over a split.
#[derive(Debug, Clone, PartialEq)]
pub enum TargetData {
    /// Regression values `(N, D...)`.
    Values(ArrayD<f32>),
    /// Class or group labels `(N,)`.
    Labels(Array1<i64>),
}

impl TargetData {
    fn len(&self) -> usize {
        match self {
            TargetData::Values(v) => v.shape()[0],
            TargetData::Labels(l) => l.len(),
        }
    }

    /// The rows `idx`, in that order.
    pub fn select(&self, idx: &[usize]) -> TargetData {
        match self {
            TargetData::Values(v) => TargetData::Values(v.select(Axis(0), idx)),
            TargetData::Labels(l) => TargetData::Labels(l.select(Axis(0), idx)),
        }
    }
}

/// One split in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Split {
    /// Samples.
    pub n: usize,
    /// Modality tensors `(N, shape...)`.
    pub modalities: BTreeMap<String, ArrayD<f32>>,
    /// Target tensors.
    pub targets: BTreeMap<String, TargetData>,
}

fn io<'a>(path: &'a Path, action: &'static str) -> impl FnOnce(std::io::Error) -> DataError + 'a {
    move |source| DataError::Io {
        path: path.to_path_buf(),
        action,
        source,
    }
}

/// Checks the manifest itself: per-sample ranks by kind (image (C, H, W), series (T, V),
/// vector (D,)), unique names, classes for class targets.
fn check_manifest(m: &Manifest, path: &Path) -> Result<()> {
    let bad = |reason: String| DataError::Manifest {
        path: path.to_path_buf(),
        reason,
    };
    if m.format != FORMAT {
        return Err(bad(format!("format '{}', expected '{FORMAT}'", m.format)));
    }
    // Names become path parts (split files, encoder and TCK files, experiment folders): one
    // rule for all of them, before anything else uses them.
    let name_err = |e: unioma_io::IoError| bad(e.to_string());
    unioma_io::validate_name(NameKind::Dataset, &m.name).map_err(name_err)?;
    for spec in &m.modalities {
        unioma_io::validate_name(NameKind::Modality, &spec.name).map_err(name_err)?;
    }
    for spec in &m.targets {
        unioma_io::validate_name(NameKind::Target, &spec.name).map_err(name_err)?;
    }
    for split in m.splits.keys() {
        unioma_io::validate_name(NameKind::Split, split).map_err(name_err)?;
    }
    let mut names = std::collections::HashSet::new();
    for spec in &m.modalities {
        let rank = match spec.kind {
            crate::manifest::ModalityKind::Image => 3,
            crate::manifest::ModalityKind::Series => 2,
            crate::manifest::ModalityKind::Vector => 1,
        };
        if spec.shape.len() != rank || spec.shape.contains(&0) {
            return Err(bad(format!(
                "modality '{}' ({:?}) needs a per-sample shape of rank {rank} with no zero, got {:?}",
                spec.name, spec.kind, spec.shape
            )));
        }
        if spec.missing && spec.kind != crate::manifest::ModalityKind::Series {
            return Err(bad(format!(
                "modality '{}' ({:?}) is marked missing: only series may hold NaN",
                spec.name, spec.kind
            )));
        }
        if !names.insert(spec.name.as_str()) {
            return Err(bad(format!("name '{}' is used twice", spec.name)));
        }
    }
    for spec in &m.targets {
        if !names.insert(spec.name.as_str()) {
            return Err(bad(format!("name '{}' is used twice", spec.name)));
        }
        if spec.kind == TargetKind::Class && spec.classes.is_none_or(|c| c < 2) {
            return Err(bad(format!(
                "class target '{}' needs 'classes' >= 2",
                spec.name
            )));
        }
    }
    Ok(())
}

/// Checks a split against the manifest; `path` names it in errors.
fn check_split(m: &Manifest, name: &str, split: &Split, path: &Path) -> Result<()> {
    let field = |f: &str, reason: String| DataError::Field {
        path: path.to_path_buf(),
        field: f.to_string(),
        reason,
    };
    let n = m
        .splits
        .get(name)
        .copied()
        .ok_or_else(|| DataError::Unknown {
            what: "split",
            name: name.to_string(),
            known: m.splits.keys().cloned().collect::<Vec<_>>().join(", "),
        })?;
    if split.n != n {
        return Err(field(
            "(split)",
            format!("holds {} samples, manifest says {n}", split.n),
        ));
    }
    for spec in &m.modalities {
        let t = split
            .modalities
            .get(&spec.name)
            .ok_or_else(|| field(&spec.name, "missing tensor".into()))?;
        let mut want = vec![n];
        want.extend(&spec.shape);
        if t.shape() != want.as_slice() {
            return Err(field(
                &spec.name,
                format!("shape {:?}, manifest says {want:?}", t.shape()),
            ));
        }
        if let Some(k) = t
            .iter()
            .position(|v| v.is_infinite() || (!spec.missing && v.is_nan()))
        {
            return Err(field(
                &spec.name,
                format!(
                    "value {} at flat index {k}, but the manifest allows {}",
                    t.as_slice().map_or(f32::NAN, |s| s[k]),
                    if spec.missing {
                        "NaN, not inf"
                    } else {
                        "no NaN or inf"
                    }
                ),
            ));
        }
    }
    for spec in &m.targets {
        let t = split
            .targets
            .get(&spec.name)
            .ok_or_else(|| field(&spec.name, "missing tensor".into()))?;
        if t.len() != n {
            return Err(field(
                &spec.name,
                format!("{} rows, manifest says {n}", t.len()),
            ));
        }
        match (spec.kind, t) {
            (TargetKind::Regression, TargetData::Values(v)) => {
                let mut want = vec![n];
                want.extend(&spec.shape);
                if v.shape() != want.as_slice() {
                    return Err(field(
                        &spec.name,
                        format!("shape {:?}, manifest says {want:?}", v.shape()),
                    ));
                }
                if v.iter().any(|x| !x.is_finite()) {
                    return Err(field(&spec.name, "non-finite regression target".into()));
                }
            }
            (TargetKind::Class, TargetData::Labels(l)) => {
                let classes = spec
                    .classes
                    .ok_or_else(|| field(&spec.name, "class target without 'classes'".into()))?;
                if let Some(bad) = l.iter().find(|&&c| c < 0 || c as usize >= classes) {
                    return Err(field(
                        &spec.name,
                        format!("label {bad} outside 0..{classes}"),
                    ));
                }
            }
            (TargetKind::Group, TargetData::Labels(_)) => {}
            (kind, _) => {
                return Err(field(
                    &spec.name,
                    format!("wrong dtype for a {kind:?} target"),
                ))
            }
        }
    }
    for name in split.modalities.keys().chain(split.targets.keys()) {
        if m.modality(name).is_none() && m.target(name).is_none() {
            return Err(field(name, "tensor the manifest does not list".into()));
        }
    }
    Ok(())
}

/// No group id may occur in two splits.
fn check_groups(m: &Manifest, splits: &[(String, BTreeMap<String, Array1<i64>>)]) -> Result<()> {
    for spec in m.targets.iter().filter(|t| t.kind == TargetKind::Group) {
        let mut seen: HashMap<i64, &str> = HashMap::new();
        for (split, groups) in splits {
            if let Some(labels) = groups.get(&spec.name) {
                for &g in labels.iter() {
                    if let Some(other) = seen.insert(g, split) {
                        if other != split {
                            return Err(DataError::GroupLeak {
                                target: spec.name.clone(),
                                group: g,
                                a: other.to_string(),
                                b: split.clone(),
                            });
                        }
                    }
                }
            }
        }
    }
    Ok(())
}

/// The checksums a manifest written by [`write_dataset`] carries under its `integrity` key:
/// CRC-32 of each split file's bytes, and of the manifest itself (its canonical compact JSON
/// without this key, followed by the split checksums). Manifests written by other tools may
/// lack the key; their files are then checked for structure only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Integrity {
    /// Always `crc32`.
    algorithm: String,
    /// Checksum of the manifest, 8 hex digits.
    manifest: String,
    /// Checksum of each split file, 8 hex digits.
    splits: BTreeMap<String, String>,
}

/// The only checksum algorithm written and read.
const ALGORITHM: &str = "crc32";

fn manifest_checksum(m: &Manifest, splits: &BTreeMap<String, String>) -> String {
    let mut h = crc32fast::Hasher::new();
    h.update(&serde_json::to_vec(m).expect("manifest serialises"));
    for (k, v) in splits {
        h.update(k.as_bytes());
        h.update(b"=");
        h.update(v.as_bytes());
        h.update(b"\n");
    }
    format!("{:08x}", h.finalize())
}

fn file_checksum(bytes: &[u8]) -> String {
    format!("{:08x}", crc32fast::hash(bytes))
}

/// The manifest file as written: the manifest's fields, then `integrity`.
#[derive(Serialize)]
struct Stored<'a> {
    #[serde(flatten)]
    manifest: &'a Manifest,
    integrity: &'a Integrity,
}

fn split_path(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.safetensors"))
}

/// Writes a dataset: every split is validated against the manifest (and groups across
/// splits) before anything is written; files are written atomically, the manifest last.
pub fn write_dataset(
    dir: &Path,
    manifest: &Manifest,
    splits: &BTreeMap<String, Split>,
) -> Result<()> {
    check_manifest(manifest, &dir.join("manifest.json"))?;
    for (name, split) in splits {
        check_split(manifest, name, split, &split_path(dir, name))?;
    }
    for name in manifest.splits.keys() {
        if !splits.contains_key(name) {
            return Err(DataError::Unknown {
                what: "split data for",
                name: name.clone(),
                known: splits.keys().cloned().collect::<Vec<_>>().join(", "),
            });
        }
    }
    let groups: Vec<(String, BTreeMap<String, Array1<i64>>)> = splits
        .iter()
        .map(|(name, s)| {
            let g = s
                .targets
                .iter()
                .filter_map(|(k, v)| match v {
                    TargetData::Labels(l) => Some((k.clone(), l.clone())),
                    TargetData::Values(_) => None,
                })
                .collect();
            (name.clone(), g)
        })
        .collect();
    check_groups(manifest, &groups)?;
    std::fs::create_dir_all(dir).map_err(io(dir, "create"))?;
    let mut checksums = BTreeMap::new();
    let mut files: Vec<(PathBuf, Vec<u8>)> = Vec::with_capacity(splits.len() + 1);
    for (name, split) in splits {
        let mut owned: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
        for (k, t) in &split.modalities {
            owned.push((
                k.clone(),
                Dtype::F32,
                t.shape().to_vec(),
                t.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ));
        }
        for (k, t) in &split.targets {
            match t {
                TargetData::Values(v) => owned.push((
                    k.clone(),
                    Dtype::F32,
                    v.shape().to_vec(),
                    v.iter().flat_map(|x| x.to_le_bytes()).collect(),
                )),
                TargetData::Labels(l) => owned.push((
                    k.clone(),
                    Dtype::I64,
                    vec![l.len()],
                    l.iter().flat_map(|x| x.to_le_bytes()).collect(),
                )),
            }
        }
        let views: Vec<(String, TensorView)> = owned
            .iter()
            .map(|(k, d, s, b)| {
                (
                    k.clone(),
                    TensorView::new(*d, s.clone(), b).expect("sizes match by construction"),
                )
            })
            .collect();
        let bytes = safetensors::serialize(views, None).map_err(|e| DataError::Field {
            path: split_path(dir, name),
            field: "(file)".into(),
            reason: e.to_string(),
        })?;
        checksums.insert(name.clone(), file_checksum(&bytes));
        files.push((split_path(dir, name), bytes));
    }
    let integrity = Integrity {
        algorithm: ALGORITHM.into(),
        manifest: manifest_checksum(manifest, &checksums),
        splits: checksums,
    };
    let json = serde_json::to_vec_pretty(&Stored {
        manifest,
        integrity: &integrity,
    })
    .expect("manifest serialises");
    // All or nothing: a failed write (a full disk) leaves the folder's old dataset whole.
    files.push((dir.join("manifest.json"), json));
    let group: Vec<(&Path, &[u8])> = files
        .iter()
        .map(|(p, b)| (p.as_path(), b.as_slice()))
        .collect();
    Ok(unioma_io::write_atomic_group(&group)?)
}

/// A dataset folder, validated on open; splits are read on demand.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The folder.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
    /// CRC-32 of each split file, when the manifest carries them.
    checksums: Option<BTreeMap<String, String>>,
    /// What identifies these contents: the manifest's checksum (which covers the split
    /// files'), or for a manifest without one a CRC-32 of the manifest and split files.
    fingerprint: String,
}

impl Dataset {
    /// Opens and validates every split (shapes, dtypes, NaN policy, group disjointness).
    pub fn open(dir: &Path) -> Result<Dataset> {
        let mpath = dir.join("manifest.json");
        let text = unioma_io::read_bounded_to_string(&mpath)?;
        let bad = |reason: String| DataError::Manifest {
            path: mpath.clone(),
            reason,
        };
        let mut value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        let integrity = value
            .as_object_mut()
            .and_then(|o| o.remove("integrity"))
            .map(serde_json::from_value::<Integrity>)
            .transpose()
            .map_err(|e| bad(format!("integrity: {e}")))?;
        let manifest: Manifest = serde_json::from_value(value).map_err(|e| bad(e.to_string()))?;
        check_manifest(&manifest, &mpath)?;
        if let Some(i) = &integrity {
            if i.algorithm != ALGORITHM {
                return Err(bad(format!(
                    "integrity algorithm '{}', expected '{ALGORITHM}'",
                    i.algorithm
                )));
            }
            let want = manifest_checksum(&manifest, &i.splits);
            if want != i.manifest {
                return Err(bad(format!(
                    "checksum mismatch (stored {}, computed {want}): the manifest is damaged or was edited",
                    i.manifest
                )));
            }
            if !i.splits.keys().eq(manifest.splits.keys()) {
                return Err(bad("integrity lists other splits than the manifest".into()));
            }
        }
        let fingerprint = match &integrity {
            Some(i) => i.manifest.clone(),
            None => {
                let mut h = crc32fast::Hasher::new();
                h.update(text.as_bytes());
                for name in manifest.splits.keys() {
                    h.update(&unioma_io::read_bounded(&split_path(dir, name))?);
                }
                format!("{:08x}", h.finalize())
            }
        };
        let ds = Dataset {
            dir: dir.to_path_buf(),
            manifest,
            checksums: integrity.map(|i| i.splits),
            fingerprint,
        };
        let mut groups = Vec::new();
        for name in ds.manifest.splits.keys() {
            let split = ds.load(name)?;
            let g = split
                .targets
                .into_iter()
                .filter_map(|(k, v)| match v {
                    TargetData::Labels(l) => Some((k, l)),
                    TargetData::Values(_) => None,
                })
                .collect();
            groups.push((name.clone(), g));
        }
        check_groups(&ds.manifest, &groups)?;
        Ok(ds)
    }

    /// The CRC-32 that identifies this dataset's contents (eight hex digits): a run records
    /// it and refuses to go on, or be evaluated, on data that changed since.
    pub fn fingerprint(&self) -> &str {
        &self.fingerprint
    }

    /// Reads and checks one split.
    pub fn load(&self, name: &str) -> Result<Split> {
        if !self.manifest.splits.contains_key(name) {
            return Err(DataError::Unknown {
                what: "split",
                name: name.to_string(),
                known: self
                    .manifest
                    .splits
                    .keys()
                    .cloned()
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        }
        let path = split_path(&self.dir, name);
        let bytes = unioma_io::read_bounded(&path)?;
        if let Some(want) = self.checksums.as_ref().and_then(|c| c.get(name)) {
            let got = file_checksum(&bytes);
            if &got != want {
                return Err(DataError::Checksum {
                    path: path.clone(),
                    reason: format!(
                        "checksum mismatch (manifest says {want}, file has {got}): the file is damaged or was replaced"
                    ),
                });
            }
        }
        let st = SafeTensors::deserialize(&bytes).map_err(|e| DataError::Corrupt {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        let n = self.manifest.splits[name];
        let field = |f: &str, reason: String| DataError::Field {
            path: path.clone(),
            field: f.to_string(),
            reason,
        };
        let mut split = Split {
            n,
            modalities: BTreeMap::new(),
            targets: BTreeMap::new(),
        };
        for (tname, view) in st.tensors() {
            let shape = view.shape().to_vec();
            let data = view.data();
            let floats = || -> Result<ArrayD<f32>> {
                let v: Vec<f32> = match view.dtype() {
                    Dtype::F32 => data
                        .chunks_exact(4)
                        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                        .collect(),
                    Dtype::F64 => data
                        .chunks_exact(8)
                        .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")) as f32)
                        .collect(),
                    d => return Err(field(&tname, format!("dtype {d:?}, expected F32 or F64"))),
                };
                ArrayD::from_shape_vec(IxDyn(&shape), v).map_err(|e| {
                    field(
                        &tname,
                        format!("shape {shape:?} does not fit its data ({e})"),
                    )
                })
            };
            if self.manifest.modality(&tname).is_some() {
                split.modalities.insert(tname.clone(), floats()?);
            } else if let Some(spec) = self.manifest.target(&tname) {
                let t = match spec.kind {
                    TargetKind::Regression => TargetData::Values(floats()?),
                    TargetKind::Class | TargetKind::Group => {
                        let v: Vec<i64> = match view.dtype() {
                            Dtype::I64 => data
                                .chunks_exact(8)
                                .map(|b| i64::from_le_bytes(b.try_into().expect("8 bytes")))
                                .collect(),
                            Dtype::I32 => data
                                .chunks_exact(4)
                                .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as i64)
                                .collect(),
                            d => {
                                return Err(field(
                                    &tname,
                                    format!("dtype {d:?}, expected I64 or I32 labels"),
                                ))
                            }
                        };
                        if shape.len() != 1 {
                            return Err(field(
                                &tname,
                                format!("labels must be 1-D, got shape {shape:?}"),
                            ));
                        }
                        TargetData::Labels(Array1::from_vec(v))
                    }
                };
                split.targets.insert(tname.clone(), t);
            } else {
                return Err(field(&tname, "tensor the manifest does not list".into()));
            }
        }
        check_split(&self.manifest, name, &split, &path)?;
        Ok(split)
    }
}
