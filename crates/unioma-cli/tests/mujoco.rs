//! The MuJoCo generators through `unioma data generate` (their Python venv is set up on first
//! use by generators/setup.sh; `.ci/run` installs it), the Vision&Touch reader on the vfd
//! generator's HDF5 output, and determinism by seed.

use std::path::{Path, PathBuf};

mod support;
use support::{ok, s, unioma};

/// `unioma data generate NAME --samples N --seed S --out DIR/OUT` (extra arguments after).
fn generate(
    dir: &Path,
    out: &str,
    name: &str,
    samples: &str,
    seed: &str,
    extra: &[&str],
) -> PathBuf {
    let path = dir.join(out);
    let mut args = vec![
        "data",
        "generate",
        name,
        "--samples",
        samples,
        "--seed",
        seed,
        "--out",
        s(&path),
    ];
    args.extend_from_slice(extra);
    ok(&unioma(&args));
    path
}

/// Two runs with one seed write byte-identical train splits, a third seed another; returns
/// the first output.
fn assert_seeded(dir: &Path, name: &str, samples: &str, seed: &str, other: &str) -> PathBuf {
    let a = generate(dir, &format!("{name}-a"), name, samples, seed, &[]);
    let b = generate(dir, &format!("{name}-b"), name, samples, seed, &[]);
    let c = generate(dir, &format!("{name}-c"), name, samples, other, &[]);
    let read = |d: &Path| std::fs::read(d.join("train.safetensors")).unwrap();
    assert_eq!(read(&a), read(&b), "{name}: same seed, same bytes");
    assert_ne!(read(&a), read(&c), "{name}: another seed, other bytes");
    a
}

#[test]
fn generators_are_seeded_and_validated() {
    let dir = tempfile::tempdir().unwrap();
    let a = assert_seeded(dir.path(), "push", "150", "3", "4");
    let inspect = ok(&unioma(&["data", "inspect", s(&a)]));
    assert!(
        inspect.contains("image") && inspect.contains("[32, 6]") && inspect.contains("object_next"),
        "{inspect}"
    );
    let vip = generate(dir.path(), "vip", "vip", "100", "0", &[]);
    let inspect = ok(&unioma(&["data", "inspect", s(&vip)]));
    assert!(
        inspect.contains("joints") && inspect.contains("imu") && inspect.contains("ee_pos"),
        "{inspect}"
    );
}

#[cfg(feature = "hdf5")]
#[test]
fn vfd_writes_seven_modalities_and_the_vision_touch_layout_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let (vt, back) = (dir.path().join("vt"), dir.path().join("back"));
    let vfd = generate(
        dir.path(),
        "vfd",
        "vfd",
        "300",
        "0",
        &["--vision-touch", s(&vt)],
    );
    let inspect = ok(&unioma(&["data", "inspect", s(&vfd)]));
    for m in [
        "image",
        "force",
        "proprio",
        "depth",
        "action",
        "contact",
        "flow",
        "ee_ori_next",
    ] {
        assert!(inspect.contains(m), "{m} missing: {inspect}");
    }
    let files = std::fs::read_dir(&vt).unwrap().count();
    assert_eq!(files, 3 * 2, "two 50-step chunks per trajectory");
    ok(&unioma(&[
        "data",
        "import",
        "vision-touch",
        s(&vt),
        "--pool",
        "2",
        "--out",
        s(&back),
    ]));
    let inspect = ok(&unioma(&["data", "inspect", s(&back)]));
    assert!(
        inspect.contains("[3, 64, 64]") && inspect.contains("ee_yaw_next"),
        "{inspect}"
    );
    // Preview strip of the generated set.
    let png = dir.path().join("vfd.png");
    ok(&unioma(&["data", "preview", s(&vfd), "--out", s(&png)]));
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
}

#[test]
fn vat_is_seeded_and_raw_retrieval_is_neither_trivial_nor_impossible() {
    let dir = tempfile::tempdir().unwrap();
    let a = assert_seeded(dir.path(), "vat", "40", "5", "6");
    let inspect = ok(&unioma(&["data", "inspect", s(&a)]));
    for want in [
        "vision     image   shape [3, 64, 64]",
        "audio      series  shape [32, 32]",
        "tactile    image   shape [1, 32, 32]",
        "object",
        "material",
    ] {
        assert!(inspect.contains(want), "{want} missing: {inspect}");
    }
    // 300 objects: CCA on raw features retrieves the same object far better than chance,
    // and far from perfectly.
    let big = generate(dir.path(), "big", "vat", "1200", "0", &[]);
    let json = ok(&unioma(&[
        "data",
        "baseline",
        s(&big),
        "--pairs",
        "vision:audio,vision:tactile",
        "--json",
    ]));
    let rows: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    for r in rows.as_array().unwrap() {
        let (map, chance) = (r["map"].as_f64().unwrap(), r["chance"].as_f64().unwrap());
        assert!(map > 1.5 * chance && map < 0.5, "{r}");
    }
    let png = dir.path().join("vat.png");
    ok(&unioma(&["data", "preview", s(&big), "--out", s(&png)]));
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    // A pair naming a modality the set does not have is refused by name.
    let bad = unioma(&["data", "baseline", s(&big), "--pairs", "vision:sound"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("sound"));
}
