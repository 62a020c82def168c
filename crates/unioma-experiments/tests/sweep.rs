//! Sweeps: cells per sweep point, selection on validation only (test scores poisoned without
//! changing the choice), the trade-off figure, and bad sweeps refused before any cell runs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use unioma_experiments::evaluate::EvalReport;
use unioma_experiments::grid::{run_cells, shard, slurm_script, ExperimentSpec};
use unioma_experiments::report::{collect, report};
use unioma_experiments::sweep::{select, Metric, ValCell};

fn gap_data(dir: &Path) -> PathBuf {
    let path = dir.join("gap");
    let (m, s) = unioma_data::gap::generate(&unioma_data::gap::GapConfig {
        samples: 200,
        noise_modality: true,
        ..Default::default()
    })
    .unwrap();
    unioma_data::write_dataset(&path, &m, &s).unwrap();
    path
}

fn spec(dir: &Path, data: &Path, tail: &str) -> ExperimentSpec {
    let text = format!(
        r#"
name = "sweep"
seeds = 2
methods = ["pairwise", "pairwise+gw"]
[train]
optim = {{ epochs = 1, batch_size = 32 }}
structure = {{ series_kernel = "rbf" }}
[[datasets]]
name = "gap"
set = ["data.dir={}"]
{tail}
"#,
        data.display()
    );
    let path = dir.join("sweep.toml");
    std::fs::write(&path, text).unwrap();
    ExperimentSpec::load(&path).unwrap()
}

const SWEEP: &str =
    "[sweep]\n\"objective.alpha\" = [1, 100]\n[select]\nmetric = \"probe:cluster\"\n";

/// The selection table of a report page (its lines that start with `| gap |`).
fn selection_lines(md: &str) -> Vec<String> {
    md.lines()
        .filter(|l| l.starts_with("| gap |"))
        .map(String::from)
        .collect()
}

fn rewrite(out: &Path, f: impl Fn(&mut EvalReport)) {
    for found in collect(out).unwrap() {
        let mut r = found.report.clone();
        f(&mut r);
        unioma_experiments::evaluate::write_report(Path::new(&found.report.run), &r).unwrap();
    }
}

fn selected(out: &Path, metric: &Metric) -> Vec<(String, BTreeMap<String, String>)> {
    let found = collect(out).unwrap();
    let cells: Vec<ValCell> = found
        .iter()
        .map(|f| ValCell {
            dataset: &f.dataset,
            method: &f.report.method,
            point: &f.report.sweep,
            seed: f.report.seed,
            val: f.report.validation.as_ref().unwrap(),
        })
        .collect();
    let order: Vec<BTreeMap<String, String>> = ["1", "100"]
        .iter()
        .map(|v| [("objective.alpha".to_string(), v.to_string())].into())
        .collect();
    select(&cells, metric, &order)
        .unwrap()
        .into_iter()
        .map(|s| (s.method, s.point))
        .collect()
}

#[test]
fn sweep_cells_select_on_validation_only_and_report_the_tradeoff() {
    let dir = tempfile::tempdir().unwrap();
    let data = gap_data(dir.path());
    let spec = spec(dir.path(), &data, SWEEP);
    let cells = spec.cells(None, &[]).unwrap();
    assert_eq!(cells.len(), 8, "2 methods x 2 alphas x 2 seeds");
    let out = dir.path().join("out");
    assert_eq!(
        cells[0].dir(&out),
        out.join("gap/pairwise/objective.alpha=1/seed-0")
    );
    assert_eq!(
        cells[7].dir(&out),
        out.join("gap/pairwise_plus_gw/objective.alpha=100/seed-1")
    );
    assert_eq!(cells[2].config.objective.alpha, 100.0);
    // Shards and the Slurm array cover the sweep cells like any other.
    let mut seen: Vec<PathBuf> = (0..3)
        .flat_map(|i| shard(cells.clone(), (i, 3)))
        .map(|c| c.dir(&out))
        .collect();
    seen.sort();
    let mut all: Vec<PathBuf> = cells.iter().map(|c| c.dir(&out)).collect();
    all.sort();
    assert_eq!(seen, all);
    assert!(slurm_script(&unioma_experiments::grid::SlurmJob {
        binary: Path::new("/usr/bin/unioma"),
        file: Path::new("s.toml"),
        out: &out,
        cells: cells.len(),
        seeds: None,
        sets: &[],
        memory_budget: 1 << 30,
    })
    .unwrap()
    .contains("--array=0-7"));

    spec.plan().unwrap().unwrap().write(&out).unwrap();
    run_cells(&cells, &out, 2, None, &|_: &str| {}).unwrap();
    for c in &cells {
        let r: EvalReport =
            serde_json::from_str(&std::fs::read_to_string(c.dir(&out).join("eval.json")).unwrap())
                .unwrap();
        assert_eq!(r.sweep, c.sweep);
        let v = r.validation.as_ref().expect("validation scores");
        assert!(v.loss.is_finite() && v.classification.contains_key("cluster"));
        assert_eq!(v.structure.len(), 4);
        assert_eq!(r.split, "test");
    }
    let w = report(&out, &out.join("report"), "sweep").unwrap();
    let md = std::fs::read_to_string(&w.markdown).unwrap();
    assert!(
        md.contains("Selection on validation") && md.contains("probe:cluster"),
        "{md}"
    );
    assert!(md.contains("pairwise+gw − pairwise"), "{md}");
    let lines = selection_lines(&md);
    assert_eq!(lines.len(), 2, "{md}");
    let fig = out.join("report/tradeoff-gap.png");
    assert!(w.figures.contains(&fig), "{:?}", w.figures);
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&fig).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    reader.next_frame(&mut buf).unwrap();
    assert!(buf.iter().any(|&b| b != 255));
    assert!(fig.with_extension("svg").exists());
    // The main table holds only the selected cells: 2 seeds per method.
    assert!(md.contains("up to 2 seeds"), "{md}");

    let metric = Metric::Probe("cluster".into());
    let before = selected(&out, &metric);
    // Poison every test score so that the other point would win on test: selection and the
    // selection table stay the same.
    rewrite(&out, |r| {
        let good = r.sweep["objective.alpha"]
            != before.iter().find(|s| s.0 == r.method).unwrap().1["objective.alpha"];
        let v = if good { 1e6 } else { -1e6 };
        for a in r.classification.values_mut() {
            *a = v;
        }
        for a in r.pair_discrimination.values_mut() {
            *a = v;
        }
        for a in &mut r.retrieval {
            a.map = v;
        }
        for s in &mut r.structure {
            s.gw = -v;
        }
    });
    assert_eq!(selected(&out, &metric), before);
    let w2 = report(&out, &out.join("report-poisoned"), "sweep").unwrap();
    let md2 = std::fs::read_to_string(&w2.markdown).unwrap();
    assert_eq!(selection_lines(&md2), lines);
    assert!(
        md2.contains("1000000"),
        "the poisoned test scores are what the tables show"
    );

    // Validation scores do move the choice: make each point the best in turn.
    for want in ["1", "100"] {
        rewrite(&out, |r| {
            let v = r.validation.as_mut().unwrap();
            let acc = if r.sweep["objective.alpha"] == want {
                99.0
            } else {
                1.0
            };
            v.classification.insert("cluster".into(), acc);
        });
        for (_, point) in selected(&out, &metric) {
            assert_eq!(point["objective.alpha"], want);
        }
    }
}

