//! End-to-end runs of the `unioma` binary on small files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

fn unioma(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_unioma"))
        .args(args)
        .output()
        .expect("run unioma")
}

fn json_of(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object on stdout")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn gw_json_matches_pot_and_writes_the_plan() {
    let dir = tempfile::tempdir().unwrap();
    let plan = dir.path().join("T.npy");
    let (c1, c2, p, q) = (
        data("u_C1.npy"),
        data("u_C2.npy"),
        data("u_p.npy"),
        data("u_q.npy"),
    );
    let out = unioma(&[
        "gw",
        "--c1",
        s(&c1),
        "--c2",
        s(&c2),
        "--p",
        s(&p),
        "--q",
        s(&q),
        "--plan-out",
        s(&plan),
        "--json",
    ]);
    let v = json_of(&out);
    // POT 0.9.7 reaches 0.0193888383350939 on this case.
    assert!(v["gw"].as_f64().unwrap() <= 0.0193888383350939 + 1e-9);
    assert_eq!(v["converged"], true);
    assert!(v["iterations"].as_u64().unwrap() >= 1);
    assert!(v["seconds"].as_f64().unwrap() >= 0.0);
    let t: ndarray::Array2<f64> = ndarray_npy::read_npy(&plan).unwrap();
    assert_eq!(t.dim(), (30, 45));
    assert!((t.sum() - 1.0).abs() < 1e-9);
}

#[test]
fn gw_solvers_losses_and_float32() {
    let (c1, c2) = (data("e16_C1.npy"), data("e16_C2.npy"));
    let exact = json_of(&unioma(&["gw", "--c1", s(&c1), "--c2", s(&c2), "--json"]))["gw"]
        .as_f64()
        .unwrap();
    assert!(exact <= 0.03876380783626612 + 1e-9);
    for solver in ["entropic", "proximal"] {
        let v = json_of(&unioma(&[
            "gw",
            "--c1",
            s(&c1),
            "--c2",
            s(&c2),
            "--solver",
            solver,
            "--epsilon",
            "0.05",
            "--max-iter",
            "100",
            "--json",
        ]));
        // GW is not convex: a smooth solver may land in a lower or higher basin than CG.
        let g = v["gw"].as_f64().unwrap();
        assert!(
            g.is_finite() && g >= -1e-12 && g < 10.0 * exact,
            "{solver}: {g}"
        );
    }
    let f32 = data("e16_C1_f32.npy");
    let v = json_of(&unioma(&["gw", "--c1", s(&f32), "--c2", s(&c2), "--json"]));
    assert!((v["gw"].as_f64().unwrap() - exact).abs() < 1e-6);
    let (k1, k2) = (data("kl_C1.npy"), data("kl_C2.npy"));
    let v = json_of(&unioma(&[
        "gw",
        "--c1",
        s(&k1),
        "--c2",
        s(&k2),
        "--loss",
        "kl",
        "--json",
    ]));
    assert!(v["gw"].as_f64().unwrap() <= 0.024169967139541924 + 1e-9);
    let human = unioma(&[
        "gw",
        "--c1",
        s(&c1),
        "--c2",
        s(&c2),
        "--symmetric",
        "yes",
        "--max-iter",
        "3",
    ]);
    assert!(human.status.success());
    assert!(String::from_utf8_lossy(&human.stdout).contains("GW = "));
}

#[test]
fn barycenter_writes_matrix_and_reports_objective() {
    let dir = tempfile::tempdir().unwrap();
    let out_path = dir.path().join("C.npy");
    let (a, b, c) = (data("e16_C1.npy"), data("e16_C2.npy"), data("u_C1.npy"));
    let v = json_of(&unioma(&[
        "barycenter",
        "--inputs",
        s(&a),
        s(&b),
        s(&c),
        "--weights",
        "0.5",
        "0.3",
        "0.2",
        "--size",
        "16",
        "--max-iter",
        "5",
        "--out",
        s(&out_path),
        "--json",
    ]));
    let obj = v["objective"].as_f64().unwrap();
    assert!(obj.is_finite() && obj >= 0.0);
    assert_eq!(v["values"].as_array().unwrap().len(), 3);
    let m: ndarray::Array2<f64> = ndarray_npy::read_npy(&out_path).unwrap();
    assert_eq!(m.dim(), (16, 16));
    // Warm mode with a marginal per input.
    let (pu, p16) = (data("u_p.npy"), dir.path().join("p16.npy"));
    ndarray_npy::write_npy(&p16, &ndarray::Array1::from_elem(16, 1.0 / 16.0)).unwrap();
    let v = json_of(&unioma(&[
        "barycenter",
        "--inputs",
        s(&a),
        s(&c),
        "--marginals",
        s(&p16),
        s(&pu),
        "--weights",
        "0.5",
        "0.5",
        "--size",
        "12",
        "--start",
        "warm",
        "--threads",
        "1",
        "--out",
        s(&out_path),
        "--json",
    ]));
    assert!(v["objective"].as_f64().unwrap().is_finite());
}

