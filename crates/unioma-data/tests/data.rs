//! The dataset format (round trips, refusals), batches, and the built-in pushing generator.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{DMatrix, DVector};
use ndarray::{ArrayD, Axis};
use unioma_data::push::{generate, PushConfig};
use unioma_data::*;

fn small(seed: u64) -> (Manifest, BTreeMap<String, Split>) {
    generate(&PushConfig {
        samples: 600,
        seed,
        ..Default::default()
    })
    .unwrap()
}

fn labels(s: &Split, name: &str) -> Vec<i64> {
    match &s.targets[name] {
        TargetData::Labels(l) => l.to_vec(),
        TargetData::Values(_) => panic!("{name} is not a label target"),
    }
}

fn values(s: &Split, name: &str) -> ArrayD<f32> {
    match &s.targets[name] {
        TargetData::Values(v) => v.clone(),
        TargetData::Labels(_) => panic!("{name} is not a value target"),
    }
}

#[test]
fn round_trip_every_kind() {
    let dir = tempfile::tempdir().unwrap();
    let (m, splits) = small(1);
    write_dataset(dir.path(), &m, &splits).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!(ds.manifest, m);
    for (name, s) in &splits {
        assert_eq!(&ds.load(name).unwrap(), s, "{name}");
    }
    let kinds: Vec<ModalityKind> = m.modalities.iter().map(|x| x.kind).collect();
    assert_eq!(
        kinds,
        vec![
            ModalityKind::Image,
            ModalityKind::Series,
            ModalityKind::Vector
        ]
    );
    assert!(matches!(
        ds.load("holdout"),
        Err(DataError::Unknown { what: "split", .. })
    ));
}

fn expect_refusal(dir: &Path, needle: &str) {
    let e = Dataset::open(dir).unwrap_err().to_string();
    assert!(e.contains(needle), "'{e}' lacks '{needle}'");
}

#[test]
fn refuses_bad_datasets_naming_file_and_field() {
    let (m, splits) = small(2);
    // Truncated split file.
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), &m, &splits).unwrap();
    let val = dir.path().join("val.safetensors");
    let bytes = std::fs::read(&val).unwrap();
    std::fs::write(&val, &bytes[..bytes.len() / 2]).unwrap();
    expect_refusal(dir.path(), "val.safetensors");
    // A manifest that disagrees with the tensors.
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), &m, &splits).unwrap();
    let mut wrong = m.clone();
    wrong.modalities[2].shape = vec![5];
    std::fs::write(
        dir.path().join("manifest.json"),
        serde_json::to_vec(&wrong).unwrap(),
    )
    .unwrap();
    expect_refusal(dir.path(), "proprio");
    let mut wrong = m.clone();
    *wrong.splits.get_mut("test").unwrap() += 1;
    std::fs::write(
        dir.path().join("manifest.json"),
        serde_json::to_vec(&wrong).unwrap(),
    )
    .unwrap();
    expect_refusal(dir.path(), "test.safetensors");
    // An unknown modality kind and an unknown key.
    let text = serde_json::to_string(&m).unwrap();
    std::fs::write(
        dir.path().join("manifest.json"),
        text.replace("\"vector\"", "\"hologram\""),
    )
    .unwrap();
    expect_refusal(dir.path(), "hologram");
    std::fs::write(
        dir.path().join("manifest.json"),
        text.replacen("\"name\":", "\"nmae\":1,\"name\":", 1),
    )
    .unwrap();
    expect_refusal(dir.path(), "nmae");
    // A per-sample shape of the wrong rank for its kind.
    let mut wrong = m.clone();
    wrong.modalities[0].shape = vec![32, 32];
    std::fs::write(
        dir.path().join("manifest.json"),
        serde_json::to_vec(&wrong).unwrap(),
    )
    .unwrap();
    expect_refusal(dir.path(), "rank 3");
    // A group in two splits: refused on write and on open.
    let mut leaky = splits.clone();
    let test_group = labels(&leaky["test"], "trajectory")[0];
    if let TargetData::Labels(l) = leaky
        .get_mut("train")
        .unwrap()
        .targets
        .get_mut("trajectory")
        .unwrap()
    {
        l[0] = test_group;
    }
    let dir = tempfile::tempdir().unwrap();
    assert!(matches!(
        write_dataset(dir.path(), &m, &leaky),
        Err(DataError::GroupLeak { .. })
    ));
    // NaN where the manifest allows none.
    let mut nan = splits.clone();
    nan.get_mut("train")
        .unwrap()
        .modalities
        .get_mut("force")
        .unwrap()[[3, 1, 2]] = f32::NAN;
    let e = write_dataset(dir.path(), &m, &nan).unwrap_err().to_string();
    assert!(
        e.contains("force") && e.contains("train.safetensors"),
        "{e}"
    );
    let mut allowed = m.clone();
    allowed.modalities[1].missing = true;
    write_dataset(dir.path(), &allowed, &nan).unwrap();
    assert!(Dataset::open(dir.path()).is_ok());
    // Missing file.
    std::fs::remove_file(dir.path().join("val.safetensors")).unwrap();
    expect_refusal(dir.path(), "val.safetensors");
}

