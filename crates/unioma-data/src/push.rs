//! The built-in planar pushing generator: a disc-shaped pusher (the end effector) moves in
//! smooth segments that approach a free disc-shaped object and push it across a table.
//! Quasi-static contact (the object is projected out of the pusher; it then slides with
//! Coulomb friction), a wrist force/torque sensor read at 8 sub-steps per 20 Hz step,
//! a 32×32 grayscale top-view image, and proprioception of the end effector only.
//!
//! The modalities see different things, so their intra-modal structure differs: force is
//! (noise) zero off contact and grows with the pushing effort; the image sees object and
//! pusher; proprioception sees only the end effector.

use std::collections::BTreeMap;

use ndarray::{Array1, ArrayD, IxDyn};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result};
use crate::manifest::{
    Manifest, ModalityKind, ModalitySpec, Provenance, TargetKind, TargetSpec, FORMAT,
};
use crate::store::{Split, TargetData};

/// Generator name in provenance.
pub const GENERATOR: &str = "unioma-push-builtin";
const VERSION: &str = "1";
/// Image side.
pub const IMAGE: usize = 32;
/// Force readings per sample.
pub const FORCE_WINDOW: usize = 32;
const SUBSTEPS: usize = 8;
const DT: f64 = 0.05;
const PUSHER_R: f64 = 0.02;
const TABLE: f64 = 0.5;
const GRAVITY: f64 = 9.81;

/// Parameters of the generator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PushConfig {
    /// Samples to generate (rounded up to whole trajectories).
    pub samples: usize,
    /// Steps per trajectory (each gives one sample after the force window fills).
    pub steps: usize,
    /// Seed.
    pub seed: u64,
    /// Fractions of trajectories for train and val (test gets the rest).
    pub split: (f64, f64),
}

impl Default for PushConfig {
    fn default() -> Self {
        PushConfig {
            samples: 2000,
            steps: 40,
            seed: 0,
            split: (0.7, 0.15),
        }
    }
}

/// Bytes of one sample in memory: image, force window, proprio, object_next (f32), two labels.
const SAMPLE_BYTES: usize = 4 * (IMAGE * IMAGE + FORCE_WINDOW * 6 + 4 + 2) + 2 * 8;

/// One sample before splitting.
struct Sample {
    image: Vec<f32>,
    force: Vec<f32>,
    proprio: [f32; 4],
    object_next: [f32; 2],
    contact_next: i64,
    trajectory: i64,
}

