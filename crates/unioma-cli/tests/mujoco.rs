//! The MuJoCo generators through `unioma data generate` (their Python venv is set up on first
//! use by generators/setup.sh; `.ci/run` installs it), the Vision&Touch reader on the vfd
//! generator's HDF5 output, and determinism by seed.

use std::path::Path;

mod support;
use support::{ok, s, unioma};

#[test]
fn generators_are_seeded_and_validated() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        dir.path().join("a"),
        dir.path().join("b"),
        dir.path().join("c"),
    );
    ok(&unioma(&[
        "data",
        "generate",
        "push",
        "--samples",
        "150",
        "--seed",
        "3",
        "--out",
        s(&a),
    ]));
    ok(&unioma(&[
        "data",
        "generate",
        "push",
        "--samples",
        "150",
        "--seed",
        "3",
        "--out",
        s(&b),
    ]));
    ok(&unioma(&[
        "data",
        "generate",
        "push",
        "--samples",
        "150",
        "--seed",
        "4",
        "--out",
        s(&c),
    ]));
    let read = |d: &Path| std::fs::read(d.join("train.safetensors")).unwrap();
    assert_eq!(read(&a), read(&b), "same seed, same bytes");
    assert_ne!(read(&a), read(&c));
    let inspect = ok(&unioma(&["data", "inspect", s(&a)]));
    assert!(
        inspect.contains("image") && inspect.contains("[32, 6]") && inspect.contains("object_next"),
        "{inspect}"
    );
    let vip = dir.path().join("vip");
    ok(&unioma(&[
        "data",
        "generate",
        "vip",
        "--samples",
        "100",
        "--out",
        s(&vip),
    ]));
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
    let (vfd, vt, back) = (
        dir.path().join("vfd"),
        dir.path().join("vt"),
        dir.path().join("back"),
    );
    ok(&unioma(&[
        "data",
        "generate",
        "vfd",
        "--samples",
        "300",
        "--out",
        s(&vfd),
        "--vision-touch",
        s(&vt),
    ]));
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