#[test]
fn bad_sweeps_fail_before_any_cell_and_grids_without_one_are_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let data = gap_data(dir.path());
    for (tail, needle) in [
        ("[sweep]\n\"objective.alpah\" = [1, 10]\n", "alpah"),
        ("[sweep]\n\"objective.alpha\" = []\n", "empty"),
        (
            "[sweep]\n\"objective.alpha\" = [1]\n[select]\nmetric = \"probe:contact_next\"\n",
            "contact_next",
        ),
        (
            "[sweep]\n\"objective.alpha\" = [1]\n[select]\nmetric = \"test_map\"\n",
            "test_map",
        ),
        ("[select]\nmetric = \"val_loss\"\n", "needs a [sweep]"),
    ] {
        let spec = spec(dir.path(), &data, tail);
        let e = spec.cells(None, &[]).unwrap_err().to_string();
        assert!(e.contains(needle), "{tail}: {e}");
    }
    // The built-in data has no `cluster` target.
    let path = dir.path().join("builtin.toml");
    std::fs::write(
        &path,
        "name = \"b\"\nmethods = [\"pairwise\"]\n[[datasets]]\nname = \"push\"\n[sweep]\n\"objective.alpha\" = [1]\n[select]\nmetric = \"probe:cluster\"\n",
    )
    .unwrap();
    let e = ExperimentSpec::load(&path)
        .unwrap()
        .cells(None, &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("probe:cluster") && e.contains("push") && e.contains("contact_next"),
        "{e}"
    );
    // retrieval_map and the default val_loss are fine on it; without a sweep nothing changes.
    std::fs::write(
        &path,
        "name = \"b\"\nmethods = [\"pairwise\"]\n[[datasets]]\nname = \"push\"\n",
    )
    .unwrap();
    let plain = ExperimentSpec::load(&path).unwrap();
    assert!(plain.plan().unwrap().is_none());
    let cells = plain.cells(Some(1), &[]).unwrap();
    assert_eq!(
        cells[0].dir(Path::new("x")),
        Path::new("x/push/pairwise/seed-0")
    );
    assert!(cells[0].sweep.is_empty());
    assert!(!dir.path().join("out").exists());
}

#[test]
fn validation_loss_is_the_epoch_the_run_ends_with_under_early_stopping() {
    let dir = tempfile::tempdir().unwrap();
    let data = gap_data(dir.path());
    let spec = spec(dir.path(), &data, "[sweep]\n\"optim.patience\" = [3]\n");
    let cells = spec
        .cells(
            Some(1),
            &[
                "optim.epochs=8".into(),
                // No later epoch can beat the first by 1e9: the run keeps the first epoch's
                // weights and stops after 1 + patience epochs.
                "optim.min_delta=1e9".into(),
                "optim.schedule=constant".into(),
                "objective.name=pairwise".into(),
            ],
        )
        .unwrap();
    let out = dir.path().join("out");
    run_cells(&cells[..1], &out, 1, None, &|_: &str| {}).unwrap();
    let cell = cells[0].dir(&out);
    let r: EvalReport =
        serde_json::from_str(&std::fs::read_to_string(cell.join("eval.json")).unwrap()).unwrap();
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(cell.join("summary.json")).unwrap()).unwrap();
    let losses: Vec<f64> = s["epochs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["val_contrastive"].as_f64().unwrap())
        .collect();
    assert_eq!(losses.len(), 4, "{losses:?}");
    // The run ends with weights older than its last epoch, and reports their loss.
    assert_ne!(losses[0], losses[3], "{losses:?}");
    assert_eq!(r.validation.unwrap().loss, losses[0], "{losses:?}");
}