#[test]
fn batches_pair_rows_and_downsample_one_modality() {
    let (_, splits) = small(3);
    let train = &splits["train"];
    let bs = batches(train, 64, 7, Some("force")).unwrap();
    assert_eq!(bs.iter().map(|b| b.indices.len()).sum::<usize>(), train.n);
    let again = batches(train, 64, 7, Some("force")).unwrap();
    assert_eq!(bs, again);
    let b = &bs[0];
    assert_eq!(b.modalities["image"].shape()[0], 64);
    assert_eq!(b.modalities["force"].shape()[0], 32);
    assert_eq!(b.rows["force"], (0..64).step_by(2).collect::<Vec<_>>());
    // Row r of a modality is sample indices[rows[r]] of the split.
    let src = b.indices[b.rows["force"][5]];
    assert_eq!(
        b.modalities["force"].index_axis(Axis(0), 5),
        train.modalities["force"].index_axis(Axis(0), src)
    );
    assert!(batches(train, 0, 0, None).is_err());
    assert!(matches!(
        batches(train, 8, 0, Some("audio")),
        Err(DataError::Unknown { .. })
    ));
}

#[test]
fn generator_is_seeded_and_physically_sane() {
    let (m1, s1) = small(5);
    let (m2, s2) = small(5);
    assert_eq!(m1, m2);
    assert_eq!(s1, s2);
    let (_, s3) = small(6);
    assert_ne!(s1["train"], s3["train"]);
    let mut contact = vec![];
    let mut force_on = vec![];
    let mut force_off = vec![];
    for s in s1.values() {
        let c = labels(s, "contact_next");
        let f = &s.modalities["force"];
        for i in 0..s.n {
            // Planar force magnitude of the newest reading.
            let fx = f[[i, 31, 0]] as f64;
            let fy = f[[i, 31, 1]] as f64;
            let mag = (fx * fx + fy * fy).sqrt();
            if c[i] == 1 {
                force_on.push(mag);
            } else {
                force_off.push(mag);
            }
            contact.push(c[i] as f64);
        }
    }
    let frac = contact.iter().sum::<f64>() / contact.len() as f64;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    eprintln!(
        "contact fraction {frac:.3}, |F| on {:.3} N, off {:.3} N",
        mean(&force_on),
        mean(&force_off)
    );
    assert!((0.15..0.75).contains(&frac), "contact fraction {frac}");
    assert!(
        mean(&force_off) < 0.1,
        "force off contact {}",
        mean(&force_off)
    );
    assert!(
        mean(&force_on) > 0.3 && mean(&force_on) < 20.0,
        "force on contact {}",
        mean(&force_on)
    );
    // Objects move, and stay on the table.
    let train = &s1["train"];
    let next = values(train, "object_next");
    let traj = labels(train, "trajectory");
    let mut moved = vec![];
    let mut i = 0;
    while i < train.n {
        let j = (i..train.n)
            .take_while(|&k| traj[k] == traj[i])
            .last()
            .unwrap();
        let d =
            ((next[[j, 0]] - next[[i, 0]]).powi(2) + (next[[j, 1]] - next[[i, 1]]).powi(2)).sqrt();
        moved.push(d as f64);
        i = j + 1;
    }
    moved.sort_by(f64::total_cmp);
    let median = moved[moved.len() / 2];
    eprintln!("median object displacement per trajectory {median:.3} m");
    assert!(
        (0.03..0.6).contains(&median),
        "median displacement {median}"
    );
    assert!(next.iter().all(|v| v.abs() <= 0.5));
}