/// Errors name the file or option at fault, exit with status 2 and never panic.
#[test]
fn bad_input_is_reported_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let c = data("e16_C1.npy");
    let missing = dir.path().join("nope.npy");
    let check = |args: &[&str], needle: &str| {
        let out = unioma(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: '{err}' lacks '{needle}'");
        assert!(!err.contains("panicked"), "{err}");
    };
    check(&["gw", "--c1", s(&missing), "--c2", s(&c)], "nope.npy");
    let corrupt = dir.path().join("corrupt.npy");
    std::fs::write(&corrupt, b"\x93NUMPY garbage").unwrap();
    check(&["gw", "--c1", s(&corrupt), "--c2", s(&c)], "corrupt.npy");
    let truncated = dir.path().join("truncated.npy");
    let bytes = std::fs::read(&c).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() - 100]).unwrap();
    check(
        &["gw", "--c1", s(&c), "--c2", s(&truncated)],
        "truncated.npy",
    );
    check(
        &["gw", "--c1", s(&data("int.npy")), "--c2", s(&c)],
        "int.npy",
    );
    let rect = dir.path().join("rect.npy");
    ndarray_npy::write_npy(&rect, &ndarray::Array2::<f64>::zeros((3, 4))).unwrap();
    check(&["gw", "--c1", s(&rect), "--c2", s(&c)], "square");
    let nan = dir.path().join("nan.npy");
    let mut m: ndarray::Array2<f64> = ndarray_npy::read_npy(&c).unwrap();
    m[[2, 3]] = f64::NAN;
    ndarray_npy::write_npy(&nan, &m).unwrap();
    check(
        &["gw", "--c1", s(&c), "--c2", s(&nan)],
        "C2 has a non-finite value",
    );
    let p = dir.path().join("p.npy");
    ndarray_npy::write_npy(&p, &ndarray::Array1::from_elem(16, 0.1)).unwrap();
    check(
        &["gw", "--c1", s(&c), "--c2", s(&c), "--p", s(&p)],
        "sums to",
    );
    check(
        &["gw", "--c1", s(&c), "--c2", s(&c), "--epsilon", "0.1"],
        "--epsilon",
    );
    check(
        &["gw", "--c1", s(&c), "--c2", s(&c), "--loss", "kl"],
        "kl loss",
    );
    let out = dir.path().join("C.npy");
    check(
        &[
            "barycenter",
            "--inputs",
            s(&c),
            s(&c),
            "--weights",
            "0.5",
            "--size",
            "4",
            "--out",
            s(&out),
        ],
        "--weights",
    );
    check(
        &[
            "barycenter",
            "--inputs",
            s(&c),
            s(&c),
            "--weights",
            "0.7",
            "0.7",
            "--size",
            "4",
            "--out",
            s(&out),
        ],
        "weights",
    );
    // A failed write leaves the previous result in place.
    std::fs::write(&out, b"previous").unwrap();
    check(
        &[
            "barycenter",
            "--inputs",
            s(&c),
            s(&missing),
            "--weights",
            "0.5",
            "0.5",
            "--size",
            "4",
            "--out",
            s(&out),
        ],
        "nope.npy",
    );
    assert_eq!(std::fs::read(&out).unwrap(), b"previous");
}

