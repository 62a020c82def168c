//! Corruption sweeps of the dataset reader: every single-bit flip and the complement of every
//! byte, and every truncation point, of a small split file and of its manifest. Each must give
//! a typed error or, where the byte is provably ignorable, a dataset identical to the original;
//! never a panic, never a changed dataset accepted. Counts are printed
//! (`cargo test --release -p unioma-data --test corruption -- --nocapture`).

use std::collections::BTreeMap;
use std::io::{Seek, SeekFrom, Write};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

use ndarray::{Array1, ArrayD, IxDyn};
use unioma_data::manifest::FORMAT;
use unioma_data::{
    write_dataset, Dataset, Manifest, ModalityKind, ModalitySpec, Provenance, Split, TargetData,
    TargetKind, TargetSpec,
};

/// Two modalities (vector, series), a class and a group target; splits of 2, 1 and 1 samples.
fn tiny() -> (Manifest, BTreeMap<String, Split>) {
    let manifest = Manifest {
        format: FORMAT.into(),
        name: "tiny".into(),
        modalities: vec![
            ModalitySpec {
                name: "v".into(),
                kind: ModalityKind::Vector,
                shape: vec![2],
                missing: false,
            },
            ModalitySpec {
                name: "s".into(),
                kind: ModalityKind::Series,
                shape: vec![2, 1],
                missing: true,
            },
        ],
        targets: vec![
            TargetSpec {
                name: "c".into(),
                kind: TargetKind::Class,
                shape: vec![],
                classes: Some(2),
            },
            TargetSpec {
                name: "g".into(),
                kind: TargetKind::Group,
                shape: vec![],
                classes: None,
            },
        ],
        splits: [("train", 2), ("val", 1), ("test", 1)]
            .into_iter()
            .map(|(k, n)| (k.to_string(), n))
            .collect(),
        provenance: Provenance {
            generator: "test".into(),
            version: "1".into(),
            seed: 7,
            parameters: serde_json::json!({"a": 0.5}),
        },
    };
    let mut splits = BTreeMap::new();
    for (name, n, g0) in [("train", 2usize, 0i64), ("val", 1, 2), ("test", 1, 3)] {
        let v = ArrayD::from_shape_vec(
            IxDyn(&[n, 2]),
            (0..2 * n).map(|k| k as f32 + 0.25).collect(),
        )
        .unwrap();
        let s = ArrayD::from_shape_vec(
            IxDyn(&[n, 2, 1]),
            (0..2 * n)
                .map(|k| if k == 1 { f32::NAN } else { -(k as f32) })
                .collect(),
        )
        .unwrap();
        let mut modalities = BTreeMap::new();
        modalities.insert("v".to_string(), v);
        modalities.insert("s".to_string(), s);
        let mut targets = BTreeMap::new();
        targets.insert(
            "c".to_string(),
            TargetData::Labels(Array1::from_iter((0..n as i64).map(|k| k % 2))),
        );
        targets.insert(
            "g".to_string(),
            TargetData::Labels(Array1::from_iter((0..n as i64).map(|k| g0 + k))),
        );
        splits.insert(
            name.to_string(),
            Split {
                n,
                modalities,
                targets,
            },
        );
    }
    (manifest, splits)
}

/// Everything the reader returns, with NaN made comparable (bit patterns).
fn snapshot(dir: &Path) -> Result<String, String> {
    let ds = Dataset::open(dir).map_err(|e| e.to_string())?;
    let mut out = format!("{:?}\n", ds.manifest);
    for name in ds.manifest.splits.keys() {
        let s = ds.load(name).map_err(|e| e.to_string())?;
        for (k, t) in &s.modalities {
            let bits: Vec<u32> = t.iter().map(|v| v.to_bits()).collect();
            out += &format!("{name}/{k} {:?} {bits:?}\n", t.shape());
        }
        for (k, t) in &s.targets {
            out += &format!("{name}/{k} {t:?}\n");
        }
    }
    Ok(out)
}

#[derive(Default, Debug)]
struct Counts {
    refused: usize,
    identical: usize,
    /// Accepted with other contents: only possible without checksums, in the data bytes.
    changed: usize,
}