/// Ridge on raw inputs (4×4-pooled pixels, force, proprio) predicts the next object position
/// far better than the training mean.
#[test]
fn next_object_position_is_predictable() {
    let (_, s) = generate(&PushConfig {
        samples: 2500,
        seed: 9,
        ..Default::default()
    })
    .unwrap();
    let features = |sp: &Split| -> DMatrix<f64> {
        let img = &sp.modalities["image"];
        let f = &sp.modalities["force"];
        let p = &sp.modalities["proprio"];
        let d = 64 + 32 * 6 + 4 + 1;
        DMatrix::from_fn(sp.n, d, |i, k| {
            if k < 64 {
                let (by, bx) = (k / 8, k % 8);
                let mut acc = 0.0;
                for y in 0..4 {
                    for x in 0..4 {
                        acc += img[[i, 0, by * 4 + y, bx * 4 + x]] as f64;
                    }
                }
                acc / 16.0
            } else if k < 64 + 192 {
                let r = k - 64;
                f[[i, r / 6, r % 6]] as f64
            } else if k < d - 1 {
                p[[i, k - 256]] as f64
            } else {
                1.0
            }
        })
    };
    let (xtr, xte) = (features(&s["train"]), features(&s["test"]));
    let (ytr, yte) = (
        values(&s["train"], "object_next"),
        values(&s["test"], "object_next"),
    );
    let a = xtr.transpose() * &xtr + DMatrix::identity(xtr.ncols(), xtr.ncols()) * 1e-2;
    let chol = a.cholesky().unwrap();
    let mut ratio = 0.0;
    for out in 0..2 {
        let y = DVector::from_fn(s["train"].n, |i, _| ytr[[i, out]] as f64);
        let w = chol.solve(&(xtr.transpose() * y));
        let pred = &xte * w;
        let mean =
            (0..s["train"].n).map(|i| ytr[[i, out]] as f64).sum::<f64>() / s["train"].n as f64;
        let (mut mse, mut base) = (0.0, 0.0);
        for i in 0..s["test"].n {
            let t = yte[[i, out]] as f64;
            mse += (pred[i] - t).powi(2);
            base += (mean - t).powi(2);
        }
        ratio += mse / base / 2.0;
    }
    eprintln!("ridge test MSE / mean-predictor MSE = {ratio:.4}");
    assert!(ratio < 0.3, "ridge probe ratio {ratio}");
}

mod import_cases {
    use super::*;
    use ndarray::{Array1, Array2, Array3, ShapeBuilder};
    use unioma_data::import::{import, ImportSpec, Source};

    fn spec(
        modalities: Vec<Source<Option<ModalityKind>>>,
        targets: Vec<Source<TargetKind>>,
    ) -> ImportSpec {
        ImportSpec {
            name: "t".into(),
            modalities,
            targets,
            group: None,
            split: (0.6, 0.2, 0.2),
            seed: 1,
        }
    }

    fn src<K>(name: &str, path: &Path, kind: K) -> Source<K> {
        Source {
            name: name.into(),
            path: path.to_path_buf(),
            kind,
        }
    }