#[test]
fn demo_runs_on_built_in_data() {
    let dir = tempfile::tempdir().unwrap();
    let out = unioma(&["demo", "--n", "24", "--seed", "3", "--out", s(dir.path())]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["pairs"].as_array().unwrap().len(), 3);
    assert!(summary["barycenter"]["objective"].as_f64().unwrap() >= 0.0);
    for f in [
        "cloud_2d.npy",
        "cloud_3d.npy",
        "cloud_2d_small.npy",
        "barycenter.npy",
    ] {
        assert!(dir.path().join(f).exists(), "{f}");
    }
    // Same seed, same numbers.
    let dir2 = tempfile::tempdir().unwrap();
    assert!(
        unioma(&["demo", "--n", "24", "--seed", "3", "--out", s(dir2.path())])
            .status
            .success()
    );
    let again: Value =
        serde_json::from_str(&std::fs::read_to_string(dir2.path().join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["pairs"][0]["gw"], again["pairs"][0]["gw"]);
    assert_eq!(
        summary["barycenter"]["objective"],
        again["barycenter"]["objective"]
    );
}

#[test]
fn bench_runs_without_a_baseline() {
    let out = unioma(&["bench", "gw", "--sizes", "8,16", "--repeats", "2"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("ours ms"));
}

#[test]
fn bench_train_times_the_first_m_modalities_of_a_dataset_folder() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("gap");
    let gen = unioma(&[
        "data",
        "generate",
        "gap",
        "--samples",
        "200",
        "--noise-modality",
        "--out",
        s(&data),
    ]);
    assert!(
        gen.status.success(),
        "{}",
        String::from_utf8_lossy(&gen.stderr)
    );
    let json = dir.path().join("bench.json");
    let out = unioma(&[
        "bench",
        "train",
        "--data",
        s(&data),
        "--modalities",
        "2,3",
        "--methods",
        "pairwise,pairwise+gw",
        "--batch",
        "32",
        "--steps",
        "1",
        "--json-out",
        s(&json),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 4);
    for r in rows {
        assert!(r["seconds"]["total"].as_f64().unwrap() > 0.0);
        assert!(r["seconds"]["transfer"].as_f64().unwrap() >= 0.0);
    }
    assert!(rows[3]["ratio_to_pairwise"].as_f64().unwrap() > 0.0);
    // More modalities than the dataset has: a clear error naming them.
    let bad = unioma(&[
        "bench",
        "train",
        "--data",
        s(&data),
        "--modalities",
        "9",
        "--steps",
        "1",
    ]);
    assert_eq!(
        bad.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    assert!(String::from_utf8_lossy(&bad.stderr).contains("9 modalities asked"));
}

#[test]
fn kernel_command_rbf_and_tck_with_saved_model() {
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| dir.path().join(n);
    let feats = ndarray::Array2::from_shape_fn((12, 3), |(i, j)| {
        ((i * 7 + j * 3) % 5) as f64 + 0.1 * i as f64
    });
    ndarray_npy::write_npy(d("x.npy"), &feats).unwrap();
    for kind in ["rbf", "cosine", "linear"] {
        let v = json_of(&unioma(&[
            "kernel",
            "--kind",
            kind,
            "--input",
            s(&d("x.npy")),
            "--out",
            s(&d("k.npy")),
        ]));
        assert_eq!(v["n"], 12);
        let k: ndarray::Array2<f64> = ndarray_npy::read_npy(d("k.npy")).unwrap();
        assert!(
            (&k - &k.t()).iter().all(|x| x.abs() < 1e-12),
            "{kind} not symmetric"
        );
    }
    let v = json_of(&unioma(&[
        "kernel",
        "--kind",
        "rbf",
        "--gamma",
        "0.5",
        "--raw",
        "--input",
        s(&d("x.npy")),
        "--out",
        s(&d("k.npy")),
    ]));
    assert_eq!(v["kind"], "rbf");
    let mut series = ndarray::Array3::from_shape_fn((10, 16, 2), |(i, t, v)| {
        ((t as f64) * (1.0 + (i % 2) as f64) * 0.4 + v as f64).sin()
    });
    series[[3, 4, 1]] = f64::NAN;
    ndarray_npy::write_npy(d("s.npy"), &series).unwrap();
    json_of(&unioma(&[
        "kernel",
        "--kind",
        "tck",
        "--randomisations",
        "2",
        "--seed",
        "4",
        "--input",
        s(&d("s.npy")),
        "--fit-out",
        s(&d("m.json")),
        "--out",
        s(&d("kt.npy")),
    ]));
    let kt: ndarray::Array2<f64> = ndarray_npy::read_npy(d("kt.npy")).unwrap();
    assert!(kt.diag().iter().all(|x| (x - 1.0).abs() < 1e-12));
    let new = series.slice(ndarray::s![..4, .., ..]).to_owned();
    ndarray_npy::write_npy(d("new.npy"), &new).unwrap();
    let v = json_of(&unioma(&[
        "kernel",
        "--kind",
        "tck",
        "--model",
        s(&d("m.json")),
        "--input",
        s(&d("new.npy")),
        "--against",
        s(&d("s.npy")),
        "--out",
        s(&d("kx.npy")),
    ]));
    assert_eq!((v["n"].as_u64(), v["m"].as_u64()), (Some(4), Some(10)));
    let kx: ndarray::Array2<f64> = ndarray_npy::read_npy(d("kx.npy")).unwrap();
    // The first rows of the cross kernel are the training kernel's first rows.
    for i in 0..4 {
        for j in 0..10 {
            assert!((kx[[i, j]] - kt[[i, j]]).abs() < 1e-12);
        }
    }
}

#[test]
fn kernel_command_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| dir.path().join(n);
    let check = |args: &[&str], needle: &str| {
        let out = unioma(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: '{err}' lacks '{needle}'");
    };
    ndarray_npy::write_npy(d("s.npy"), &ndarray::Array3::from_elem((4, 10, 2), 0.5)).unwrap();
    ndarray_npy::write_npy(d("f.npy"), &ndarray::Array2::from_elem((4, 3), f64::NAN)).unwrap();
    ndarray_npy::write_npy(d("v.npy"), &ndarray::Array1::from_elem(4, 0.5)).unwrap();
    let (v, f, k, series) = (d("v.npy"), d("f.npy"), d("k.npy"), d("s.npy"));
    check(
        &["kernel", "--kind", "rbf", "--input", s(&v), "--out", s(&k)],
        "rank-1",
    );
    let big_pool = [
        "kernel",
        "--kind",
        "rbf",
        "--input",
        s(&series),
        "--pool",
        "20",
        "--out",
        s(&k),
    ];
    check(&big_pool, "factor");
    std::fs::write(d("enc.safetensors"), b"junk").unwrap();
    let enc = d("enc.safetensors");
    check(
        &[
            "kernel",
            "--kind",
            "rbf",
            "--input",
            s(&f),
            "--encoder",
            s(&enc),
            "--out",
            s(&k),
        ],
        "enc.safetensors",
    );
    check(
        &[
            "kernel",
            "--kind",
            "tck",
            "--input",
            s(&d("f.npy")),
            "--out",
            s(&d("k.npy")),
        ],
        "rank-2",
    );
    check(
        &[
            "kernel",
            "--kind",
            "rbf",
            "--input",
            s(&d("f.npy")),
            "--out",
            s(&d("k.npy")),
        ],
        "non-finite",
    );
    let mut gone = ndarray::Array3::from_elem((4, 10, 2), 0.5);
    gone.slice_mut(ndarray::s![2, .., ..]).fill(f64::NAN);
    ndarray_npy::write_npy(d("gone.npy"), &gone).unwrap();
    check(
        &[
            "kernel",
            "--kind",
            "tck",
            "--input",
            s(&d("gone.npy")),
            "--out",
            s(&d("k.npy")),
        ],
        "series 2 has every value missing",
    );
    std::fs::write(d("bad.json"), "{}").unwrap();
    check(
        &[
            "kernel",
            "--kind",
            "tck",
            "--model",
            s(&d("bad.json")),
            "--input",
            s(&d("s.npy")),
            "--out",
            s(&d("k.npy")),
        ],
        "bad.json",
    );
}

#[test]
fn data_generate_and_inspect() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("push");
    let gen = unioma(&[
        "data",
        "generate",
        "push-builtin",
        "--samples",
        "300",
        "--seed",
        "2",
        "--out",
        s(&out),
    ]);
    assert!(
        gen.status.success(),
        "{}",
        String::from_utf8_lossy(&gen.stderr)
    );
    let ins = unioma(&["data", "inspect", s(&out)]);
    assert!(
        ins.status.success(),
        "{}",
        String::from_utf8_lossy(&ins.stderr)
    );
    let text = String::from_utf8_lossy(&ins.stdout);
    for needle in [
        "image",
        "force",
        "proprio",
        "object_next",
        "contact_next",
        "trajectory",
        "seed 2",
        "statistics on 'train'",
    ] {
        assert!(
            text.contains(needle),
            "inspect output lacks {needle}: {text}"
        );
    }
    let png_path = dir.path().join("strip.png");
    let pv = unioma(&[
        "data",
        "preview",
        s(&out),
        "--samples",
        "5",
        "--out",
        s(&png_path),
    ]);
    assert!(
        pv.status.success(),
        "{}",
        String::from_utf8_lossy(&pv.stderr)
    );
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&png_path).unwrap(),
    ));
    let reader = decoder.read_info().unwrap();
    // Two drawable modalities (image, force) of 5 tiles of 64 px with 4 px gaps.
    assert_eq!(
        (reader.info().width, reader.info().height),
        (5 * 68 + 4, 2 * 68 + 4)
    );
    let bad = unioma(&["data", "generate", "sonar", "--out", s(&out)]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("push-builtin"));
    std::fs::write(
        out.join("manifest.json"),
        "{\"format\": \"unioma-dataset/1\"}",
    )
    .unwrap();
    let broken = unioma(&["data", "inspect", s(&out)]);
    assert_eq!(broken.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&broken.stderr).contains("manifest.json"));
}

