//! End-to-end runs of `unioma train`, `eval`, `experiment` and `report` on tiny schedules.

use std::path::Path;

mod support;
use support::{ok, unioma};

const TINY: [&str; 10] = [
    "--set",
    "optim.epochs=1",
    "--set",
    "data.samples=400",
    "--set",
    "optim.batch_size=32",
    "--set",
    "structure.series_kernel=rbf",
    "--set",
    "seed=1",
];

#[test]
fn train_then_eval_a_run() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut args = vec!["train", "--out", run.to_str().unwrap(), "--json"];
    args.extend_from_slice(&TINY);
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
    args.extend_from_slice(&TINY[..8]);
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
            && script.contains("--shard ${SLURM_ARRAY_TASK_ID}/18"),
        "{script}"
    );
}