    #[test]
    fn fortran_order_images_integer_groups_and_group_targets() {
        let dir = tempfile::tempdir().unwrap();
        let n = 30;
        // A Fortran-order (N, H, W) array, as numpy writes after a transpose.
        let mut img = Array3::<f64>::zeros((n, 4, 5).f());
        img.indexed_iter_mut()
            .for_each(|((i, y, x), v)| *v = (i * 20 + y * 5 + x) as f64);
        ndarray_npy::write_npy(dir.path().join("img.npy"), &img).unwrap();
        // Group ids beyond 2^53 stay distinct.
        let big: Array1<i64> = Array1::from_iter((0..n as i64).map(|i| (1i64 << 53) + i / 3));
        ndarray_npy::write_npy(dir.path().join("traj.npy"), &big).unwrap();
        let s = spec(
            vec![src(
                "img",
                &dir.path().join("img.npy"),
                Some(ModalityKind::Image),
            )],
            vec![src("traj", &dir.path().join("traj.npy"), TargetKind::Group)],
        );
        let (m, splits) = import(&s).unwrap();
        assert_eq!(m.modalities[0].shape, vec![1, 4, 5]);
        // Every imported image keeps its element order: pixel (y, x) = base + 5 y + x.
        let image = &splits["train"].modalities["img"];
        for i in 0..image.shape()[0] {
            let base = image[[i, 0, 0, 0]];
            for y in 0..4 {
                for x in 0..5 {
                    assert_eq!(image[[i, 0, y, x]], base + (y * 5 + x) as f32);
                }
            }
        }
        // Split by the single group target: no id in two splits (write_dataset checks).
        write_dataset(&dir.path().join("ds"), &m, &splits).unwrap();
        let mut all: Vec<i64> = splits
            .values()
            .flat_map(|s| match &s.targets["traj"] {
                TargetData::Labels(l) => l.to_vec(),
                _ => vec![],
            })
            .collect();
        all.sort_unstable();
        all.dedup();
        assert_eq!(all.len(), 10, "ids 2^53 + 0..10 must stay distinct");
        assert_eq!(image.shape()[1..], [1, 4, 5]);
    }

    #[test]
    fn importer_refusals_name_the_source_file() {
        let dir = tempfile::tempdir().unwrap();
        let d = |n: &str| dir.path().join(n);
        ndarray_npy::write_npy(d("x.npy"), &Array2::<f64>::from_elem((10, 2), 1.5)).unwrap();
        std::fs::write(d("typo.csv"), "1.0,2x\n3,4\n").unwrap();
        let e = import(&spec(vec![src("x", &d("typo.csv"), None)], vec![]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("typo.csv") && e.contains("row 1"), "{e}");
        std::fs::write(d("hdr.csv"), "a,b\n1,2\n3,4\n5,6\n").unwrap();
        let (m, _) = import(&spec(vec![src("x", &d("hdr.csv"), None)], vec![])).unwrap();
        assert_eq!(
            m.splits.values().sum::<usize>(),
            3,
            "a non-numeric first line is a header"
        );
        ndarray_npy::write_npy(d("one.npy"), &Array1::<i64>::zeros(10)).unwrap();
        let e = import(&spec(
            vec![src("x", &d("x.npy"), None)],
            vec![src("y", &d("one.npy"), TargetKind::Class)],
        ))
        .unwrap_err()
        .to_string();
        assert!(e.contains("one.npy") && e.contains("one class"), "{e}");
        ndarray_npy::write_npy(d("scalar.npy"), &ndarray::arr0(1.0f64)).unwrap();
        let e = import(&spec(
            vec![src("x", &d("x.npy"), None)],
            vec![src("y", &d("scalar.npy"), TargetKind::Regression)],
        ))
        .unwrap_err()
        .to_string();
        assert!(e.contains("scalar.npy"), "{e}");
        let bytes = std::fs::read(d("x.npy")).unwrap();
        std::fs::write(d("cut.npy"), &bytes[..bytes.len() - 16]).unwrap();
        let e = import(&spec(vec![src("x", &d("cut.npy"), None)], vec![]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("cut.npy") && !e.contains("descriptor"), "{e}");
    }
}

#[test]
fn manifest_rules_and_no_val_split() {
    let (m, splits) = small(4);
    let dir = tempfile::tempdir().unwrap();
    let mut wrong = m.clone();
    wrong.modalities[0].missing = true;
    let e = write_dataset(dir.path(), &wrong, &splits)
        .unwrap_err()
        .to_string();
    assert!(e.contains("only series may hold NaN"), "{e}");
    let (m0, s0) = generate(&PushConfig {
        samples: 600,
        seed: 4,
        split: (0.8, 0.0),
        ..Default::default()
    })
    .unwrap();
    assert!(!m0.splits.contains_key("val") && !s0.contains_key("val"));
    write_dataset(dir.path(), &m0, &s0).unwrap();
    assert!(Dataset::open(dir.path()).is_ok());
}
