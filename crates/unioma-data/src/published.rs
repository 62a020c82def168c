//! Readers of the published layouts (`docs/dataset.md`), converted into the project's format:
//! the Vision&Touch (MultiBench robotics) folder of 50-step HDF5 chunks, and the MuJoCo push
//! HDF5 trajectories of Lee et al. 2020. Splits follow trajectories.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use ndarray::{s, Array1, ArrayD, Axis, IxDyn};

use crate::error::{DataError, Result};
use crate::import::split_by_groups;
use crate::manifest::{
    Manifest, ModalityKind, ModalitySpec, Provenance, TargetKind, TargetSpec, FORMAT,
};
use crate::store::{Split, TargetData};

fn corrupt(path: &Path, reason: impl Into<String>) -> DataError {
    DataError::Corrupt {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// The dataset `key` of `group` (a file is its root group) as f32; with `bytes_as_unit`, a
/// uint8 dataset is scaled to [0, 1] (images). Errors name the file and the group path.
fn read_in(
    group: &hdf5::Group,
    path: &Path,
    key: &str,
    bytes_as_unit: bool,
) -> Result<ArrayD<f32>> {
    let at = match group.name().as_str() {
        "/" => format!("`{key}`"),
        g => format!("`{g}/{key}`"),
    };
    let ds = group
        .dataset(key)
        .map_err(|e| corrupt(path, format!("no dataset {at}: {e}")))?;
    if bytes_as_unit {
        if let Ok(a) = ds.read_dyn::<u8>() {
            return Ok(a.mapv(|v| v as f32 / 255.0));
        }
    }
    ds.read_dyn::<f32>()
        .map_err(|e| corrupt(path, format!("dataset {at}: {e}")))
}

fn read(file: &hdf5::File, path: &Path, key: &str) -> Result<ArrayD<f32>> {
    read_in(file, path, key, false)
}

fn read_u8_or_f32(file: &hdf5::File, path: &Path, key: &str) -> Result<ArrayD<f32>> {
    read_in(file, path, key, true)
}

fn expect_shape(
    a: &ArrayD<f32>,
    path: &Path,
    key: &str,
    tail: &[usize],
    rows: Option<usize>,
) -> Result<()> {
    let ok = a.ndim() == tail.len() + 1
        && &a.shape()[1..] == tail
        && rows.is_none_or(|r| a.shape()[0] == r);
    if !ok {
        return Err(DataError::Field {
            path: path.to_path_buf(),
            field: key.to_string(),
            reason: format!(
                "shape {:?}, expected ({}, {})",
                a.shape(),
                rows.map_or("T".into(), |r| r.to_string()),
                tail.iter()
                    .map(|d| d.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        });
    }
    if a.iter().any(|v| !v.is_finite()) {
        return Err(DataError::Field {
            path: path.to_path_buf(),
            field: key.to_string(),
            reason: "non-finite values".into(),
        });
    }
    Ok(())
}

/// Average pooling of `(N, H, W, C)` to `(N, C, H / f, W / f)`.
fn to_chw_pooled(a: &ArrayD<f32>, f: usize) -> ArrayD<f32> {
    let (n, h, w, c) = (a.shape()[0], a.shape()[1], a.shape()[2], a.shape()[3]);
    let (ho, wo) = (h / f, w / f);
    let mut out = ArrayD::zeros(IxDyn(&[n, c, ho, wo]));
    let scale = 1.0 / (f * f) as f32;
    for i in 0..n {
        for k in 0..c {
            for y in 0..ho {
                for x in 0..wo {
                    let mut acc = 0.0;
                    for dy in 0..f {
                        for dx in 0..f {
                            acc += a[[i, y * f + dy, x * f + dx, k]];
                        }
                    }
                    out[[i, k, y, x]] = acc * scale;
                }
            }
        }
    }
    out
}

fn hdf5_files(dir: &Path) -> Result<Vec<PathBuf>> {
    if dir.is_file() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let entries = std::fs::read_dir(dir).map_err(|source| DataError::Io {
        path: dir.to_path_buf(),
        action: "read",
        source,
    })?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "h5" || x == "hdf5"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(corrupt(dir, "no .h5 files in this folder"));
    }
    Ok(files)
}

/// `..._<k>_1000.h5` → (trajectory prefix, k).
fn chunk_key(path: &Path) -> Option<(String, u64)> {
    let stem = path.file_stem()?.to_str()?;
    let rest = stem.strip_suffix("_1000")?;
    let (prefix, k) = rest.rsplit_once('_')?;
    Some((prefix.to_string(), k.parse().ok()?))
}

/// Per-key sample arrays and per-key labels of a whole layout.
type Joined = (BTreeMap<String, ArrayD<f32>>, BTreeMap<String, Array1<i64>>);

/// What a layout produces besides the arrays.
struct Layout<'a> {
    name: &'a str,
    generator: &'a str,
    modalities: Vec<ModalitySpec>,
    regression: &'a [(&'a str, usize)],
    classes: &'a [(&'a str, usize)],
    parameters: serde_json::Value,
}

