//! What the report leaves out and flags: metrics that say nothing (constant at a bound of
//! their range, or undefined on the data) are skipped with a one-line note, and a sweep
//! selection at the edge of its range is flagged. Reports are written by hand here, except
//! in the last test, which trains on data whose groups are single samples.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use unioma_experiments::evaluate::{
    summary_text, EvalReport, ProbeScores, RegressionScore, RetrievalScore, StructureMetrics,
    ValidationScores,
};
use unioma_experiments::grid::{method_dir, run_cells, ExperimentSpec};
use unioma_experiments::report::report;
use unioma_experiments::sweep::Plan;

/// A report of `method` and `seed` whose scores move with `x`, except the pair accuracy of
/// `track` (100 % for every cell, the degenerate case) and the accuracy of modality `a` alone
/// (50 % for every cell: constant, but inside the range).
fn hand_report(method: &str, seed: u64, x: f64) -> EvalReport {
    let structure = ["a", "b"]
        .iter()
        .map(|m| StructureMetrics {
            modality: m.to_string(),
            gw: 0.1 + x / 100.0,
            cka: 0.5,
            knn_overlap: 0.2,
            gw_barycenter: Some(0.05 + x / 200.0),
        })
        .collect();
    let alone = ProbeScores {
        classification: [("kind".to_string(), 50.0)].into(),
        ..Default::default()
    };
    EvalReport {
        run: String::new(),
        method: method.to_string(),
        seed,
        modalities: vec!["a".into(), "b".into()],
        split: "test".into(),
        regression: [(
            "pos".to_string(),
            RegressionScore {
                mse: 0.5 + x / 10.0,
                penalty: 1.0,
            },
        )]
        .into(),
        classification: [("kind".to_string(), 60.0 + x)].into(),
        pair_discrimination: [("track".to_string(), 100.0)].into(),
        retrieval: vec![RetrievalScore {
            from: "a".into(),
            to: "b".into(),
            map: 0.3 + x / 100.0,
        }],
        structure,
        lambda: vec![0.4, 0.6],
        seconds_per_epoch: 1.0,
        sweep: BTreeMap::new(),
        validation: None,
        per_modality: [("a".to_string(), alone.clone()), ("b".to_string(), alone)].into(),
        few_label: BTreeMap::new(),
        undefined_pairs: BTreeMap::new(),
        dataset: None,
    }
}

/// Writes `r` as the `eval.json` of its cell under `out/ds`.
fn write(out: &Path, ds: &str, mut r: EvalReport) {
    let mut dir = out.join(ds).join(method_dir(&r.method));
    if let Some(p) = unioma_experiments::sweep::folder(&r.sweep) {
        dir = dir.join(p);
    }
    let dir = dir.join(format!("seed-{}", r.seed));
    std::fs::create_dir_all(&dir).unwrap();
    r.run = dir.display().to_string();
    unioma_experiments::evaluate::write_report(&dir, &r).unwrap();
}

fn csv_metrics(path: &Path) -> Vec<String> {
    let mut rdr = csv::Reader::from_path(path).unwrap();
    rdr.records().map(|r| r.unwrap()[2].to_string()).collect()
}

/// The header lines of the page's tables.
fn headers(md: &str) -> Vec<&str> {
    md.lines()
        .filter(|l| l.starts_with("| method |") || l.starts_with("| difference |"))
        .collect()
}

#[test]
fn constant_metrics_at_a_bound_and_undefined_ones_are_skipped_with_a_note() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    for (k, method) in ["pairwise", "pairwise+gw"].iter().enumerate() {
        for seed in 0..3u64 {
            let x = (k * 3 + seed as usize) as f64;
            write(&out, "bound", hand_report(method, seed, x));
            // The same scores on data where pair discrimination is undefined: no pair score,
            // the reason instead.
            let mut r = hand_report(method, seed, x);
            r.pair_discrimination.clear();
            r.undefined_pairs.insert(
                "group".into(),
                "no group of the test split has two samples, so there is no same-group pair".into(),
            );
            write(&out, "single", r);
        }
    }
    let w = report(&out, &out.join("report"), "notes").unwrap();
    let md = std::fs::read_to_string(&w.markdown).unwrap();
    // Constant at its bound: no column in any table, one note, nothing in the CSV.
    assert!(
        headers(&md).iter().all(|h| !h.contains("track pairs %")),
        "{md}"
    );
    let note =
        "Skipped `track pairs %`: every method and seed scores 100.0, the metric's upper bound";
    assert_eq!(md.matches(note).count(), 1, "{md}");
    assert_eq!(
        md.lines().filter(|l| l.starts_with("Skipped")).count(),
        2,
        "one note per skipped metric: {md}"
    );
    let metrics = csv_metrics(&w.csv);
    assert!(!metrics.iter().any(|m| m.contains("pairs")), "{metrics:?}");
    // Constant inside the range, and a timing, stay: they are results.
    for kept in [
        "kind acc %",
        "a: kind acc %",
        "s / epoch",
        "pos MSE",
        "retrieval mAP",
    ] {
        assert!(
            metrics.iter().any(|m| m == kept),
            "{kept} not in {metrics:?}"
        );
        assert!(
            headers(&md).iter().any(|h| h.contains(kept)),
            "{kept}: {md}"
        );
    }
    // Undefined: named once with its reason.
    let undefined = md
        .lines()
        .filter(|l| l.starts_with("Skipped `group pairs %` in every table: undefined"))
        .collect::<Vec<_>>();
    assert_eq!(undefined.len(), 1, "{md}");
    assert!(undefined[0].contains("no group of the test split has two samples"));
    // The paired rows are still there, without the skipped column.
    assert_eq!(
        md.lines()
            .filter(|l| l.starts_with("| pairwise+gw − pairwise |"))
            .count(),
        4,
        "main and each-modality tables of both datasets: {md}"
    );
}

