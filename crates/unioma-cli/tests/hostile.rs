//! Hostile but fair inputs to the binary: headers declaring absurd shapes, absurd size
//! options, names that would leave the output folder, extreme magnitudes. Each must end in a
//! clean exit-2 error that says what is wrong, within a second and without allocating what
//! was declared — never an abort, a panic or an exit 0 with a wrong result.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Instant;

fn unioma(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_unioma"))
        .args(args)
        .output()
        .expect("run unioma")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Runs and expects a refusal (exit 2, not a signal) whose message contains `needle`, in
/// under a second.
fn refused(args: &[&str], needle: &str) -> String {
    let t = Instant::now();
    let out = unioma(args);
    let secs = t.elapsed().as_secs_f64();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert!(err.contains(needle), "{args:?}: '{err}' lacks '{needle}'");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    assert!(secs < 1.0, "{args:?} took {secs:.2} s");
    err
}

/// A `.npy` whose header says `shape` of float64, followed by `data` bytes.
fn npy(path: &Path, shape: &str, data: usize) {
    let mut h =
        format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}").into_bytes();
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(b' ');
    }
    h.push(b'\n');
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend_from_slice(&(h.len() as u16).to_le_bytes());
    b.extend_from_slice(&h);
    b.extend(std::iter::repeat_n(0u8, data));
    std::fs::write(path, b).unwrap();
}

fn matrix(path: &Path, scale: f64) {
    let m = ndarray::Array2::from_shape_fn((6, 6), |(i, j)| scale * (i as f64 - j as f64).abs());
    ndarray_npy::write_npy(path, &m).unwrap();
}

fn listing(dir: &Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p.clone());
            }
            v.push(p);
        }
    }
    v.sort();
    v
}

#[test]
fn absurd_headers_are_refused_by_every_reader_in_under_a_second() {
    let dir = tempfile::tempdir().unwrap();
    let huge = dir.path().join("huge.npy");
    npy(&huge, "(1000000, 1000000)", 0);
    let short = dir.path().join("short.npy");
    npy(&short, "(50, 50)", 100);
    let out = dir.path().join("o.npy");
    for bad in [&huge, &short] {
        let b = s(bad);
        refused(&["gw", "--c1", b, "--c2", b], "holds only");
        refused(
            &[
                "barycenter",
                "--inputs",
                b,
                "--weights",
                "1",
                "--size",
                "3",
                "--out",
                s(&out),
            ],
            "holds only",
        );
        refused(
            &["kernel", "--kind", "rbf", "--input", b, "--out", s(&out)],
            "holds only",
        );
        refused(
            &[
                "data",
                "import",
                "arrays",
                "--modality",
                &format!("x={b}"),
                "--out",
                s(&dir.path().join("ds")),
            ],
            "holds only",
        );
    }
    // A file the budget refuses although it is whole.
    let ok = dir.path().join("ok.npy");
    npy(&ok, "(64, 64)", 64 * 64 * 8);
    refused(
        &[
            "--memory-budget",
            "16K",
            "kernel",
            "--kind",
            "linear",
            "--input",
            s(&ok),
            "--out",
            s(&out),
        ],
        "memory budget",
    );
    assert!(!out.exists());
}

#[test]
fn absurd_and_too_small_size_options_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let c = dir.path().join("c.npy");
    matrix(&c, 1.0);
    let out = dir.path().join("o.npy");
    for size in ["4000000000", "100000000"] {
        refused(
            &[
                "barycenter",
                "--inputs",
                s(&c),
                s(&c),
                s(&c),
                "--weights",
                "0.4",
                "0.3",
                "0.3",
                "--size",
                size,
                "--out",
                s(&out),
            ],
            "memory budget",
        );
    }
    let g = dir.path().join("g");
    refused(
        &[
            "data",
            "generate",
            "push-builtin",
            "--samples",
            "100000000000",
            "--out",
            s(&g),
        ],
        "memory budget",
    );
    refused(
        &[
            "data",
            "generate",
            "push-builtin",
            "--samples",
            "0",
            "--out",
            s(&g),
        ],
        "--samples 0",
    );
    refused(
        &[
            "data",
            "generate",
            "push-builtin",
            "--samples",
            "3",
            "--out",
            s(&g),
        ],
        "at least 108",
    );
    assert!(!g.exists() && !out.exists());
    let env = Command::new(env!("CARGO_BIN_EXE_unioma"))
        .args(["gw", "--c1", s(&c), "--c2", s(&c)])
        .env("UNIOMA_MEMORY_BUDGET", "lots")
        .output()
        .unwrap();
    assert_eq!(env.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&env.stderr).contains("UNIOMA_MEMORY_BUDGET"));
}