struct Columns {
    data: BTreeMap<String, Vec<ArrayD<f32>>>,
    labels: BTreeMap<String, Vec<i64>>,
}

impl Columns {
    fn new() -> Self {
        Columns {
            data: BTreeMap::new(),
            labels: BTreeMap::new(),
        }
    }

    fn push(&mut self, key: &str, a: ArrayD<f32>) {
        self.data.entry(key.to_string()).or_default().push(a);
    }

    fn label(&mut self, key: &str, v: &[i64]) {
        self.labels
            .entry(key.to_string())
            .or_default()
            .extend_from_slice(v);
    }

    /// Joins the trajectories; files that disagree on a per-step shape are an error.
    fn finish(self, source: &Path) -> Result<Joined> {
        let mut data = BTreeMap::new();
        for (k, parts) in self.data {
            let views: Vec<_> = parts.iter().map(|p| p.view()).collect();
            let joined = ndarray::concatenate(Axis(0), &views).map_err(|_| {
                let shapes: BTreeSet<Vec<usize>> =
                    parts.iter().map(|p| p.shape()[1..].to_vec()).collect();
                corrupt(
                    source,
                    format!("`{k}` has different per-step shapes across files: {shapes:?}"),
                )
            })?;
            data.insert(k, joined);
        }
        let labels = self
            .labels
            .into_iter()
            .map(|(k, v)| (k, Array1::from(v)))
            .collect();
        Ok((data, labels))
    }
}

fn assemble(
    layout: Layout<'_>,
    (data, labels): Joined,
    seed: u64,
) -> Result<(Manifest, BTreeMap<String, Split>)> {
    let Layout {
        name,
        generator,
        modalities,
        regression,
        classes,
        parameters,
    } = layout;
    let mut mod_data = BTreeMap::new();
    for m in &modalities {
        mod_data.insert(m.name.clone(), data[&m.name].clone());
    }
    let mut tgt_data = BTreeMap::new();
    let mut targets = Vec::new();
    for &(t, d) in regression {
        tgt_data.insert(t.to_string(), TargetData::Values(data[t].clone()));
        targets.push(TargetSpec {
            name: t.into(),
            kind: TargetKind::Regression,
            shape: vec![d],
            classes: None,
        });
    }
    for &(t, c) in classes {
        tgt_data.insert(t.to_string(), TargetData::Labels(labels[t].clone()));
        targets.push(TargetSpec {
            name: t.into(),
            kind: TargetKind::Class,
            shape: vec![],
            classes: Some(c),
        });
    }
    let groups = labels["trajectory"].clone();
    tgt_data.insert("trajectory".into(), TargetData::Labels(groups.clone()));
    targets.push(TargetSpec {
        name: "trajectory".into(),
        kind: TargetKind::Group,
        shape: vec![],
        classes: None,
    });
    let splits = split_by_groups(&groups, (0.7, 0.15, 0.15), seed, &mod_data, &tgt_data)?;
    let manifest = Manifest {
        format: FORMAT.into(),
        name: name.into(),
        modalities,
        targets,
        splits: splits.iter().map(|(k, s)| (k.clone(), s.n)).collect(),
        provenance: Provenance {
            generator: generator.into(),
            version: "1".into(),
            seed,
            parameters,
        },
    };
    Ok((manifest, splits))
}