#[test]
fn data_generate_gap_is_a_dataset_and_its_options_are_its_own() {
    let dir = tempfile::tempdir().unwrap();
    let gen = |name: &str, seed: &str| {
        let out = dir.path().join(name);
        let r = unioma(&[
            "data",
            "generate",
            "gap",
            "--samples",
            "200",
            "--seed",
            seed,
            "--clusters",
            "3",
            "--noise-modality",
            "--out",
            s(&out),
        ]);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        out
    };
    let (a, b) = (gen("a", "5"), gen("b", "5"));
    for f in [
        "manifest.json",
        "train.safetensors",
        "val.safetensors",
        "test.safetensors",
    ] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f}"
        );
    }
    let ins = unioma(&["data", "inspect", s(&a)]);
    let text = String::from_utf8_lossy(&ins.stdout);
    for needle in [
        "clustered",
        "plain_1",
        "plain_2",
        "noise",
        "cluster",
        "instance",
    ] {
        assert!(
            text.contains(needle),
            "inspect output lacks {needle}: {text}"
        );
    }
    let m: Value =
        serde_json::from_slice(&std::fs::read(a.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["targets"][0]["classes"], 3);
    let wrong = unioma(&[
        "data",
        "generate",
        "push-builtin",
        "--clusters",
        "3",
        "--out",
        s(&dir.path().join("c")),
    ]);
    assert_eq!(wrong.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&wrong.stderr).contains("gap generator"));
    let bad = unioma(&[
        "data",
        "generate",
        "gap",
        "--clusters",
        "1",
        "--out",
        s(&dir.path().join("d")),
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("clusters"));
}

