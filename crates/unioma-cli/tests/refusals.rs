//! The hostile-input sweep: sizes past the memory budget, thread counts past the limit,
//! Slurm options that do not fit, files edited after they were written, data changed under a
//! run, numbers that round a kernel to a constant. Every case ends in a clean refusal (exit
//! 2, no panic text, nothing written where it was refused) or a correct result; the counts of
//! each outcome are printed.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

mod support;
use support::{ok, s, unioma, TINY_TRAIN};

/// How one case ended.
#[derive(Debug, PartialEq, Eq, Clone, Copy, PartialOrd, Ord)]
enum Outcome {
    Refused,
    Accepted,
    Panic,
    Abort,
    Hang,
}

/// Runs `args` with a time limit and classifies the ending.
fn run(args: &[&str], limit: Duration) -> (Outcome, Output) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_unioma"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t.elapsed() > limit {
            let _ = child.kill();
            return (Outcome::Hang, child.wait_with_output().unwrap());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    let outcome = if err.contains("panicked") || err.contains("stack backtrace") {
        Outcome::Panic
    } else {
        match out.status.code() {
            Some(0) => Outcome::Accepted,
            Some(2) => Outcome::Refused,
            _ => Outcome::Abort,
        }
    };
    (outcome, out)
}

struct Sweep {
    counts: std::collections::BTreeMap<Outcome, usize>,
    wrong: Vec<String>,
}

impl Sweep {
    /// One case: expects `want`, and with a refusal, `needle` in the message and `untouched`
    /// not created.
    fn case(&mut self, args: &[&str], want: Outcome, needle: &str, untouched: Option<&Path>) {
        let (got, out) = run(args, Duration::from_secs(60));
        *self.counts.entry(got).or_default() += 1;
        let err = String::from_utf8_lossy(&out.stderr);
        let mut problem = None;
        if got != want {
            problem = Some(format!("ended {got:?}, expected {want:?}"));
        } else if !err.contains(needle) {
            problem = Some(format!("message lacks `{needle}`"));
        } else if untouched.is_some_and(Path::exists) {
            problem = Some("wrote its output before refusing".into());
        }
        if let Some(p) = problem {
            self.wrong.push(format!("{args:?}: {p}\n{err}"));
        }
    }
}