/// Reads a Vision&Touch folder: chunks grouped into trajectories by the prefix before
/// `_<k>_1000.h5` and ordered by `k`. Sample at step t (MultiBench's definition): image[t],
/// depth[t] clipped to (1e-7, 2), proprio[t][:8], force = tanh of the last 32 rows of
/// ee_forces_continuous[t], action[t+1], contact[t] and optical_flow[t] (the 4th to 7th
/// modalities of the scalability study); targets contact_next = any(contact[t+1]),
/// ee_yaw_next = proprio[t+1][:4], trajectory. Images, depth and flow are average-pooled by
/// `pool`.
pub fn read_vision_touch(
    dir: &Path,
    pool: usize,
    seed: u64,
) -> Result<(Manifest, BTreeMap<String, Split>)> {
    if pool == 0 {
        return Err(DataError::InvalidOption {
            name: "pool",
            reason: "must be at least 1".into(),
        });
    }
    let mut trajectories: BTreeMap<String, Vec<(u64, PathBuf)>> = BTreeMap::new();
    for f in hdf5_files(dir)? {
        let (prefix, k) =
            chunk_key(&f).ok_or_else(|| corrupt(&f, "file name does not end in _<k>_1000.h5"))?;
        trajectories.entry(prefix).or_default().push((k, f));
    }
    let mut cols = Columns::new();
    let mut size = None;
    for (traj, (_, chunks)) in trajectories.iter_mut().enumerate() {
        chunks.sort();
        let mut steps: BTreeMap<&str, Vec<ArrayD<f32>>> = BTreeMap::new();
        for (_, path) in chunks.iter() {
            let file = hdf5::File::open(path)
                .map_err(|e| corrupt(path, format!("not a readable HDF5 file: {e}")))?;
            let image = read_u8_or_f32(&file, path, "image")?;
            let t = image.shape()[0];
            let hw = (
                image.shape().get(1).copied().unwrap_or(0),
                image.shape().get(2).copied().unwrap_or(0),
            );
            if hw.0 < pool || hw.1 < pool {
                return Err(corrupt(path, format!("image of shape {:?}", image.shape())));
            }
            if *size.get_or_insert(hw) != hw {
                return Err(corrupt(
                    path,
                    format!("image size {hw:?} differs from the other chunks' {size:?}"),
                ));
            }
            expect_shape(&image, path, "image", &[hw.0, hw.1, 3], Some(t))?;
            let depth = read(&file, path, "depth_data")?;
            expect_shape(&depth, path, "depth_data", &[hw.0, hw.1, 1], Some(t))?;
            let flow = read(&file, path, "optical_flow")?;
            expect_shape(&flow, path, "optical_flow", &[hw.0, hw.1, 2], Some(t))?;
            let forces = read(&file, path, "ee_forces_continuous")?;
            if forces.ndim() != 3
                || forces.shape()[0] != t
                || forces.shape()[1] < 32
                || forces.shape()[2] != 6
            {
                return Err(DataError::Field {
                    path: path.clone(),
                    field: "ee_forces_continuous".into(),
                    reason: format!("shape {:?}, expected ({t}, >= 32, 6)", forces.shape()),
                });
            }
            let proprio = read(&file, path, "proprio")?;
            if proprio.ndim() != 2 || proprio.shape()[0] != t || proprio.shape()[1] < 8 {
                return Err(DataError::Field {
                    path: path.clone(),
                    field: "proprio".into(),
                    reason: format!("shape {:?}, expected ({t}, >= 8)", proprio.shape()),
                });
            }
            let action = read(&file, path, "action")?;
            expect_shape(&action, path, "action", &[4], Some(t))?;
            let contact = read(&file, path, "contact")?;
            if contact.ndim() != 2 || contact.shape()[0] != t {
                return Err(DataError::Field {
                    path: path.clone(),
                    field: "contact".into(),
                    reason: format!("shape {:?}, expected ({t}, K)", contact.shape()),
                });
            }
            let rows = forces.shape()[1];
            steps
                .entry("image")
                .or_default()
                .push(to_chw_pooled(&image, pool));
            steps
                .entry("depth")
                .or_default()
                .push(to_chw_pooled(&depth.mapv(|d| d.clamp(1e-7, 2.0)), pool));
            steps
                .entry("flow")
                .or_default()
                .push(to_chw_pooled(&flow, pool));
            steps.entry("force").or_default().push(
                forces
                    .slice(s![.., rows - 32.., ..])
                    .mapv(f32::tanh)
                    .into_dyn(),
            );
            steps
                .entry("proprio")
                .or_default()
                .push(proprio.slice(s![.., ..8]).to_owned().into_dyn());
            steps.entry("action").or_default().push(action);
            steps.entry("contact").or_default().push(contact);
        }
        let whole: BTreeMap<&str, ArrayD<f32>> = steps
            .into_iter()
            .map(|(k, parts)| {
                let views: Vec<_> = parts.iter().map(|p| p.view()).collect();
                let a = ndarray::concatenate(Axis(0), &views).map_err(|_| {
                    corrupt(
                        &chunks[0].1,
                        format!("chunks of one trajectory disagree on `{k}` shapes"),
                    )
                })?;
                Ok((k, a))
            })
            .collect::<Result<_>>()?;
        let t = whole["image"].shape()[0];
        if t < 2 {
            continue;
        }
        for key in ["image", "depth", "flow", "force", "proprio", "contact"] {
            cols.push(
                key,
                whole[key].slice_axis(Axis(0), (..t - 1).into()).to_owned(),
            );
        }
        cols.push(
            "action",
            whole["action"].slice_axis(Axis(0), (1..).into()).to_owned(),
        );
        let p = whole["proprio"]
            .view()
            .into_dimensionality::<ndarray::Ix2>()
            .expect("rank 2");
        cols.push("ee_yaw_next", p.slice(s![1.., ..4]).to_owned().into_dyn());
        let c = whole["contact"]
            .view()
            .into_dimensionality::<ndarray::Ix2>()
            .expect("rank 2");
        let contact_next: Vec<i64> = (1..t)
            .map(|i| i64::from(c.row(i).iter().any(|&v| v > 0.5)))
            .collect();
        cols.label("contact_next", &contact_next);
        cols.label("trajectory", &vec![traj as i64; t - 1]);
    }
    let joined = cols.finish(dir)?;
    let (data, labels) = &joined;
    if !labels.contains_key("trajectory") {
        return Err(corrupt(dir, "no trajectory with at least two steps"));
    }
    let shape = |k: &str| data[k].shape()[1..].to_vec();
    let modalities = vec![
        ModalitySpec {
            name: "image".into(),
            kind: ModalityKind::Image,
            shape: shape("image"),
            missing: false,
        },
        ModalitySpec {
            name: "force".into(),
            kind: ModalityKind::Series,
            shape: shape("force"),
            missing: false,
        },
        ModalitySpec {
            name: "proprio".into(),
            kind: ModalityKind::Vector,
            shape: shape("proprio"),
            missing: false,
        },
        ModalitySpec {
            name: "depth".into(),
            kind: ModalityKind::Image,
            shape: shape("depth"),
            missing: false,
        },
        ModalitySpec {
            name: "action".into(),
            kind: ModalityKind::Vector,
            shape: shape("action"),
            missing: false,
        },
        ModalitySpec {
            name: "contact".into(),
            kind: ModalityKind::Vector,
            shape: shape("contact"),
            missing: false,
        },
        ModalitySpec {
            name: "flow".into(),
            kind: ModalityKind::Image,
            shape: shape("flow"),
            missing: false,
        },
    ];
    let params = serde_json::json!({"source": dir.display().to_string(), "trajectories": trajectories.len(), "pool": pool});
    let layout = Layout {
        name: "vision-touch",
        generator: "unioma-import-vision-touch",
        modalities,
        regression: &[("ee_yaw_next", 4)],
        classes: &[("contact_next", 2)],
        parameters: params,
    };
    assemble(layout, joined, seed)
}