#[test]
fn data_import_arrays_from_npy_and_csv() {
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| dir.path().join(n);
    let n = 40;
    let series = ndarray::Array3::from_shape_fn((n, 12, 2), |(i, t, v)| {
        if (i + t) % 7 == 0 {
            f64::NAN
        } else {
            (i + t + v) as f64
        }
    });
    ndarray_npy::write_npy(d("imu.npy"), &series).unwrap();
    let mut csv = String::from("a,b,c\n");
    for i in 0..n {
        csv.push_str(&format!("{},{},{}\n", i, i * 2, i % 3));
    }
    std::fs::write(d("joints.csv"), csv).unwrap();
    ndarray_npy::write_npy(
        d("y.npy"),
        &ndarray::Array1::from_shape_fn(n, |i| i as f64 * 0.5),
    )
    .unwrap();
    ndarray_npy::write_npy(
        d("cls.npy"),
        &ndarray::Array1::from_shape_fn(n, |i| (i % 2) as i64),
    )
    .unwrap();
    ndarray_npy::write_npy(
        d("traj.npy"),
        &ndarray::Array1::from_shape_fn(n, |i| (i / 4) as i64),
    )
    .unwrap();
    let out = d("ds");
    let imu = format!("imu={}", s(&d("imu.npy")));
    let joints = format!("joints={}:vector", s(&d("joints.csv")));
    let y = format!("y={}:regression", s(&d("y.npy")));
    let cls = format!("moving={}:class", s(&d("cls.npy")));
    let r = unioma(&[
        "data",
        "import",
        "arrays",
        "--modality",
        &imu,
        "--modality",
        &joints,
        "--target",
        &y,
        "--target",
        &cls,
        "--group",
        s(&d("traj.npy")),
        "--out",
        s(&out),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let ins = unioma(&["data", "inspect", s(&out)]);
    let text = String::from_utf8_lossy(&ins.stdout);
    assert!(
        text.contains("imu") && text.contains("series") && text.contains("joints"),
        "{text}"
    );
    // Series keep their NaN (missing); the split is by trajectory.
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["modalities"][0]["missing"], true);
    let total: u64 = manifest["splits"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(total, n as u64);
    // Mismatched sample counts are refused, naming the file.
    ndarray_npy::write_npy(d("short.npy"), &ndarray::Array1::<f64>::zeros(5)).unwrap();
    let short = format!("y={}:regression", s(&d("short.npy")));
    let bad = unioma(&[
        "data",
        "import",
        "arrays",
        "--modality",
        &imu,
        "--target",
        &short,
        "--out",
        s(&out),
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("short.npy"));
    let kind = format!("imu={}:audio", s(&d("imu.npy")));
    let bad = unioma(&[
        "data",
        "import",
        "arrays",
        "--modality",
        &kind,
        "--out",
        s(&out),
    ]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown modality kind 'audio'"));
    // A modality with no value per sample is named by its file, not by the manifest.
    ndarray_npy::write_npy(d("empty.npy"), &ndarray::Array2::<f64>::zeros((n, 0))).unwrap();
    let empty = format!("e={}", s(&d("empty.npy")));
    let bad = unioma(&[
        "data",
        "import",
        "arrays",
        "--modality",
        &empty,
        "--modality",
        &imu,
        "--out",
        s(&out),
    ]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2));
    assert!(
        err.contains("empty.npy") && err.contains("non-empty value per sample"),
        "{err}"
    );
}

#[test]
fn gw_fused_and_semirelaxed_from_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let (c1, c2) = (data("e16_C1.npy"), data("e16_C2.npy"));
    let n1 = ndarray_npy::read_npy::<_, ndarray::Array2<f64>>(&c1)
        .unwrap()
        .nrows();
    let n2 = ndarray_npy::read_npy::<_, ndarray::Array2<f64>>(&c2)
        .unwrap()
        .nrows();
    let m = dir.path().join("m.npy");
    let feats = ndarray::Array2::from_shape_fn((n1, n2), |(i, j)| {
        ((i as f64 * 0.37).sin() - (j as f64 * 0.21).cos()).abs()
    });
    ndarray_npy::write_npy(&m, &feats).unwrap();
    let base = ["gw", "--c1", s(&c1), "--c2", s(&c2), "--json"];
    let plain = json_of(&unioma(&base))["gw"].as_f64().unwrap();
    let fused = |alpha: &str| {
        let mut a = base.to_vec();
        a.extend(["--features", s(&m), "--alpha", alpha]);
        json_of(&unioma(&a))
    };
    // alpha = 1 is GW; the value splits into its weighted terms.
    assert_eq!(fused("1")["value"].as_f64().unwrap(), plain);
    let f = fused("0.3");
    let (v, lin, gw) = (
        f["value"].as_f64().unwrap(),
        f["linear_term"].as_f64().unwrap(),
        f["gw_term"].as_f64().unwrap(),
    );
    assert!((v - (0.7 * lin + 0.3 * gw)).abs() <= 1e-12, "{f}");
    // Semi-relaxed: never above GW's plan's value when started from it, C2's marginal free.
    let plan = dir.path().join("t.npy");
    let mut a = base.to_vec();
    a.extend(["--plan-out", s(&plan)]);
    json_of(&unioma(&a));
    let q = dir.path().join("q.npy");
    let mut a = base.to_vec();
    a.extend(["--semirelaxed", "--init", s(&plan), "--q-out", s(&q)]);
    let sr = json_of(&unioma(&a));
    assert!(sr["value"].as_f64().unwrap() <= plain + 1e-12, "{sr}");
    let qv: ndarray::Array1<f64> = ndarray_npy::read_npy(&q).unwrap();
    assert!((qv.sum() - 1.0).abs() < 1e-12 && qv.len() == n2);
    // Options that do not fit together are refused, naming them.
    for (extra, needle) in [
        (vec!["--alpha", "0.5"], "--features"),
        (vec!["--q-out", s(&q)], "--semirelaxed"),
        (vec!["--features", s(&m), "--alpha", "1.5"], "alpha"),
        (
            vec!["--features", s(&m), "--solver", "entropic"],
            "not available",
        ),
        (vec!["--semirelaxed", "--q", s(&q)], "--q"),
    ] {
        let mut a = base.to_vec();
        a.extend(extra);
        let out = unioma(&a);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{a:?}: {err}");
        assert!(err.contains(needle), "{a:?}: {err}");
    }
}

#[test]
fn lowrank_gw_from_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let cloud = |n: usize, d: usize, k: f64| {
        ndarray::Array2::from_shape_fn((n, d), |(i, j)| {
            ((i as f64 * 0.73 + j as f64 * 1.3 + k).sin() * 2.0).tanh()
        })
    };
    let (xs, xt) = (dir.path().join("xs.npy"), dir.path().join("xt.npy"));
    ndarray_npy::write_npy(&xs, &cloud(300, 2, 0.0)).unwrap();
    ndarray_npy::write_npy(&xt, &cloud(200, 3, 0.5)).unwrap();
    let prefix = dir.path().join("lr");
    let out = json_of(&unioma(&[
        "lowrank-gw",
        "--xs",
        s(&xs),
        "--xt",
        s(&xt),
        "--rank",
        "4",
        "--stop-thr",
        "0",
        "--max-iter",
        "30",
        "--factors-out",
        s(&prefix),
        "--json",
    ]));
    assert_eq!(out["iterations"].as_u64(), Some(30), "{out}");
    assert!(out["value"].as_f64().unwrap().is_finite(), "{out}");
    // The factors: Q diag(1/g) Rᵀ is a coupling of the uniform weights, to Dykstra's default
    // threshold (1e-3 on the L1 errors of the marginals).
    let read = |suffix: &str| -> ndarray::ArrayD<f64> {
        ndarray_npy::read_npy(dir.path().join(format!("lr{suffix}"))).unwrap()
    };
    let (q, r, g) = (read("_Q.npy"), read("_R.npy"), read("_g.npy"));
    assert_eq!(
        (q.shape(), r.shape(), g.shape()),
        (&[300, 4][..], &[200, 4][..], &[4][..])
    );
    let q = q.into_dimensionality::<ndarray::Ix2>().unwrap();
    let r = r.into_dimensionality::<ndarray::Ix2>().unwrap();
    let g = g.into_dimensionality::<ndarray::Ix1>().unwrap();
    let plan = (&q / &g).dot(&r.t());
    let rows = plan.sum_axis(ndarray::Axis(1));
    let l1: f64 = rows.iter().map(|v| (v - 1.0 / 300.0).abs()).sum();
    assert!(l1 <= 1e-3 && (plan.sum() - 1.0).abs() <= 1e-3, "{l1}");
    // Bad input is refused by name.
    let v = dir.path().join("v.npy");
    ndarray_npy::write_npy(&v, &ndarray::Array1::<f64>::ones(5)).unwrap();
    for (args, needle) in [
        (vec!["--xs", s(&v), "--xt", s(&xt)], "2-D array"),
        (vec!["--xs", s(&xs), "--xt", s(&xt), "--rank", "0"], "rank"),
        (
            vec!["--xs", s(&xs), "--xt", s(&xt), "--rank", "201"],
            "rank",
        ),
        (vec!["--xs", s(&xs), "--xt", s(&xt), "--reg", "-1"], "reg"),
    ] {
        let mut a = vec!["lowrank-gw"];
        a.extend(args);
        let out = unioma(&a);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{a:?}: {err}");
        assert!(err.contains(needle), "{a:?}: {err}");
    }
}
