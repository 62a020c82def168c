//! A tiny experiment end to end: interrupted and resumed grids, shards, report files.

use std::path::Path;

use unioma_experiments::grid::{finished, run_cells, shard, ExperimentSpec};
use unioma_experiments::report::report;

const SPEC: &str = r#"
name = "tiny"
seeds = 2
methods = ["pairwise", "pairwise+gw"]
[train]
optim = { epochs = 1, batch_size = 32 }
structure = { series_kernel = "rbf" }
[[datasets]]
name = "push"
set = ["data.builtin.samples=400"]
"#;

fn spec(dir: &Path) -> ExperimentSpec {
    let path = dir.join("tiny.toml");
    std::fs::write(&path, SPEC).unwrap();
    ExperimentSpec::load(&path).unwrap()
}

fn decode_png(path: &Path) -> (u32, u32) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert!(buf.iter().any(|&b| b != 255), "{} is blank", path.display());
    (info.width, info.height)
}

#[test]
fn interrupted_grid_completes_without_redoing_cells_and_reports() {
    let dir = tempfile::tempdir().unwrap();
    let spec = spec(dir.path());
    let cells = spec.cells(None, &[]).unwrap();
    assert_eq!(cells.len(), 4);
    let out = dir.path().join("out");
    let quiet = |_: &str| {};

    // "Killed" after one cell, and a second cell left half-done (no eval.json).
    let first = run_cells(&cells, &out, 1, Some(1), &quiet).unwrap();
    assert_eq!((first.ran, first.skipped, first.left), (1, 0, 3));
    let done_dir = cells[0].dir(&out);
    let done_bytes = std::fs::read(done_dir.join("eval.json")).unwrap();
    let done_time = std::fs::metadata(done_dir.join("eval.json"))
        .unwrap()
        .modified()
        .unwrap();
    let broken = cells[1].dir(&out);
    std::fs::create_dir_all(&broken).unwrap();
    std::fs::write(broken.join("log.jsonl"), "{\"kind\":\"step\"").unwrap();

    let second = run_cells(&cells, &out, 2, None, &quiet).unwrap();
    assert_eq!((second.ran, second.skipped, second.left), (3, 1, 0));
    assert_eq!(
        std::fs::read(done_dir.join("eval.json")).unwrap(),
        done_bytes
    );
    assert_eq!(
        std::fs::metadata(done_dir.join("eval.json"))
            .unwrap()
            .modified()
            .unwrap(),
        done_time
    );
    assert!(cells.iter().all(|c| finished(&c.dir(&out)).is_some()));
    let third = run_cells(&cells, &out, 1, None, &quiet).unwrap();
    assert_eq!((third.ran, third.skipped), (0, 4));

    let w = report(&out, &out.join("report"), "tiny").unwrap();
    assert!(w.figures.len() >= 3, "{:?}", w.figures);
    for f in &w.figures {
        let (width, height) = decode_png(f);
        assert_eq!((width, height), (900, 540));
        assert!(f.with_extension("svg").exists());
    }
    // The lambda trajectory of the "+gw" method: one line per modality over the epochs of
    // the cells' log.jsonl, drawn and linked from the page.
    let traj = out
        .join("report")
        .join("lambda-epochs-push-pairwise_gw.png");
    assert!(w.figures.contains(&traj), "{:?}", w.figures);
    assert_eq!(cells[2].method, "pairwise+gw");
    let per_epoch = unioma_experiments::report::lambda_per_epoch(&cells[2].dir(&out));
    assert_eq!(per_epoch.keys().copied().collect::<Vec<_>>(), vec![1]);
    assert_eq!(per_epoch[&1].len(), 3);
    assert!((per_epoch[&1].iter().sum::<f64>() - 1.0).abs() < 1e-9);
    let mut rdr = csv::Reader::from_path(&w.csv).unwrap();
    let mut rows = 0;
    let mut metrics = std::collections::BTreeSet::new();
    for rec in rdr.records() {
        let rec = rec.unwrap();
        metrics.insert(rec[2].to_string());
        for k in 3..6 {
            let v: f64 = rec[k]
                .parse()
                .unwrap_or_else(|_| panic!("cell {} of {:?} is not a number", k, rec));
            assert!(v.is_finite(), "{rec:?}");
        }
        rows += 1;
    }
    assert!(rows >= 2 * 5, "{rows} rows");
    // The GW term's own quantity, each modality alone and the few-label probes are tabled.
    for m in [
        "GW(C*,Kz)",
        "image: contact_next acc %",
        "force: object_next MSE",
        "proprio: GW(C*,Kz)",
        "1% labels: trajectory pairs %",
        "10% labels: contact_next acc %",
    ] {
        assert!(metrics.contains(m), "{m} not in {metrics:?}");
    }
    let md = std::fs::read_to_string(&w.markdown).unwrap();
    assert!(md.contains("(lambda-epochs-push-pairwise_gw.png)"), "{md}");
    // Nothing on this data is degenerate: no column is skipped.
    assert!(!md.contains("Skipped `"), "{md}");
    assert!(
        md.contains("pairwise+gw − pairwise") && md.contains("**"),
        "{md}"
    );
    // Each table (main, few labels, each modality alone) has its paired "+gw − base" row.
    assert!(md.contains("### Few labels") && md.contains("### Each modality alone"));
    assert_eq!(
        md.lines()
            .filter(|l| l.starts_with("| pairwise+gw − pairwise |"))
            .count(),
        3,
        "{md}"
    );
    // A cell without eval.json is not silently left out: it is listed on the page and in
    // the outcome (the CLI prints it as a warning).
    std::fs::remove_file(cells[3].dir(&out).join("eval.json")).unwrap();
    let w = report(&out, &out.join("report-2"), "tiny").unwrap();
    assert_eq!(w.incomplete, vec![cells[3].dir(&out)]);
    let md = std::fs::read_to_string(&w.markdown).unwrap();
    assert!(
        md.contains("## Cells without results") && md.contains("seed-1"),
        "{md}"
    );
}