#[test]
fn the_hostile_sweep_ends_in_refusals_or_correct_results() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut sw = Sweep {
        counts: Default::default(),
        wrong: Vec::new(),
    };
    use Outcome::{Accepted, Refused};
    let out = d.join("never");
    let o = s(&out);
    // Sizes against the memory budget or a stated limit, before anything is allocated or written.
    for set in [
        "model.embed_dim=100000000",
        "model.width=1000000",
        "optim.batch_size=10000000",
        "data.builtin.widen=1000000",
    ] {
        sw.case(
            &["train", "--out", o, "--set", set],
            Refused,
            "",
            Some(&out),
        );
    }
    for threads in ["optim.threads=100000", "optim.threads=5000"] {
        sw.case(
            &["train", "--out", o, "--set", threads],
            Refused,
            "at most",
            Some(&out),
        );
    }
    sw.case(
        &["demo", "--n", "100000", "--out", o],
        Refused,
        "memory budget",
        Some(&out),
    );
    sw.case(
        &["--memory-budget", "1G", "demo", "--n", "20000", "--out", o],
        Refused,
        "memory budget",
        Some(&out),
    );
    sw.case(
        &["bench", "gw", "--sizes", "64,30000"],
        Refused,
        "--sizes 30000",
        None,
    );
    sw.case(
        &["bench", "barycenter", "--n", "4000000000"],
        Refused,
        "--n",
        None,
    );
    // Grids sized before they are built; shards validated wherever they are taken.
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments/builtin.toml");
    let f = s(&file);
    for seeds in ["20000000", "100000000000"] {
        for extra in [&["--emit-slurm"][..], &[]] {
            let mut a = vec!["experiment", f, "--out", o, "--seeds", seeds];
            a.extend_from_slice(extra);
            sw.case(&a, Refused, "cells", Some(&out));
        }
    }
    for shard in ["3/2", "0/0", "-1/2", "a/b", "1"] {
        let shard = format!("--shard={shard}");
        for extra in [&["--emit-slurm"][..], &[]] {
            let mut a = vec!["experiment", f, "--out", o, shard.as_str()];
            a.extend_from_slice(extra);
            sw.case(&a, Refused, "--shard", Some(&out));
        }
    }
    sw.case(
        &[
            "experiment",
            f,
            "--out",
            o,
            "--shard",
            "0/2",
            "--emit-slurm",
        ],
        Refused,
        "--shard",
        Some(&out),
    );
    let twice = d.join("twice.toml");
    std::fs::write(
        &twice,
        "name = \"t\"\nmethods = [\"pairwise\", \"Pairwise\"]\n[[datasets]]\nname = \"push\"\n",
    )
    .unwrap();
    sw.case(
        &["experiment", s(&twice), "--out", o],
        Refused,
        "pairwise",
        Some(&out),
    );
    // Config mistakes found from the config and the data, before config.toml exists.
    let cache_file = d.join("a-file");
    std::fs::write(&cache_file, b"x").unwrap();
    let cache = format!("structure.tck_cache={}", cache_file.display());
    for set in [
        "structure.image_pool=64",
        cache.as_str(),
        "structure.tck_cache=/proc/self/unioma-cache",
    ] {
        sw.case(
            &["train", "--out", o, "--set", set],
            Refused,
            set.split('=').next().unwrap(),
            Some(&out),
        );
    }
    // Kernels that round to a constant, and a negative option read as a value.
    let x = d.join("x.npy");
    let tiny = ndarray::Array2::from_shape_fn((5, 3), |(i, j)| 1e-200 * (1 + i + j) as f64);
    ndarray_npy::write_npy(&x, &tiny).unwrap();
    let k = d.join("k.npy");
    sw.case(
        &[
            "kernel",
            "--kind",
            "linear",
            "--input",
            s(&x),
            "--out",
            s(&k),
        ],
        Refused,
        "underflow",
        Some(&k),
    );
    // Options of another kernel are refused rather than ignored.
    for (kind, extra) in [
        ("linear", "--raw"),
        ("cosine", "--gamma=2"),
        ("tck", "--pool=2"),
    ] {
        sw.case(
            &[
                "kernel",
                "--kind",
                kind,
                "--input",
                s(&x),
                "--out",
                s(&k),
                extra,
            ],
            Refused,
            "apply to",
            Some(&k),
        );
    }
    sw.case(
        &[
            "kernel",
            "--kind",
            "rbf",
            "--input",
            s(&x),
            "--out",
            s(&k),
            "--pool=2",
        ],
        Refused,
        "not images to pool",
        Some(&k),
    );
    let y = d.join("y.npy");
    let plain = ndarray::Array2::from_shape_fn((5, 3), |(i, j)| (i * 3 + j) as f64);
    ndarray_npy::write_npy(&y, &plain).unwrap();
    sw.case(
        &[
            "kernel",
            "--kind",
            "rbf",
            "--input",
            s(&y),
            "--out",
            s(&k),
            "--gamma=1e-300",
        ],
        Refused,
        "constant kernel",
        Some(&k),
    );
    let c = d.join("c.npy");
    let dist = ndarray::Array2::from_shape_fn((6, 6), |(i, j)| (i as f64 - j as f64).abs());
    ndarray_npy::write_npy(&c, &dist).unwrap();
    sw.case(
        &["gw", "--c1", s(&c), "--c2", s(&c), "--epsilon", "-1"],
        Refused,
        "epsilon",
        None,
    );
    // Non-finite training: a typed error, not exit 0 with a NaN loss; the corrected run
    // replaces the failed one without --force.
    let failed = d.join("failed");
    let mut a = vec!["train", "--out", s(&failed), "--no-eval"];
    a.extend_from_slice(&TINY_TRAIN);
    let mut bad = a.clone();
    bad.extend(["--set", "optim.lr=1e300"]);
    sw.case(&bad, Refused, "not finite", None);
    assert!(failed.join("failed.json").exists());
    // Checkpointing after every step: the overflowed weights are never saved.
    let mut every = bad.clone();
    every.extend(["--set", "log.checkpoint_every=1", "--force"]);
    sw.case(&every, Refused, "not finite", None);
    assert!(!failed.join("checkpoint.bin").exists());
    sw.case(&a, Accepted, "", None);
    assert!(!failed.join("failed.json").exists());
    // A key given twice is named, with its line.
    let dup = d.join("dup.toml");
    std::fs::write(&dup, "[optim]\nlr = 1e-3\nlr = 2e-3\n").unwrap();
    sw.case(
        &["train", "--config", s(&dup), "--out", o],
        Refused,
        "line 3, column 1: duplicate key `lr`",
        Some(&out),
    );

    // Datasets are not replaced without --force.
    let data = d.join("data");
    let gen = |seed: &str, force: bool| {
        let mut a = vec![
            "data".to_string(),
            "generate".into(),
            "gap".into(),
            "--samples".into(),
            "160".into(),
            "--seed".into(),
            seed.into(),
            "--out".into(),
            s(&data).into(),
        ];
        if force {
            a.push("--force".into());
        }
        a
    };
    let strs = |v: &[String]| {
        v.iter()
            .map(String::as_str)
            .collect::<Vec<_>>()
            .join("\u{1}")
    };
    ok(&unioma(
        &strs(&gen("0", false)).split('\u{1}').collect::<Vec<_>>(),
    ));
    let manifest = std::fs::read(data.join("manifest.json")).unwrap();
    let joined = strs(&gen("1", false));
    sw.case(
        &joined.split('\u{1}').collect::<Vec<_>>(),
        Refused,
        "--force",
        None,
    );
    assert_eq!(std::fs::read(data.join("manifest.json")).unwrap(), manifest);

    // A run on that data; then edits under it.
    let run_dir = d.join("run");
    let mut a = vec!["train", "--out", s(&run_dir), "--no-eval"];
    let source = format!("data.dir={}", data.display());
    a.extend(["--set", &source]);
    a.extend_from_slice(&TINY_TRAIN[..2]);
    a.extend(["--set", "optim.batch_size=16"]);
    ok(&unioma(&a));
    sw.case(&["eval", s(&run_dir)], Accepted, "", None);
    // The config edited: the weights no longer fit; burn's panic stays silent.
    let cfg_path = run_dir.join("config.toml");
    let cfg = std::fs::read_to_string(&cfg_path).unwrap();
    std::fs::write(&cfg_path, cfg.replace("embed_dim = 32", "embed_dim = 16")).unwrap();
    sw.case(&["eval", s(&run_dir)], Refused, "checkpoint", None);
    // Edited so that the weights still fit (another objective): refused by the checkpoint's
    // record of the config, for eval and for --resume alike.
    let other = cfg.replace("name = \"pairwise+gw\"", "name = \"symile+gw\"");
    assert_ne!(other, cfg);
    std::fs::write(&cfg_path, &other).unwrap();
    sw.case(
        &["eval", s(&run_dir)],
        Refused,
        "not the config the run was trained with",
        None,
    );
    std::fs::write(&cfg_path, &cfg).unwrap();
    // The data regenerated with another seed: eval and --resume refuse the run.
    let joined = strs(&gen("1", true));
    sw.case(
        &joined.split('\u{1}').collect::<Vec<_>>(),
        Accepted,
        "",
        None,
    );
    sw.case(&["eval", s(&run_dir)], Refused, "dataset changed", None);
    let mut resume = a.clone();
    resume.push("--resume");
    sw.case(&resume, Refused, "dataset changed", None);

    // Benchmarks: sizes against the budget, counts that time nothing, data from --data only.
    sw.case(
        &[
            "bench",
            "tck",
            "--n",
            "100000000",
            "--t",
            "1000",
            "--v",
            "100",
        ],
        Refused,
        "memory budget",
        None,
    );
    sw.case(
        &["bench", "tck", "--n", "10", "--t", "6", "--v", "1"],
        Accepted,
        "",
        None,
    );
    sw.case(
        &["bench", "train", "--steps", "0", "--modalities", "3"],
        Refused,
        "at least one step",
        None,
    );
    sw.case(
        &[
            "bench",
            "train",
            "--steps",
            "1",
            "--set",
            "data.dir=somewhere",
        ],
        Refused,
        "--data DIR",
        None,
    );
    sw.case(
        &[
            "--memory-budget",
            "1K",
            "data",
            "generate",
            "gap",
            "--samples",
            "1000",
            "--out",
            o,
        ],
        Refused,
        "memory budget",
        Some(&out),
    );
    sw.case(
        &["experiment", f, "--out", o, "--jobs", "0"],
        Refused,
        "--jobs",
        Some(&out),
    );
    sw.case(
        &["experiment", f, "--out", o, "--shard", "0/2", "--report"],
        Refused,
        "once every shard has finished",
        Some(&out),
    );
    let lost = d.join("lost.toml");
    std::fs::write(
        &lost,
        "name = \"l\"\nmethods = [\"pairwise\"]\n[[datasets]]\nname = \"gone\"\nset = [\"data.dir=/nonexistent/unioma-data\"]\n",
    )
    .unwrap();
    sw.case(
        &["experiment", s(&lost), "--out", o],
        Refused,
        "no dataset there",
        Some(&out),
    );
    // One-dimensional embeddings train.
    let narrow = d.join("narrow");
    let mut a = vec![
        "train",
        "--out",
        s(&narrow),
        "--no-eval",
        "--set",
        "model.embed_dim=1",
    ];
    a.extend_from_slice(&TINY_TRAIN);
    sw.case(&a, Accepted, "", None);
    // A forced run of another config that fails leaves no checkpoint or summary of the old
    // one beside its config: eval and --resume find nothing to take for it.
    assert!(narrow.join("checkpoint.bin").exists() && narrow.join("summary.json").exists());
    let mut other = vec!["train", "--out", s(&narrow), "--no-eval", "--force"];
    other.extend_from_slice(&TINY_TRAIN);
    other.extend(["--set", "optim.lr=1e300"]);
    sw.case(&other, Refused, "not finite", None);
    assert!(!narrow.join("checkpoint.bin").exists() && !narrow.join("summary.json").exists());
    sw.case(&["eval", s(&narrow)], Refused, "no checkpoint", None);

    let counts: Vec<String> = sw
        .counts
        .iter()
        .map(|(k, v)| format!("{k:?} {v}"))
        .collect();
    println!("hostile sweep: {}", counts.join(", "));
    assert!(sw.wrong.is_empty(), "{}", sw.wrong.join("\n\n"));
}