/// A sweep cell of `method` at `alpha` whose validation accuracy is `acc`.
fn sweep_report(method: &str, seed: u64, alpha: &str, acc: f64) -> EvalReport {
    let mut r = hand_report(method, seed, acc / 10.0);
    r.pair_discrimination.clear();
    r.sweep = [("objective.alpha".to_string(), alpha.to_string())].into();
    r.validation = Some(ValidationScores {
        loss: 1.0,
        gw_barycenter: vec![0.1, 0.1],
        regression: BTreeMap::new(),
        classification: [("kind".to_string(), acc)].into(),
        pair_discrimination: BTreeMap::new(),
        retrieval: vec![],
        structure: vec![],
        undefined_pairs: BTreeMap::new(),
    });
    r
}

#[test]
fn a_selection_at_the_edge_of_its_sweep_is_flagged() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let alphas = ["1", "10", "100"];
    // pairwise peaks inside the range (10); pairwise+gw at its largest value (100).
    for (method, accs) in [
        ("pairwise", [50.0, 70.0, 60.0]),
        ("pairwise+gw", [50.0, 60.0, 70.0]),
    ] {
        for (alpha, acc) in alphas.iter().zip(accs) {
            for seed in 0..2 {
                write(
                    &out,
                    "d",
                    sweep_report(method, seed, alpha, acc + seed as f64),
                );
            }
        }
    }
    Plan {
        sweep: vec![(
            "objective.alpha".into(),
            alphas.iter().map(|a| a.to_string()).collect(),
        )],
        metric: "probe:kind".into(),
    }
    .write(&out)
    .unwrap();
    let w = report(&out, &out.join("report"), "edge").unwrap();
    let md = std::fs::read_to_string(&w.markdown).unwrap();
    let flags: Vec<&str> = md
        .lines()
        .filter(|l| l.contains("At the edge of the sweep"))
        .collect();
    assert_eq!(
        flags,
        ["- **At the edge of the sweep:** d / pairwise+gw selected `objective.alpha` = 100, the largest value swept; the optimum on validation may lie above it."],
        "{md}"
    );
    // The selection table itself is as before.
    assert!(md.contains("| d | pairwise | objective.alpha=10 |"), "{md}");
    assert!(
        md.contains("| d | pairwise+gw | objective.alpha=100 |"),
        "{md}"
    );
}

/// The gap data with every `instance` group reduced to a single sample.
fn single_sample_groups(dir: &Path) -> PathBuf {
    let (m, mut splits) = unioma_data::gap::generate(&unioma_data::gap::GapConfig {
        samples: 200,
        ..Default::default()
    })
    .unwrap();
    let mut next = 0i64;
    for s in splits.values_mut() {
        let ids = ndarray::Array1::from_iter(next..next + s.n as i64);
        next += s.n as i64;
        s.targets
            .insert("instance".into(), unioma_data::TargetData::Labels(ids));
    }
    let path = dir.join("single");
    unioma_data::write_dataset(&path, &m, &splits).unwrap();
    path
}

#[test]
fn pair_discrimination_on_single_sample_groups_is_undefined_not_100_percent() {
    let dir = tempfile::tempdir().unwrap();
    let data = single_sample_groups(dir.path());
    let path = dir.path().join("single.toml");
    std::fs::write(
        &path,
        format!(
            r#"
name = "single"
seeds = 1
methods = ["pairwise", "pairwise+gw"]
[train]
optim = {{ epochs = 1, batch_size = 32 }}
structure = {{ series_kernel = "rbf" }}
[[datasets]]
name = "single"
set = ["data.dir={}"]
"#,
            data.display()
        ),
    )
    .unwrap();
    let cells = ExperimentSpec::load(&path)
        .unwrap()
        .cells(None, &[])
        .unwrap();
    let out = dir.path().join("out");
    run_cells(&cells, &out, 2, None, &|_: &str| {}).unwrap();
    for c in &cells {
        let r: EvalReport =
            serde_json::from_str(&std::fs::read_to_string(c.dir(&out).join("eval.json")).unwrap())
                .unwrap();
        assert!(
            r.pair_discrimination.is_empty(),
            "{:?}",
            r.pair_discrimination
        );
        assert!(r
            .per_modality
            .values()
            .all(|p| p.pair_discrimination.is_empty()));
        assert!(r
            .few_label
            .values()
            .all(|p| p.pair_discrimination.is_empty()));
        let why = &r.undefined_pairs["instance"];
        assert!(why.contains("has two samples"), "{why}");
        let v = r.validation.as_ref().unwrap();
        assert!(v.pair_discrimination.is_empty() && v.undefined_pairs.contains_key("instance"));
        // Retrieval stays defined: each sample's counterpart is the one relevant item.
        assert!(!r.retrieval.is_empty() && r.retrieval.iter().all(|x| x.map.is_finite()));
        assert!(summary_text(&r).contains("instance pairs: undefined"));
    }
    let w = report(&out, &out.join("report"), "single").unwrap();
    let md = std::fs::read_to_string(&w.markdown).unwrap();
    assert!(
        headers(&md).iter().all(|h| !h.contains("instance pairs")),
        "{md}"
    );
    assert_eq!(
        md.matches("Skipped `instance pairs %` in every table: undefined")
            .count(),
        1,
        "{md}"
    );
    assert!(!csv_metrics(&w.csv).iter().any(|m| m.contains("pairs")));
}