/// Names that become folders follow the one rule, datasets and methods are unique, and there
/// is at least one seed: refused when the file is read, before any cell folder exists.
#[test]
fn hostile_or_duplicate_names_and_zero_seeds_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    let cases = [
        (
            SPEC.replace("name = \"push\"", "name = \"../../../escaped\""),
            "invalid dataset name",
        ),
        (
            SPEC.replace("name = \"push\"", "name = \"/tmp/abs\""),
            "invalid dataset name",
        ),
        (
            SPEC.replace("name = \"tiny\"", "name = \"/etc\""),
            "invalid experiment name",
        ),
        (
            SPEC.replace("name = \"tiny\"", "name = \"..\""),
            "invalid experiment name",
        ),
        (
            SPEC.replace("\"pairwise+gw\"]", "\"pairwise\"]"),
            "given twice",
        ),
        (
            format!("{SPEC}[[datasets]]\nname = \"push\"\n"),
            "given twice",
        ),
        (SPEC.replace("seeds = 2", "seeds = 0"), "seeds = 0"),
    ];
    for (text, needle) in cases {
        std::fs::write(&path, &text).unwrap();
        let e = ExperimentSpec::load(&path).unwrap_err().to_string();
        assert!(
            e.contains(needle) && e.contains("bad.toml"),
            "{needle}: {e}"
        );
    }
    let spec = spec(dir.path());
    let e = spec.cells(Some(0), &[]).unwrap_err().to_string();
    assert!(e.contains("--seeds") && e.contains("no cells"), "{e}");
    // Accepted names keep every cell folder below the output folder.
    let out = dir.path().join("out");
    for c in spec.cells(None, &[]).unwrap() {
        assert!(c.dir(&out).starts_with(&out));
        assert_eq!(
            c.dir(&out).strip_prefix(&out).unwrap().components().count(),
            3
        );
    }
}