#[test]
fn no_name_leads_outside_the_output_folder() {
    let root = tempfile::tempdir().unwrap();
    let work = root.path().join("work");
    std::fs::create_dir(&work).unwrap();
    let x = work.join("x.npy");
    ndarray_npy::write_npy(
        &x,
        &ndarray::Array2::from_shape_fn((9, 2), |(i, j)| (i * 2 + j) as f64),
    )
    .unwrap();
    let before = listing(root.path());
    let ds = work.join("ds");
    // Modality and target names (the importer).
    for name in ["../x", "/abs", "a/b", "..", ".hidden", "a\\b"] {
        refused(
            &[
                "data",
                "import",
                "arrays",
                "--modality",
                &format!("{name}={}", s(&x)),
                "--out",
                s(&ds),
            ],
            "invalid modality name",
        );
        refused(
            &[
                "data",
                "import",
                "arrays",
                "--modality",
                &format!("m={}", s(&x)),
                "--target",
                &format!("{name}={}:regression", s(&x)),
                "--out",
                s(&ds),
            ],
            "invalid target name",
        );
    }
    // Dataset names.
    refused(
        &[
            "data",
            "import",
            "arrays",
            "--modality",
            &format!("m={}", s(&x)),
            "--name",
            "../../escaped",
            "--out",
            s(&ds),
        ],
        "invalid dataset name",
    );
    // Experiment, dataset and method names of a grid; run folders then never leave --out.
    let exp_out = work.join("exp");
    let base = "seeds = 1\nmethods = [\"pairwise\"]\n[train]\noptim = { epochs = 1 }\n";
    for (text, needle) in [
        (format!("name = \"e\"\n{base}[[datasets]]\nname = \"../../../escaped\"\n"), "invalid dataset name"),
        (format!("name = \"e\"\n{base}[[datasets]]\nname = \"{}\"\n", root.path().join("abs").display()), "invalid dataset name"),
        (format!("name = \"/tmp/escaped\"\n{base}[[datasets]]\nname = \"d\"\n"), "invalid experiment name"),
        ("name = \"e\"\nseeds = 1\nmethods = [\"../pairwise\"]\n[[datasets]]\nname = \"d\"\n".to_string(), "invalid method name"),
        ("name = \"e\"\nseeds = 1\nmethods = [\"pairwise\", \"pairwise\"]\n[[datasets]]\nname = \"d\"\n".to_string(), "given twice"),
        (format!("name = \"e\"\n{base}[[datasets]]\nname = \"d\"\n[[datasets]]\nname = \"d\"\n"), "given twice"),
    ] {
        let f = work.join("e.toml");
        std::fs::write(&f, &text).unwrap();
        refused(&["experiment", s(&f), "--out", s(&exp_out)], needle);
        std::fs::remove_file(&f).unwrap();
    }
    let f = work.join("e.toml");
    std::fs::write(
        &f,
        format!("name = \"e\"\n{base}[[datasets]]\nname = \"d\"\n"),
    )
    .unwrap();
    refused(
        &["experiment", s(&f), "--seeds", "0", "--out", s(&exp_out)],
        "no cells",
    );
    std::fs::remove_file(&f).unwrap();
    assert_eq!(listing(root.path()), before, "something was written");
}

#[test]
fn extreme_magnitudes_are_solved_scaled_or_refused_saying_why() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.npy"), dir.path().join("b.npy"));
    let gw = |x: &Path, y: &Path| -> f64 {
        let out = unioma(&["gw", "--c1", s(x), "--c2", s(y), "--json"]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v["gw"].as_f64().unwrap()
    };
    matrix(&a, 1.0);
    let m2 =
        ndarray::Array2::from_shape_fn((6, 6), |(i, j)| ((i * i) as f64 - (j * j) as f64).abs());
    ndarray_npy::write_npy(&b, &m2).unwrap();
    let base = gw(&a, &b);
    let (sa, sb) = (dir.path().join("sa.npy"), dir.path().join("sb.npy"));
    matrix(&sa, 1e140);
    ndarray_npy::write_npy(&sb, &(&m2 * 1e140)).unwrap();
    let v = gw(&sa, &sb);
    assert!((v / 1e280 / base - 1.0).abs() < 1e-6, "{v} vs {base}");
    matrix(&sa, 1e200);
    ndarray_npy::write_npy(&sb, &(&m2 * 1e200)).unwrap();
    refused(&["gw", "--c1", s(&sa), "--c2", s(&sb)], "overflows f64");
    let e = refused(
        &[
            "kernel",
            "--kind",
            "rbf",
            "--raw",
            "--input",
            s(&sa),
            "--out",
            s(&dir.path().join("k.npy")),
        ],
        "gamma",
    );
    assert!(!e.contains("non-finite"), "{e}");
    refused(
        &[
            "kernel",
            "--kind",
            "linear",
            "--input",
            s(&sa),
            "--out",
            s(&dir.path().join("k.npy")),
        ],
        "exceed f64's range",
    );
}

#[test]
fn train_refuses_to_replace_a_run_with_another_config_without_force() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    std::fs::create_dir(&run).unwrap();
    let cfg = unioma(&["train", "--print-config", "--set", "seed=5"]);
    assert!(cfg.status.success());
    std::fs::write(run.join("config.toml"), &cfg.stdout).unwrap();
    std::fs::write(run.join("summary.json"), "{}").unwrap();
    let e = refused(
        &["train", "--out", s(&run), "--set", "seed=6"],
        "different config",
    );
    assert!(e.contains("finished run") && e.contains("--force"), "{e}");
    // Nothing was touched.
    assert_eq!(std::fs::read(run.join("config.toml")).unwrap(), cfg.stdout);
    assert_eq!(
        std::fs::read_to_string(run.join("summary.json")).unwrap(),
        "{}"
    );
}
