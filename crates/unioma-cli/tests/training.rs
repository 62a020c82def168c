//! End-to-end runs of `unioma train`, `eval`, `experiment` and `report` on tiny schedules.

use std::path::Path;

mod support;
use support::{ok, unioma, TINY_TRAIN};

/// The tiny schedule at seed 1.
const SEED: [&str; 2] = ["--set", "seed=1"];

#[test]
fn train_keeps_the_fitted_tck_beside_its_runs_for_the_next_one() {
    let dir = tempfile::tempdir().unwrap();
    let tck = [
        "--set",
        "optim.epochs=1",
        "--set",
        "data.builtin.samples=400",
        "--set",
        "structure.tck_randomisations=2",
        "--set",
        "structure.tck_components=4",
        "--no-eval",
    ];
    let train = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let mut args = vec!["train", "--out", out.to_str().unwrap()];
        args.extend_from_slice(&tck);
        args.extend_from_slice(extra);
        let r = unioma(&args);
        ok(&r);
        (
            std::fs::read(out.join("tck-force.json")).unwrap(),
            String::from_utf8_lossy(&r.stderr).into_owned(),
        )
    };
    let (a, _) = train("a", &[]);
    let cache = dir.path().join(".tck-cache");
    let entries = || {
        std::fs::read_dir(&cache)
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .path()
                    .extension()
                    .is_some_and(|x| x == "json")
            })
            .count()
    };
    assert_eq!(entries(), 1);
    let (b, log) = train("b", &["--set", "log.progress=true"]);
    assert_eq!(a, b);
    assert!(log.contains("reused from"), "{log}");
    // `none` switches it off: the fit runs and nothing more is kept.
    let (c, log) = train(
        "c",
        &[
            "--set",
            "structure.tck_cache=false",
            "--set",
            "log.progress=true",
        ],
    );
    assert_eq!(a, c);
    assert!(log.contains("fitted in"), "{log}");
    assert_eq!(entries(), 1);
}

#[test]
fn train_then_eval_a_run() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut args = vec!["train", "--out", run.to_str().unwrap(), "--json"];
    args.extend_from_slice(&TINY_TRAIN);
    args.extend_from_slice(&SEED);
    let summary: serde_json::Value = serde_json::from_str(&ok(&unioma(&args))).unwrap();
    assert_eq!(summary["modalities"].as_array().unwrap().len(), 3);
    let out = ok(&unioma(&["eval", run.to_str().unwrap(), "--json"]));
    let r: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(r["regression"]["object_next"]["mse"]
        .as_f64()
        .unwrap()
        .is_finite());
    assert!(r["classification"]["contact_next"].as_f64().unwrap() > 0.0);
    assert_eq!(r["retrieval"].as_array().unwrap().len(), 6);
    assert_eq!(r["structure"].as_array().unwrap().len(), 3);
    assert!(run.join("eval-test.json").exists());
    // A typo in a key fails before training, naming the key.
    let bad = unioma(&[
        "train",
        "--out",
        dir.path().join("bad").to_str().unwrap(),
        "--set",
        "optim.lrr=1",
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("lrr"));
    assert!(!dir.path().join("bad").exists());
}

#[test]
fn the_shipped_builtin_experiment_runs_and_reports() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("exp");
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments/builtin.toml");
    let mut args = vec![
        "experiment",
        file.to_str().unwrap(),
        "--seeds",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--report",
        "--jobs",
        "2",
    ];
    args.extend_from_slice(&TINY_TRAIN);
    let text = ok(&unioma(&args));
    assert!(text.contains("12 cells run"), "{text}");
    for f in [
        "results.md",
        "results.csv",
        "methods.png",
        "methods.svg",
        "lambda-push.png",
        "structure-push-pairwise.png",
    ] {
        assert!(out.join("report").join(f).exists(), "missing {f}");
    }
    let slurm = ok(&unioma(&[
        "experiment",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--emit-slurm",
    ]));
    assert!(slurm.contains("18 cells"), "{slurm}");
    let script = std::fs::read_to_string(out.join("slurm.sh")).unwrap();
    assert!(
        script.contains("#SBATCH --array=0-17")
            && script.contains("--shard \"${SLURM_ARRAY_TASK_ID}/18\""),
        "{script}"
    );
}

#[test]
fn the_shipped_gap_sweep_selects_on_validation_and_draws_the_tradeoff() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("gap");
    ok(&unioma(&[
        "data",
        "generate",
        "gap",
        "--samples",
        "160",
        "--noise-modality",
        "--out",
        data.to_str().unwrap(),
    ]));
    let out = dir.path().join("exp");
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments/gap_alpha.toml");
    let source = format!("data.dir={}", data.display());
    let base = [
        "experiment",
        file.to_str().unwrap(),
        "--seeds",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--set",
        source.as_str(),
        "--set",
        "optim.epochs=1",
        "--set",
        "optim.batch_size=32",
    ];
    // A Slurm array covers every sweep cell: 2 methods x 4 alphas x 2 seeds.
    let mut slurm = base.to_vec();
    slurm.push("--emit-slurm");
    let text = ok(&unioma(&slurm));
    assert!(text.contains("16 cells"), "{text}");
    assert!(out.join("sweep.json").exists());
    // Two shards of 8 run here; the report selects on validation and draws the trade-off.
    for shard in ["0/8", "1/8"] {
        let mut args = base.to_vec();
        args.extend(["--shard", shard]);
        ok(&unioma(&args));
    }
    assert!(out
        .join("gap/pairwise_plus_gw/objective.alpha=0.03/seed-0/eval.json")
        .exists());
    let report = ok(&unioma(&["report", out.to_str().unwrap()]));
    assert!(report.contains("tradeoff-gap.png"), "{report}");
    let md = std::fs::read_to_string(out.join("report/results.md")).unwrap();
    assert!(
        md.contains("Selection on validation") && md.contains("probe:cluster"),
        "{md}"
    );
    // A sweep over an unknown key fails before any cell runs, naming the key.
    let bad_out = dir.path().join("bad");
    let bad = unioma(&[
        "experiment",
        file.to_str().unwrap(),
        "--out",
        bad_out.to_str().unwrap(),
        "--set",
        source.as_str(),
        "--set",
        "objective.alpah=1",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("alpah"));
    assert!(!bad_out.exists());
}