/// Applies every corruption of `file` (flips and truncations) and classifies the outcome.
/// `changed_ok(offset)` says where an accepted change is tolerated (never, with checksums).
fn sweep(dir: &Path, file: &str, original: &str, changed_ok: &dyn Fn(usize) -> bool) -> Counts {
    let path = dir.join(file);
    let good = std::fs::read(&path).unwrap();
    let mut counts = Counts::default();
    let classify = |k: usize, counts: &mut Counts| {
        let r = catch_unwind(AssertUnwindSafe(|| snapshot(dir)))
            .unwrap_or_else(|_| panic!("{file}: the reader panicked on a corruption at byte {k}"));
        match r {
            Err(e) => {
                // A file of the dataset, or (a group in two splits) the splits at fault.
                assert!(
                    e.contains(".safetensors")
                        || e.contains("manifest.json")
                        || e.contains("'train'"),
                    "{file}: the error does not name the file: {e}"
                );
                counts.refused += 1;
            }
            Ok(s) if s == original => counts.identical += 1,
            Ok(_) => {
                assert!(
                    changed_ok(k),
                    "{file}: a corruption at byte {k} was accepted with other contents"
                );
                counts.changed += 1;
            }
        }
    };
    // Flips are written in place (one byte, then restored): rewriting the whole file for each
    // is slow on some file systems.
    let put = |k: usize, b: u8| {
        let mut f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        f.seek(SeekFrom::Start(k as u64)).unwrap();
        f.write_all(&[b]).unwrap();
    };
    for (k, &byte) in good.iter().enumerate() {
        for mask in [1u8, 2, 4, 8, 16, 32, 64, 128, 255] {
            put(k, byte ^ mask);
            classify(k, &mut counts);
        }
        put(k, byte);
    }
    for cut in 0..good.len() {
        std::fs::write(&path, &good[..cut]).unwrap();
        classify(cut, &mut counts);
    }
    std::fs::write(&path, &good).unwrap();
    counts
}

#[test]
fn every_flip_and_truncation_of_a_split_and_a_manifest_is_refused_or_identical() {
    let t = std::time::Instant::now();
    let (m, splits) = tiny();
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), &m, &splits).unwrap();
    let original = snapshot(dir.path()).unwrap();

    let split = sweep(dir.path(), "train.safetensors", &original, &|_| false);
    let manifest = sweep(dir.path(), "manifest.json", &original, &|_| false);
    assert_eq!(snapshot(dir.path()).unwrap(), original);
    let len = |f: &str| std::fs::metadata(dir.path().join(f)).unwrap().len() as usize;
    assert_eq!(
        split.refused + split.identical,
        len("train.safetensors") * 10
    );
    assert_eq!(
        manifest.refused + manifest.identical,
        len("manifest.json") * 10
    );
    // Every byte of a split file is covered by its checksum.
    assert_eq!(split.identical, 0);
    println!(
        "corruption sweep (checksummed): train.safetensors ({} bytes): {} corruptions, {} refused, {} identical; \
         manifest.json ({} bytes): {} corruptions, {} refused, {} identical (whitespace/equivalent JSON); {:.2} s",
        len("train.safetensors"),
        split.refused + split.identical,
        split.refused,
        split.identical,
        len("manifest.json"),
        manifest.refused + manifest.identical,
        manifest.refused,
        manifest.identical,
        t.elapsed().as_secs_f64()
    );
}

/// A dataset written by another tool (no `integrity` key): the structure checks alone must
/// still refuse every damage outside the tensor data without a panic; flips inside the data
/// bytes are accepted with changed values (counted) — which is what the checksums are for.
#[test]
fn without_checksums_the_reader_still_never_panics() {
    let (m, splits) = tiny();
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), &m, &splits).unwrap();
    std::fs::write(
        dir.path().join("manifest.json"),
        serde_json::to_vec_pretty(&m).unwrap(),
    )
    .unwrap();
    let original = snapshot(dir.path()).unwrap();
    let bytes = std::fs::read(dir.path().join("train.safetensors")).unwrap();
    let data_start = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let split = sweep(dir.path(), "train.safetensors", &original, &|k| {
        k >= data_start
    });
    let manifest = sweep(dir.path(), "manifest.json", &original, &|_| true);
    assert!(split.refused > 0 && split.changed > 0);
    println!(
        "corruption sweep (no checksums): train.safetensors: {} refused, {} identical, {} accepted changed (data bytes only); \
         manifest.json: {} refused, {} identical, {} accepted changed",
        split.refused, split.identical, split.changed, manifest.refused, manifest.identical, manifest.changed
    );
}