#[test]
fn shards_cover_the_grid_exactly_once_and_typos_fail_early() {
    let dir = tempfile::tempdir().unwrap();
    let spec = spec(dir.path());
    let cells = spec.cells(Some(3), &[]).unwrap();
    assert_eq!(cells.len(), 6);
    let mut seen: Vec<_> = (0..4)
        .flat_map(|i| shard(cells.clone(), (i, 4)))
        .map(|c| c.dir(Path::new("x")))
        .collect();
    seen.sort();
    let mut all: Vec<_> = cells.iter().map(|c| c.dir(Path::new("x"))).collect();
    all.sort();
    assert_eq!(seen, all);
    assert!(unioma_experiments::grid::parse_shard("4/4").is_err());
    let e = spec
        .cells(None, &["optim.epoch=2".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("epoch"), "{e}");
    std::fs::write(
        dir.path().join("bad.toml"),
        SPEC.replace("methods", "method"),
    )
    .unwrap();
    assert!(ExperimentSpec::load(&dir.path().join("bad.toml")).is_err());
}

#[test]
fn cells_side_by_side_keep_their_own_thread_counts_and_typed_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("threads.toml");
    std::fs::write(
        &path,
        r#"
name = "threads"
seeds = 1
methods = ["pairwise+gw"]
[train]
optim = { epochs = 1, batch_size = 32 }
structure = { series_kernel = "rbf" }
[[datasets]]
name = "one"
set = ["data.builtin.samples=200", "optim.threads=1"]
[[datasets]]
name = "two"
set = ["data.builtin.samples=200", "optim.threads=2"]
"#,
    )
    .unwrap();
    let cells = ExperimentSpec::load(&path)
        .unwrap()
        .cells(None, &[])
        .unwrap();
    let out = dir.path().join("out");
    run_cells(&cells, &out, 2, None, &|_: &str| {}).unwrap();
    for (cell, want) in cells.iter().zip([1, 2]) {
        let s: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(cell.dir(&out).join("summary.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(s["threads"], want, "{}: {s}", cell.dataset);
    }

    // A failing cell keeps its cause's type (here: a modality the data lacks).
    let bad = ExperimentSpec::load(&path)
        .unwrap()
        .cells(None, &["data.downsample=sonar".to_string()])
        .unwrap();
    let e = run_cells(&bad, &dir.path().join("bad"), 1, None, &|_: &str| {}).unwrap_err();
    match e {
        unioma_experiments::ExperimentError::Cell { cell, source } => {
            assert!(cell.starts_with("one/pairwise+gw"), "{cell}");
            assert!(
                matches!(*source, unioma_experiments::ExperimentError::Train(_)),
                "{source:?}"
            );
        }
        other => panic!("expected a cell error, got {other:?}"),
    }
}

#[test]
fn finished_cells_of_another_spec_are_refused_and_a_report_without_its_digest_reruns() {
    let dir = tempfile::tempdir().unwrap();
    let spec = spec(dir.path());
    let cells = spec.cells(Some(1), &[]).unwrap();
    let out = dir.path().join("out");
    let quiet = |_: &str| {};
    run_cells(&cells[..1], &out, 1, None, &quiet).unwrap();
    // The same cell with another learning rate: its finished run is not this cell's.
    let changed = spec.cells(Some(1), &["optim.lr=0.5".into()]).unwrap();
    let e = run_cells(&changed[..1], &out, 1, None, &quiet)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("optim.lr = 0.001") && e.contains("0.5 now") && e.contains("another --out"),
        "{e}"
    );
    // A sweep added over the same (dataset, method) folder.
    let mut swept = SPEC.to_string();
    swept.push_str("[sweep]\n\"objective.alpha\" = [0.1, 1.0]\n[select]\nmetric = \"val_loss\"\n");
    let path = dir.path().join("swept.toml");
    std::fs::write(&path, swept).unwrap();
    let with_sweep = ExperimentSpec::load(&path)
        .unwrap()
        .cells(Some(1), &[])
        .unwrap();
    let e = run_cells(&with_sweep, &out, 1, None, &quiet)
        .unwrap_err()
        .to_string();
    assert!(e.contains("without a [sweep]"), "{e}");
    // A report whose digest was removed is not finished: the cell is trained again.
    let report = cells[0].dir(&out).join("eval.json");
    std::fs::remove_file(report.with_file_name("eval.json.crc32")).unwrap();
    assert!(finished(&cells[0].dir(&out)).is_none());
    let again = run_cells(&cells[..1], &out, 1, None, &quiet).unwrap();
    assert_eq!((again.ran, again.skipped), (1, 0));
    assert!(finished(&cells[0].dir(&out)).is_some());
}