#[test]
fn an_edited_cell_report_is_run_again_and_an_edited_tck_cache_entry_is_refitted() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("g.toml");
    std::fs::write(
        &file,
        "name = \"g\"\nseeds = 1\nmethods = [\"pairwise\"]\n\
         [train]\noptim = { epochs = 1, batch_size = 32 }\n\
         structure = { series_kernel = \"rbf\" }\n\
         [[datasets]]\nname = \"push\"\nset = [\"data.builtin.samples=400\"]\n",
    )
    .unwrap();
    let out = dir.path().join("exp");
    let args = ["experiment", s(&file), "--out", s(&out)];
    ok(&unioma(&args));
    let report = out.join("push/pairwise/seed-0/eval.json");
    let text = std::fs::read_to_string(&report).unwrap();
    std::fs::write(&report, format!("{text}\n")).unwrap();
    // The report refuses the edited file, naming it; the grid trains that cell again.
    let r = unioma(&["report", s(&out)]);
    assert_eq!(r.status.code(), Some(2));
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("eval.json") && err.contains("edited or damaged"),
        "{err}"
    );
    let again = ok(&unioma(&args));
    assert!(again.contains("1 cells run"), "{again}");
    ok(&unioma(&["report", s(&out)]));

    // A TCK cache entry edited after it was written is not trusted: the next run refits.
    let tck = [
        "--no-eval",
        "--set",
        "optim.epochs=1",
        "--set",
        "data.builtin.samples=400",
        "--set",
        "structure.tck_randomisations=2",
        "--set",
        "structure.tck_components=4",
        "--set",
        "log.progress=true",
    ];
    let train = |name: &str| {
        let run = dir.path().join(name);
        let mut a = vec!["train", "--out", s(&run)];
        a.extend_from_slice(&tck);
        let o = unioma(&a);
        ok(&o);
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    assert!(train("a").contains("fitted in"));
    assert!(train("b").contains("reused from"));
    let cache = dir.path().join(".tck-cache");
    let entry = std::fs::read_dir(&cache)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "json"))
        .unwrap();
    let json = std::fs::read_to_string(&entry).unwrap();
    std::fs::write(&entry, json.replacen('1', "2", 1)).unwrap();
    assert!(train("c").contains("fitted in"));
}