#[test]
fn hostile_names_in_a_manifest_are_refused() {
    let (m, splits) = tiny();
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), &m, &splits).unwrap();
    for (what, edit) in [
        (
            "modality",
            Box::new(|m: &mut Manifest| m.modalities[0].name = "../v".into())
                as Box<dyn Fn(&mut Manifest)>,
        ),
        (
            "target",
            Box::new(|m: &mut Manifest| m.targets[0].name = "/etc/c".into()),
        ),
        ("dataset", Box::new(|m: &mut Manifest| m.name = "..".into())),
        (
            "split",
            Box::new(|m: &mut Manifest| {
                let n = m.splits.remove("val").unwrap();
                m.splits.insert("../val".into(), n);
            }),
        ),
        (
            "modality",
            Box::new(|m: &mut Manifest| m.modalities[1].name = "a\0b".into()),
        ),
    ] {
        let mut bad = m.clone();
        edit(&mut bad);
        std::fs::write(
            dir.path().join("manifest.json"),
            serde_json::to_vec(&bad).unwrap(),
        )
        .unwrap();
        let e = Dataset::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains(&format!("invalid {what} name")), "{e}");
        let e = write_dataset(&dir.path().join("w"), &bad, &splits)
            .unwrap_err()
            .to_string();
        assert!(e.contains("invalid") || e.contains("split"), "{e}");
    }
}

/// A `.npy` of `header` (a dict literal) followed by `data` bytes.
fn npy(header: &str, data: &[u8]) -> Vec<u8> {
    let mut h = header.as_bytes().to_vec();
    while !(10 + h.len() + 1).is_multiple_of(64) {
        h.push(b' ');
    }
    h.push(b'\n');
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend_from_slice(&(h.len() as u16).to_le_bytes());
    b.extend_from_slice(&h);
    b.extend_from_slice(data);
    b
}

#[test]
fn the_importer_refuses_absurd_headers_and_hostile_names_fast() {
    use unioma_data::import::{import, ImportSpec, Source};
    let dir = tempfile::tempdir().unwrap();
    let huge = dir.path().join("huge.npy");
    std::fs::write(
        &huge,
        npy(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000, 1000000), }",
            &[],
        ),
    )
    .unwrap();
    let good = dir.path().join("good.npy");
    std::fs::write(
        &good,
        npy(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (6, 2), }",
            &[0u8; 96],
        ),
    )
    .unwrap();
    let spec = |name: &str, path: &Path| ImportSpec {
        name: "d".into(),
        modalities: vec![Source {
            name: name.into(),
            path: path.to_path_buf(),
            kind: None,
        }],
        targets: vec![],
        group: None,
        split: (0.5, 0.25, 0.25),
        seed: 0,
    };
    let t = std::time::Instant::now();
    let e = import(&spec("x", &huge)).unwrap_err().to_string();
    assert!(
        e.contains("huge.npy") && e.contains("holds only 0 bytes"),
        "{e}"
    );
    assert!(t.elapsed().as_secs_f64() < 1.0);
    import(&spec("x", &good)).unwrap();
    for bad in ["../x", "/abs", "a/b", "..", ".x", "", "a\\b", "a\nb"] {
        let e = import(&spec(bad, &good)).unwrap_err().to_string();
        assert!(e.contains("invalid modality name"), "{bad:?}: {e}");
    }
    let mut s = spec("x", &good);
    s.name = "../../escaped".into();
    assert!(import(&s)
        .unwrap_err()
        .to_string()
        .contains("invalid dataset name"));
    let mut s = spec("x", &good);
    s.modalities.push(s.modalities[0].clone());
    assert!(import(&s).unwrap_err().to_string().contains("twice"));
}

#[test]
fn the_builtin_generator_refuses_too_few_and_absurd_sample_counts() {
    use unioma_data::push::{generate, PushConfig};
    for n in [0, 3, 107] {
        let e = generate(&PushConfig {
            samples: n,
            ..Default::default()
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("at least 108"), "{n}: {e}");
    }
    let t = std::time::Instant::now();
    let e = generate(&PushConfig {
        samples: 100_000_000_000,
        ..Default::default()
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("memory budget"), "{e}");
    assert!(t.elapsed().as_secs_f64() < 1.0);
    assert_eq!(
        generate(&PushConfig {
            samples: 108,
            ..Default::default()
        })
        .unwrap()
        .0
        .splits
        .values()
        .sum::<usize>(),
        108
    );
}