/// The manifest of a dataset made by [`generate`] with `config` and split sizes `sizes`.
fn manifest(config: &PushConfig, sizes: BTreeMap<String, usize>) -> Manifest {
    Manifest {
        format: FORMAT.into(),
        name: "push-builtin".into(),
        modalities: vec![
            ModalitySpec {
                name: "image".into(),
                kind: ModalityKind::Image,
                shape: vec![1, IMAGE, IMAGE],
                missing: false,
            },
            ModalitySpec {
                name: "force".into(),
                kind: ModalityKind::Series,
                shape: vec![FORCE_WINDOW, 6],
                missing: false,
            },
            ModalitySpec {
                name: "proprio".into(),
                kind: ModalityKind::Vector,
                shape: vec![4],
                missing: false,
            },
        ],
        targets: vec![
            TargetSpec {
                name: "object_next".into(),
                kind: TargetKind::Regression,
                shape: vec![2],
                classes: None,
            },
            TargetSpec {
                name: "contact_next".into(),
                kind: TargetKind::Class,
                shape: vec![],
                classes: Some(2),
            },
            TargetSpec {
                name: "trajectory".into(),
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
/// trajectory).
pub fn generate(config: &PushConfig) -> Result<(Manifest, BTreeMap<String, Split>)> {
    if config.steps < 8 {
        return Err(DataError::InvalidOption {
            name: "steps",
            reason: format!("need at least 8 steps per trajectory, got {}", config.steps),
        });
    }
    let (tr, va) = config.split;
    if !(tr > 0.0 && va >= 0.0 && tr + va < 1.0) {
        return Err(DataError::InvalidOption {
            name: "split",
            reason: format!("train {tr} and val {va} must be > 0, >= 0 and leave room for test"),
        });
    }
    // The first sample is the step whose readings complete the force window.
    let warm = FORCE_WINDOW / SUBSTEPS - 1;
    let per_traj = config.steps - warm - 1;
    // Three trajectories at least (one per split): fewer samples are refused, not silently
    // raised to that minimum.
    let min = 3 * per_traj;
    if config.samples < min {
        return Err(DataError::InvalidOption {
            name: "samples",
            reason: format!(
                "{} samples cannot fill three splits: the generator needs at least {min} (3 trajectories of {per_traj})",
                config.samples
            ),
        });
    }
    let trajectories = config.samples.div_ceil(per_traj);
    // Every sample is held twice (generated, then split) before it is written.
    unioma_io::budget::check(
        format!("push-builtin with {} samples", config.samples),
        (trajectories as u128 * per_traj as u128).saturating_mul(2 * SAMPLE_BYTES as u128),
    )?;
    let mut samples = Vec::with_capacity(trajectories * per_traj);
    for k in 0..trajectories {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        rng.set_stream(k as u64);
        simulate(k as i64, config.steps, warm, &mut rng, &mut samples);
    }
    // Split by trajectory.
    let which = split_groups(trajectories, (tr, va), config.seed ^ 0x5_9117);
    let mut splits = BTreeMap::new();
    for name in ["train", "val", "test"] {
        let rows: Vec<&Sample> = samples
            .iter()
            .filter(|s| which[s.trajectory as usize] == name)
            .collect();
        if rows.is_empty() && name == "val" {
            continue;
        }
        splits.insert(name.to_string(), assemble(&rows));
    }
    let sizes = splits
        .iter()
        .map(|(k, s): (&String, &Split)| (k.clone(), s.n))
        .collect();
    Ok((manifest(config, sizes), splits))
}

fn assemble(rows: &[&Sample]) -> Split {
    let n = rows.len();
    let cat = |f: &dyn Fn(&Sample) -> &[f32], shape: &[usize]| {
        let data: Vec<f32> = rows.iter().flat_map(|s| f(s).iter().copied()).collect();
        let mut full = vec![n];
        full.extend(shape);
        ArrayD::from_shape_vec(IxDyn(&full), data).expect("sizes match")
    };
    let mut modalities = BTreeMap::new();
    modalities.insert("image".into(), cat(&|s| &s.image, &[1, IMAGE, IMAGE]));
    modalities.insert("force".into(), cat(&|s| &s.force, &[FORCE_WINDOW, 6]));
    modalities.insert("proprio".into(), cat(&|s| &s.proprio, &[4]));
    let mut targets = BTreeMap::new();
    targets.insert(
        "object_next".into(),
        TargetData::Values(cat(&|s| &s.object_next, &[2])),
    );
    targets.insert(
        "contact_next".into(),
        TargetData::Labels(Array1::from_iter(rows.iter().map(|s| s.contact_next))),
    );
    targets.insert(
        "trajectory".into(),
        TargetData::Labels(Array1::from_iter(rows.iter().map(|s| s.trajectory))),
    );
    Split {
        n,
        modalities,
        targets,
    }
}

fn unit(theta: f64) -> [f64; 2] {
    [theta.cos(), theta.sin()]
}

/// One trajectory; appends its samples.
fn simulate(id: i64, steps: usize, warm: usize, rng: &mut ChaCha8Rng, out: &mut Vec<Sample>) {
    let r_obj: f64 = rng.random_range(0.05..0.08);
    let mass: f64 = rng.random_range(0.3..0.8);
    let mu: f64 = rng.random_range(0.2..0.4);
    let mut obj = [rng.random_range(-0.2..0.2), rng.random_range(-0.2..0.2)];
    let mut obj_v = [0.0f64; 2];
    let start = rng.random_range(0.0..std::f64::consts::TAU);
    let d0 = rng.random_range(0.2..0.3);
    let mut p = [obj[0] + d0 * start.cos(), obj[1] + d0 * start.sin()];
    let mut v = [0.0f64; 2];
    // Segments: approach a point behind the object, then push through it.
    let mut theta = rng.random_range(0.0..std::f64::consts::TAU);
    let mut pushing = false;
    let mut segment_left = 0usize;
    let mut forces: Vec<[f64; 6]> = Vec::with_capacity(steps * SUBSTEPS);
    let mut contact_steps: Vec<bool> = Vec::with_capacity(steps);
    // Object position, pusher position and velocity at the end of each step.
    let mut records: Vec<([f64; 2], [f64; 2], [f64; 2])> = Vec::with_capacity(steps);
    for _ in 0..steps {
        if segment_left == 0 {
            // Push roughly away from the table centre, so objects stay on the table.
            let away = obj[1].atan2(obj[0]) + std::f64::consts::PI;
            theta = if rng.random::<f64>() < 0.5 {
                away
            } else {
                rng.random_range(0.0..std::f64::consts::TAU)
            } + rng.random_range(-0.6..0.6);
            pushing = false;
            segment_left = rng.random_range(8..16);
        }
        segment_left -= 1;
        let u = unit(theta);
        let approach = [
            obj[0] - u[0] * (r_obj + PUSHER_R + 0.03),
            obj[1] - u[1] * (r_obj + PUSHER_R + 0.03),
        ];
        let target = if pushing {
            [obj[0] + u[0] * 0.2, obj[1] + u[1] * 0.2]
        } else {
            approach
        };
        let dist_a = ((p[0] - approach[0]).powi(2) + (p[1] - approach[1]).powi(2)).sqrt();
        if !pushing && dist_a < 0.03 {
            pushing = true;
        }
        let speed: f64 = if pushing { 0.25 } else { 0.6 };
        let mut cmd = [target[0] - p[0], target[1] - p[1]];
        let norm = (cmd[0] * cmd[0] + cmd[1] * cmd[1]).sqrt().max(1e-9);
        let s = speed.min(4.0 * norm) / norm;
        cmd = [
            cmd[0] * s + 0.02 * rng.random_range(-1.0..1.0),
            cmd[1] * s + 0.02 * rng.random_range(-1.0..1.0),
        ];
        let mut touched = false;
        for _ in 0..SUBSTEPS {
            let h = DT / SUBSTEPS as f64;
            // First-order velocity tracking: smooth motion.
            for a in 0..2 {
                v[a] += (cmd[a] - v[a]) * 0.35;
                p[a] = (p[a] + v[a] * h).clamp(-TABLE, TABLE);
            }
            let d = [obj[0] - p[0], obj[1] - p[1]];
            let dist = (d[0] * d[0] + d[1] * d[1]).sqrt().max(1e-9);
            let pen = r_obj + PUSHER_R - dist;
            let mut f = [0.0f64; 6];
            if pen > 0.0 {
                touched = true;
                let n = [d[0] / dist, d[1] / dist];
                let old_v = obj_v;
                // Quasi-static: the object leaves the pusher along the normal.
                for a in 0..2 {
                    obj[a] += n[a] * pen;
                }
                let vn = (v[0] * n[0] + v[1] * n[1]).max(0.0);
                obj_v = [n[0] * vn, n[1] * vn];
                // Pushing force: sliding friction plus the object's acceleration, along -n on
                // the wrist; torque about z from the tangential offset.
                let acc =
                    (((obj_v[0] - old_v[0]).powi(2) + (obj_v[1] - old_v[1]).powi(2)).sqrt()) / h;
                let mag = mu * mass * GRAVITY * (vn > 1e-4) as u8 as f64 + mass * acc.min(50.0);
                f[0] = -n[0] * mag;
                f[1] = -n[1] * mag;
                let tangential = v[0] * -n[1] + v[1] * n[0];
                f[5] = PUSHER_R
                    * mu
                    * mag
                    * tangential.signum()
                    * (tangential.abs() > 1e-4) as u8 as f64;
            } else {
                let sp = (obj_v[0] * obj_v[0] + obj_v[1] * obj_v[1]).sqrt();
                if sp > 0.0 {
                    let dec = (mu * GRAVITY * h).min(sp);
                    for a in 0..2 {
                        obj_v[a] *= (sp - dec) / sp;
                        obj[a] += obj_v[a] * h;
                    }
                }
            }
            for o in &mut obj {
                *o = o.clamp(-TABLE + r_obj, TABLE - r_obj);
            }
            for (k, fk) in f.iter_mut().enumerate() {
                // Sensor noise: 0.02 N on forces, 0.002 N·m on torques.
                *fk += if k < 3 { 0.02 } else { 0.002 } * (rng.random::<f64>() * 2.0 - 1.0);
            }
            forces.push(f);
        }
        contact_steps.push(touched);
        records.push((obj, p, v));
    }
    for t in warm..steps - 1 {
        let (o, pp, vv) = records[t];
        let image = render(o, r_obj, pp, rng);
        let force: Vec<f32> = forces[(t + 1) * SUBSTEPS - FORCE_WINDOW..(t + 1) * SUBSTEPS]
            .iter()
            .flat_map(|f| f.iter().map(|&x| x as f32))
            .collect();
        let next = records[t + 1].0;
        out.push(Sample {
            image,
            force,
            proprio: [pp[0] as f32, pp[1] as f32, vv[0] as f32, vv[1] as f32],
            object_next: [next[0] as f32, next[1] as f32],
            contact_next: contact_steps[t + 1] as i64,
            trajectory: id,
        });
    }
}

/// Top view: the object bright, the pusher dimmer, soft edges, a little pixel noise.
fn render(obj: [f64; 2], r_obj: f64, pusher: [f64; 2], rng: &mut ChaCha8Rng) -> Vec<f32> {
    let mut img = vec![0.0f32; IMAGE * IMAGE];
    let scale = IMAGE as f64 / (2.0 * TABLE);
    let px = 1.0 / scale;
    for y in 0..IMAGE {
        for x in 0..IMAGE {
            let wx = (x as f64 + 0.5) / scale - TABLE;
            let wy = (y as f64 + 0.5) / scale - TABLE;
            let disc = |c: [f64; 2], r: f64| {
                let d = ((wx - c[0]).powi(2) + (wy - c[1]).powi(2)).sqrt();
                ((r - d) / px + 0.5).clamp(0.0, 1.0)
            };
            let v = 0.1
                + 0.8 * disc(obj, r_obj)
                + 0.4 * disc(pusher, PUSHER_R)
                + 0.02 * (rng.random::<f64>() - 0.5);
            img[y * IMAGE + x] = v.clamp(0.0, 1.0) as f32;
        }
    }
    img
}

/// The split (`train`, `val` or `test`) of each of `groups` groups (trajectories, instances):
/// a seeded shuffle, then the fractions `(train, val)` of it rounded (at least one group each
/// in train and test, and in val when its fraction is positive); the rest is test. Needs at
/// least 3 groups.
pub(crate) fn split_groups(groups: usize, (tr, va): (f64, f64), seed: u64) -> Vec<&'static str> {
    let mut ids: Vec<usize> = (0..groups).collect();
    ids.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let n_tr = ((tr * groups as f64).round() as usize).clamp(1, groups - 2);
    let n_va = if va > 0.0 {
        ((va * groups as f64).round() as usize).clamp(1, groups - n_tr - 1)
    } else {
        0
    };
    let mut which = vec![""; groups];
    for (r, &id) in ids.iter().enumerate() {
        which[id] = if r < n_tr {
            "train"
        } else if r < n_tr + n_va {
            "val"
        } else {
            "test"
        };
    }
    which
}

/// The most modalities [`widen`] makes.
pub const MAX_WIDEN: usize = 1024;

/// Widens generated (or any) data to `m` modalities for the scalability study: noisy copies
/// of the native modalities, cycling through them (`image_2`, `force_2`, `proprio_2`,
/// `image_3`, ...; uniform noise of 5 % of each tensor's largest magnitude), so that every
/// extra modality costs what a real one of its kind costs. `m` at most the native count
/// leaves the data as it is only when equal; below it is an error.
///
/// ```
/// let (mut manifest, mut splits) = unioma_data::push::generate(&unioma_data::push::PushConfig {
///     samples: 108,
///     ..Default::default()
/// })
/// .unwrap();
/// unioma_data::push::widen(&mut manifest, &mut splits, 5, 0).unwrap();
/// let names: Vec<&str> = manifest.modalities.iter().map(|m| m.name.as_str()).collect();
/// assert_eq!(names, ["image", "force", "proprio", "image_2", "force_2"]);
/// ```
pub fn widen(
    manifest: &mut Manifest,
    splits: &mut BTreeMap<String, Split>,
    m: usize,
    seed: u64,
) -> Result<()> {
    let base = manifest.modalities.clone();
    if m > MAX_WIDEN {
        return Err(DataError::InvalidOption {
            name: "widen",
            reason: format!("{m} modalities: at most {MAX_WIDEN}"),
        });
    }
    if m < base.len() {
        return Err(DataError::InvalidOption {
            name: "widen",
            reason: format!(
                "must be 0 or at least {} (the native modalities); use data.modalities to drop some",
                base.len()
            ),
        });
    }
    // What the copies take, checked against the memory budget before any is made.
    let bytes_of = |name: &str| -> u128 {
        splits
            .values()
            .map(|s| s.modalities.get(name).map_or(0, |x| x.len() as u128 * 4))
            .sum()
    };
    let copies: u128 = (base.len()..m)
        .map(|k| bytes_of(&base[k % base.len()].name))
        .fold(0u128, u128::saturating_add);
    unioma_io::budget::check(format!("{m} modalities (widen)"), copies)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xB3AC);
    for k in base.len()..m {
        let src = &base[k % base.len()];
        let mut spec = src.clone();
        spec.name = format!("{}_{}", src.name, k / base.len() + 1);
        for split in splits.values_mut() {
            let x: &ArrayD<f32> = &split.modalities[&src.name];
            let scale = x.iter().map(|v| v.abs()).fold(0.0f32, f32::max).max(1e-6) * 0.05;
            let noisy = x.mapv(|v| v + scale * (rng.random::<f32>() - 0.5));
            split.modalities.insert(spec.name.clone(), noisy);
        }
        manifest.modalities.push(spec);
    }
    Ok(())
}