/// Reads MuJoCo push trajectories (Lee et al. 2020): each HDF5 file holds one trajectory at
/// its root, or one group per trajectory, with `Cylinder0_pos` (T, >= 2), `eef_pos` (T, 3),
/// `force` (T, 6), `contact` (T,) and `image` (T, 32, 32) grayscale (uint8 or float).
/// Sample at t: image[t], force = the 32 readings up to t (front-padded with the first),
/// proprio = eef_pos[t]; targets object_next = Cylinder0_pos[t+1][:2], contact_next =
/// contact[t+1], trajectory.
pub fn read_push(path: &Path, seed: u64) -> Result<(Manifest, BTreeMap<String, Split>)> {
    let mut cols = Columns::new();
    let mut traj = 0i64;
    for f in hdf5_files(path)? {
        let file = hdf5::File::open(&f)
            .map_err(|e| corrupt(&f, format!("not a readable HDF5 file: {e}")))?;
        let groups: Vec<hdf5::Group> = if file.link_exists("image") {
            vec![file.as_group().map_err(|e| corrupt(&f, e.to_string()))?]
        } else {
            file.groups().map_err(|e| corrupt(&f, e.to_string()))?
        };
        if groups.is_empty() {
            return Err(corrupt(
                &f,
                "neither an `image` dataset nor trajectory groups",
            ));
        }
        for g in groups {
            let rd = |key: &str| read_in(&g, &f, key, key == "image");
            let (obj, eef, force, contact, image) = (
                rd("Cylinder0_pos")?,
                rd("eef_pos")?,
                rd("force")?,
                rd("contact")?,
                rd("image")?,
            );
            let t = image.shape()[0];
            expect_shape(&image, &f, "image", &[32, 32], Some(t))?;
            expect_shape(&eef, &f, "eef_pos", &[3], Some(t))?;
            expect_shape(&force, &f, "force", &[6], Some(t))?;
            if obj.ndim() != 2 || obj.shape()[0] != t || obj.shape()[1] < 2 {
                return Err(DataError::Field {
                    path: f.clone(),
                    field: "Cylinder0_pos".into(),
                    reason: format!("shape {:?}, expected ({t}, >= 2)", obj.shape()),
                });
            }
            if contact.len() != t {
                return Err(DataError::Field {
                    path: f.clone(),
                    field: "contact".into(),
                    reason: format!("{} values for {t} steps", contact.len()),
                });
            }
            if t < 2 {
                continue;
            }
            let contact: Vec<f32> = contact.iter().copied().collect();
            let force2 = force
                .view()
                .into_dimensionality::<ndarray::Ix2>()
                .expect("rank 2");
            let mut windows = ArrayD::zeros(IxDyn(&[t - 1, 32, 6]));
            for i in 0..t - 1 {
                for r in 0..32 {
                    let src = (i + r + 1).saturating_sub(32);
                    for c in 0..6 {
                        windows[[i, r, c]] = force2[[src, c]];
                    }
                }
            }
            cols.push(
                "image",
                image
                    .slice_axis(Axis(0), (..t - 1).into())
                    .to_owned()
                    .insert_axis(Axis(1)),
            );
            cols.push("force", windows);
            cols.push(
                "proprio",
                eef.slice_axis(Axis(0), (..t - 1).into()).to_owned(),
            );
            let o = obj
                .view()
                .into_dimensionality::<ndarray::Ix2>()
                .expect("rank 2");
            cols.push("object_next", o.slice(s![1.., ..2]).to_owned().into_dyn());
            let next: Vec<i64> = contact[1..].iter().map(|&c| i64::from(c > 0.5)).collect();
            cols.label("contact_next", &next);
            cols.label("trajectory", &vec![traj; t - 1]);
            traj += 1;
        }
    }
    let joined = cols.finish(path)?;
    if traj == 0 {
        return Err(corrupt(path, "no trajectory with at least two steps"));
    }
    let modalities = vec![
        ModalitySpec {
            name: "image".into(),
            kind: ModalityKind::Image,
            shape: vec![1, 32, 32],
            missing: false,
        },
        ModalitySpec {
            name: "force".into(),
            kind: ModalityKind::Series,
            shape: vec![32, 6],
            missing: false,
        },
        ModalitySpec {
            name: "proprio".into(),
            kind: ModalityKind::Vector,
            shape: vec![3],
            missing: false,
        },
    ];
    let params = serde_json::json!({"source": path.display().to_string(), "trajectories": traj});
    let layout = Layout {
        name: "push",
        generator: "unioma-import-push",
        modalities,
        regression: &[("object_next", 2)],
        classes: &[("contact_next", 2)],
        parameters: params,
    };
    assemble(layout, joined, seed)
}
