//! Tables and figures from the finished cells of an experiment folder: methods x tasks with
//! mean ± std over seeds (best per column in bold), each "+GW" against its base (mean
//! difference and a paired t-test over seeds), Markdown and CSV; plots of lambda, time per
//! epoch against M, structure before/after and the method comparison.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use statrs::distribution::{ContinuousCDF, StudentsT};
use unioma_train::objectives::Registry;

use crate::evaluate::{EvalReport, ProbeScores, RegressionScore, FEW_LABEL_FRACTIONS};
use crate::plots::{grouped_bars, lines, tradeoff, BarSeries, Curve, LineSeries, Panel};
use crate::{ExperimentError, Result};

/// One finished cell found under the folder.
#[derive(Debug, Clone)]
pub struct Found {
    /// Dataset (the first folder level).
    pub dataset: String,
    /// The report.
    pub report: EvalReport,
    /// The cell's run folder (where `eval.json`, `log.jsonl` and `summary.json` are).
    pub dir: PathBuf,
}

/// Every `eval.json` under `dir` (dataset / method / seed-k).
pub fn collect(dir: &Path) -> Result<Vec<Found>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let entries = std::fs::read_dir(&d).map_err(|e| ExperimentError::io(&d, "reading", e))?;
        let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        paths.sort();
        for p in paths {
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().is_some_and(|n| n == "eval.json") {
                let text = std::fs::read_to_string(&p)
                    .map_err(|e| ExperimentError::io(&p, "reading", e))?;
                let report: EvalReport = serde_json::from_str(&text)
                    .map_err(|e| ExperimentError::io(&p, "parsing", e))?;
                let rel = p.strip_prefix(dir).unwrap_or(&p);
                let dataset = rel
                    .components()
                    .next()
                    .map(|c| c.as_os_str().to_string_lossy().into_owned())
                    .unwrap_or_default();
                let dir = p.parent().unwrap_or(dir).to_path_buf();
                out.push(Found {
                    dataset,
                    report,
                    dir,
                });
            }
        }
    }
    out.sort_by(|a, b| {
        (&a.dataset, &a.report.method, a.report.seed).cmp(&(
            &b.dataset,
            &b.report.method,
            b.report.seed,
        ))
    });
    Ok(out)
}

/// Reads one score from a report (`None`: the report lacks it).
type Reader = Box<dyn Fn(&EvalReport) -> Option<f64>>;

/// A task column: its label, whether lower is better, and how to read it from a report.
struct Column {
    label: String,
    lower_better: bool,
    read: Reader,
}

/// The probe maps of one representation in a report: regression, classification, pairs.
type ProbeMaps<'a> = (
    &'a BTreeMap<String, RegressionScore>,
    &'a BTreeMap<String, f64>,
    &'a BTreeMap<String, f64>,
);

/// Which probe scores of a report a group of columns reads.
#[derive(Debug, Clone)]
enum Probes {
    /// The concatenated embeddings (the report's own fields).
    Joint,
    /// One modality's embedding alone.
    Modality(String),
    /// The concatenation fitted on a fraction of the train labels (its key, "1%").
    FewLabel(String),
}

impl Probes {
    fn of<'a>(&self, r: &'a EvalReport) -> Option<ProbeMaps<'a>> {
        let maps = |p: &'a ProbeScores| (&p.regression, &p.classification, &p.pair_discrimination);
        match self {
            Probes::Joint => Some((&r.regression, &r.classification, &r.pair_discrimination)),
            Probes::Modality(m) => r.per_modality.get(m).map(maps),
            Probes::FewLabel(k) => r.few_label.get(k).map(maps),
        }
    }
}

/// One column per regression, class and group target of `probes`, labelled after `prefix`.
fn probe_columns(reports: &[&EvalReport], probes: &Probes, prefix: &str) -> Vec<Column> {
    let keys = |f: fn(ProbeMaps<'_>) -> Vec<String>| -> BTreeSet<String> {
        reports
            .iter()
            .filter_map(|r| probes.of(r))
            .flat_map(f)
            .collect()
    };
    let mut cols = Vec::new();
    for k in keys(|p| p.0.keys().cloned().collect()) {
        let (key, p) = (k.clone(), probes.clone());
        cols.push(Column {
            label: format!("{prefix}{k} MSE"),
            lower_better: true,
            read: Box::new(move |r| p.of(r)?.0.get(&key).map(|v| v.mse)),
        });
    }
    for k in keys(|p| p.1.keys().cloned().collect()) {
        let (key, p) = (k.clone(), probes.clone());
        cols.push(Column {
            label: format!("{prefix}{k} acc %"),
            lower_better: false,
            read: Box::new(move |r| p.of(r)?.1.get(&key).copied()),
        });
    }
    for k in keys(|p| p.2.keys().cloned().collect()) {
        let (key, p) = (k.clone(), probes.clone());
        cols.push(Column {
            label: format!("{prefix}{k} pairs %"),
            lower_better: false,
            read: Box::new(move |r| p.of(r)?.2.get(&key).copied()),
        });
    }
    cols
}

/// The mean over modalities of `GW(C*, K_z)` (`None` for a report from before it).
fn mean_gw_barycenter(r: &EvalReport) -> Option<f64> {
    let v: Vec<f64> = r
        .structure
        .iter()
        .map(|s| s.gw_barycenter)
        .collect::<Option<_>>()?;
    mean_of(v.into_iter())
}

fn columns(reports: &[&EvalReport]) -> Vec<Column> {
    let mut cols = probe_columns(reports, &Probes::Joint, "");
    if reports.iter().any(|r| !r.retrieval.is_empty()) {
        cols.push(Column {
            label: "retrieval mAP".into(),
            lower_better: false,
            read: Box::new(|r| {
                (!r.retrieval.is_empty()).then(|| {
                    r.retrieval.iter().map(|x| x.map).sum::<f64>() / r.retrieval.len() as f64
                })
            }),
        });
    }
    cols.push(Column {
        label: "GW(Kx,Kz)".into(),
        lower_better: true,
        read: Box::new(|r| {
            (!r.structure.is_empty())
                .then(|| r.structure.iter().map(|s| s.gw).sum::<f64>() / r.structure.len() as f64)
        }),
    });
    if reports.iter().any(|r| mean_gw_barycenter(r).is_some()) {
        cols.push(Column {
            label: "GW(C*,Kz)".into(),
            lower_better: true,
            read: Box::new(mean_gw_barycenter),
        });
    }
    cols.push(Column {
        label: "s / epoch".into(),
        lower_better: true,
        read: Box::new(|r| Some(r.seconds_per_epoch)),
    });
    cols
}

/// Modality `m`'s `GW(C*, K_z)` in a report.
fn modality_gw_barycenter(r: &EvalReport, m: &str) -> Option<f64> {
    r.structure
        .iter()
        .find(|s| s.modality == m)
        .and_then(|s| s.gw_barycenter)
}

/// Per modality (run order): its encoder's probes alone and its `GW(C*, K_z)`.
fn per_modality_columns(reports: &[&EvalReport]) -> Vec<Column> {
    let mut mods: Vec<&String> = Vec::new();
    for m in reports.iter().flat_map(|r| &r.modalities) {
        if !mods.contains(&m) {
            mods.push(m);
        }
    }
    let mut cols = Vec::new();
    for m in mods {
        cols.extend(probe_columns(
            reports,
            &Probes::Modality(m.clone()),
            &format!("{m}: "),
        ));
        if reports
            .iter()
            .any(|r| modality_gw_barycenter(r, m).is_some())
        {
            let m = m.clone();
            cols.push(Column {
                label: format!("{m}: GW(C*,Kz)"),
                lower_better: true,
                read: Box::new(move |r| modality_gw_barycenter(r, &m)),
            });
        }
    }
    cols
}

/// The few-label probes, one group of columns per label fraction.
fn few_label_columns(reports: &[&EvalReport]) -> Vec<Column> {
    FEW_LABEL_FRACTIONS
        .iter()
        .flat_map(|(k, _)| {
            probe_columns(
                reports,
                &Probes::FewLabel(k.to_string()),
                &format!("{k} labels: "),
            )
        })
        .collect()
}

/// A figure point at `x`: the mean and standard deviation of `v`; none when `v` is empty.
fn point(x: f64, v: &[f64]) -> Option<(f64, f64, f64)> {
    (!v.is_empty()).then(|| {
        let (mu, sd) = mean_std(v);
        (x, mu, sd)
    })
}

/// Mean and sample standard deviation (NaN for no values, 0 for one).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / n;
    let s = if v.len() > 1 {
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    (m, s)
}

/// Two-sided paired t-test p-value of the differences `d` (NaN with fewer than 2 pairs;
/// 1 or 0 when every difference is equal).
pub fn paired_p(d: &[f64]) -> f64 {
    if d.len() < 2 {
        return f64::NAN;
    }
    let (m, s) = mean_std(d);
    if s == 0.0 {
        return if m == 0.0 { 1.0 } else { 0.0 };
    }
    let t = m / (s / (d.len() as f64).sqrt());
    let dist = StudentsT::new(0.0, 1.0, (d.len() - 1) as f64).expect("valid degrees of freedom");
    2.0 * (1.0 - dist.cdf(t.abs()))
}

fn fmt(x: f64) -> String {
    // No "-0.0000" for differences that round to zero.
    let x = if x.abs() < 5e-5 { 0.0 } else { x };
    if !x.is_finite() {
        "–".into()
    } else if x.abs() >= 100.0 {
        format!("{x:.1}")
    } else if x.abs() >= 1.0 {
        format!("{x:.3}")
    } else {
        format!("{x:.4}")
    }
}

/// The objective `method` names and whether it carries the GW term, by the built-in registry
/// (`unioma`, aliases, any case); an objective from outside it goes by its `+gw` suffix.
fn objective_of(method: &str) -> (String, bool) {
    match Registry::builtin().method(method) {
        Ok(m) => (m.entry.name.to_string(), m.gw),
        Err(_) => match method.strip_suffix("+gw") {
            Some(b) => (b.to_string(), true),
            None => (method.to_string(), false),
        },
    }
}

/// Whether `method` carries the GW term.
fn with_gw(method: &str) -> bool {
    objective_of(method).1
}

/// Each "+gw" method of `methods` with its base among them (`unioma` pairs with `pairwise`,
/// aliases with their objective), in `methods` order.
fn gw_pairs(methods: &[String]) -> Vec<(String, String)> {
    methods
        .iter()
        .filter_map(|m| {
            let (name, gw) = objective_of(m);
            if !gw {
                return None;
            }
            let base = methods
                .iter()
                .find(|b| objective_of(b) == (name.clone(), false))?;
            Some((m.clone(), base.clone()))
        })
        .collect()
}

/// One table of `cols` into `md` and `csv`: methods × columns, `mean ± std` over seeds with
/// the best per column in bold, and below it each "+gw" method minus its base, paired by seed
/// (mean difference and paired t-test). Every table of the page is drawn by this.
fn write_table(
    md: &mut String,
    csv: &mut csv::Writer<Vec<u8>>,
    ds: &str,
    cols: &[Column],
    methods: &[String],
    reports: &[&EvalReport],
) {
    let by_method = |m: &str| -> Vec<&EvalReport> {
        reports.iter().copied().filter(|r| r.method == m).collect()
    };
    let _ = write!(
        md,
        "\n| method | {} |\n| --- |{}\n",
        cols.iter()
            .map(|c| format!("{} {}", c.label, if c.lower_better { "↓" } else { "↑" }))
            .collect::<Vec<_>>()
            .join(" | "),
        " --- |".repeat(cols.len())
    );
    let stats: Vec<Vec<(f64, f64, usize)>> = methods
        .iter()
        .map(|m| {
            cols.iter()
                .map(|c| {
                    let v: Vec<f64> = by_method(m).iter().filter_map(|r| (c.read)(r)).collect();
                    let (mu, sd) = mean_std(&v);
                    (mu, sd, v.len())
                })
                .collect()
        })
        .collect();
    for (mi, m) in methods.iter().enumerate() {
        let mut row = format!("| {m} |");
        for (ci, c) in cols.iter().enumerate() {
            let (mu, sd, n) = stats[mi][ci];
            let best = stats
                .iter()
                .map(|s| s[ci].0)
                .filter(|v| v.is_finite())
                .fold(None, |b: Option<f64>, v| {
                    Some(match b {
                        None => v,
                        Some(b) if c.lower_better => b.min(v),
                        Some(b) => b.max(v),
                    })
                });
            let cell = if n == 0 {
                "–".to_string()
            } else {
                format!("{} ± {}", fmt(mu), fmt(sd))
            };
            let bold = best == Some(mu) && methods.len() > 1 && n > 0;
            let _ = write!(
                row,
                " {} |",
                if bold { format!("**{cell}**") } else { cell }
            );
            csv.write_record([
                ds,
                m.as_str(),
                c.label.as_str(),
                &mu.to_string(),
                &sd.to_string(),
                &n.to_string(),
            ])
            .expect("in memory");
        }
        md.push_str(&row);
        md.push('\n');
    }
    // "+GW" against its base, paired by seed.
    let mut paired = String::new();
    for (m, base) in gw_pairs(methods) {
        let (m, base) = (m.as_str(), base.as_str());
        let mut row = format!("| {m} − {base} |");
        for c in cols {
            let b: BTreeMap<u64, f64> = by_method(base)
                .iter()
                .filter_map(|r| (c.read)(r).map(|v| (r.seed, v)))
                .collect();
            let d: Vec<f64> = by_method(m)
                .iter()
                .filter_map(|r| Some((c.read)(r)? - b.get(&r.seed)?))
                .collect();
            let (mu, _) = mean_std(&d);
            let p = paired_p(&d);
            let _ = write!(
                row,
                " {}{} (p {}) |",
                if mu.is_finite() && mu >= 0.0 { "+" } else { "" },
                fmt(mu),
                if p.is_finite() {
                    format!("{p:.3}")
                } else {
                    "–".into()
                }
            );
        }
        paired.push_str(&row);
        paired.push('\n');
    }
    if !paired.is_empty() {
        let _ = write!(md, "\nPaired by seed, each \"+gw\" minus its base (two-sided paired t-test):\n\n| difference | {} |\n| --- |{}\n{paired}", cols.iter().map(|c| c.label.clone()).collect::<Vec<_>>().join(" | "), " --- |".repeat(cols.len()));
    }
}

/// What [`report`] wrote.
#[derive(Debug, Clone, Default)]
pub struct Written {
    /// The Markdown page.
    pub markdown: PathBuf,
    /// The CSV table.
    pub csv: PathBuf,
    /// PNG figures (each with an SVG twin).
    pub figures: Vec<PathBuf>,
    /// Cell folders without an `eval.json` (unfinished or failed): left out of the tables and
    /// listed on the page.
    pub incomplete: Vec<PathBuf>,
}

/// Cell folders (`seed-*`) under `dir` that have no `eval.json`, sorted.
pub fn incomplete(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let entries = std::fs::read_dir(&d).map_err(|e| ExperimentError::io(&d, "reading", e))?;
        for p in entries.filter_map(|e| e.ok().map(|e| e.path())) {
            if !p.is_dir() {
                continue;
            }
            let is_cell = p
                .file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("seed-"));
            if is_cell {
                if !p.join("eval.json").is_file() {
                    out.push(p);
                }
            } else {
                stack.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}

fn methods_of(found: &[&Found]) -> Vec<String> {
    let mut seen = Vec::new();
    for f in found {
        if !seen.contains(&f.report.method) {
            seen.push(f.report.method.clone());
        }
    }
    seen
}

/// Writes `results.md`, `results.csv` and the figures of the cells under `dir` into `out`.
pub fn report(dir: &Path, out: &Path, title: &str) -> Result<Written> {
    let found = collect(dir)?;
    let missing = incomplete(dir)?;
    if found.is_empty() {
        return Err(ExperimentError::spec(
            dir.display().to_string(),
            format!(
                "no finished cells (eval.json) under this folder{}",
                if missing.is_empty() {
                    String::new()
                } else {
                    format!(" ({} cell folders without one)", missing.len())
                }
            ),
        ));
    }
    std::fs::create_dir_all(out).map_err(|e| ExperimentError::io(out, "creating", e))?;
    // A sweep: select per (dataset, method) on validation, then report the selected cells.
    let (found, sweep_md, sweep_figures) = if found.iter().any(|f| !f.report.sweep.is_empty()) {
        sweep_section(dir, out, found)?
    } else {
        (found, String::new(), Vec::new())
    };
    let datasets: Vec<String> = found
        .iter()
        .map(|f| f.dataset.clone())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let mut md = format!("# {title}\n\nMean ± std over seeds on the test split; **bold** = best per column. MSE is on targets standardised with train statistics; accuracies in %; GW(Kx,Kz) is the mean over modalities of the exact GW between input and embedding kernels of test batches, GW(C*,Kz) the same against the lambda-weighted barycenter C* of the input kernels (what the GW term minimises).\n");
    md.push_str(&sweep_md);
    let mut csv = csv::Writer::from_writer(Vec::new());
    csv.write_record(["dataset", "method", "metric", "mean", "std", "seeds"])
        .expect("in memory");
    let mut written = Written {
        figures: sweep_figures,
        ..Written::default()
    };
    for ds in &datasets {
        let cells: Vec<&Found> = found.iter().filter(|f| &f.dataset == ds).collect();
        let reports: Vec<&EvalReport> = cells.iter().map(|f| &f.report).collect();
        let cols = columns(&reports);
        let methods = methods_of(&cells);
        let by_method = |m: &str| -> Vec<&EvalReport> {
            reports.iter().copied().filter(|r| r.method == m).collect()
        };
        let n_seeds = methods
            .iter()
            .map(|m| by_method(m).len())
            .max()
            .unwrap_or(0);
        let _ = write!(
            md,
            "\n## {ds}\n\n{} methods, up to {n_seeds} seeds.\n",
            methods.len()
        );
        write_table(&mut md, &mut csv, ds, &cols, &methods, &reports);
        let few = few_label_columns(&reports);
        if !few.is_empty() {
            md.push_str("\n### Few labels\n\nThe probes of the concatenation fitted on 1 % and 10 % of the train labels (a subsample drawn from the run's seed, stratified by class; pair discrimination: of the train pairs, by same / different); penalty chosen on the whole val split, scores on test.\n");
            write_table(&mut md, &mut csv, ds, &few, &methods, &reports);
        }
        let per = per_modality_columns(&reports);
        if !per.is_empty() {
            md.push_str("\n### Each modality alone\n\nThe same probes on one modality's frozen embedding at a time (not the concatenation), and that modality's GW(C*,Kz).\n");
            write_table(&mut md, &mut csv, ds, &per, &methods, &reports);
        }
        // Lambda of the methods that learn it.
        let gw_methods: Vec<&String> = methods.iter().filter(|m| with_gw(m)).collect();
        if !gw_methods.is_empty() {
            let mods = reports[0].modalities.clone();
            let series: Vec<BarSeries> = gw_methods
                .iter()
                .map(|m| BarSeries {
                    name: m.to_string(),
                    values: (0..mods.len())
                        .map(|k| {
                            mean_std(
                                &by_method(m)
                                    .iter()
                                    .filter_map(|r| r.lambda.get(k).copied())
                                    .collect::<Vec<_>>(),
                            )
                        })
                        .collect(),
                })
                .collect();
            let stem = format!("lambda-{ds}");
            grouped_bars(
                out,
                &stem,
                &format!("Learned modality weights λ ({ds})"),
                "λ (softmax weight)",
                &mods,
                &series,
            )?;
            let _ = write!(md, "\n![λ per modality]({stem}.png)\n");
            let mut lam = String::from("\nLearned λ (mean over seeds): ");
            for s in &series {
                let v: Vec<String> = mods
                    .iter()
                    .zip(&s.values)
                    .map(|(m, v)| format!("{m} {:.3}", v.0))
                    .collect();
                let _ = write!(lam, "{}: {}; ", s.name, v.join(", "));
            }
            md.push_str(lam.trim_end_matches("; "));
            md.push('\n');
            written.figures.push(out.join(format!("{stem}.png")));
            // Lambda over epochs (log.jsonl epoch lines), mean over seeds, per "+gw" method.
            for m in &gw_methods {
                let runs: Vec<BTreeMap<usize, Vec<f64>>> = cells
                    .iter()
                    .filter(|f| &f.report.method == *m)
                    .map(|f| lambda_per_epoch(&f.dir))
                    .filter(|t| !t.is_empty())
                    .collect();
                if runs.is_empty() {
                    continue;
                }
                let epochs: BTreeSet<usize> = runs.iter().flat_map(|t| t.keys().copied()).collect();
                let series: Vec<LineSeries> = mods
                    .iter()
                    .enumerate()
                    .map(|(k, name)| LineSeries {
                        name: name.clone(),
                        points: epochs
                            .iter()
                            .filter_map(|&e| {
                                let v: Vec<f64> = runs
                                    .iter()
                                    .filter_map(|t| t.get(&e).and_then(|l| l.get(k)).copied())
                                    .collect();
                                point(e as f64, &v)
                            })
                            .collect(),
                    })
                    .collect();
                let stem = format!("lambda-epochs-{ds}-{}", m.replace('+', "_"));
                lines(
                    out,
                    &stem,
                    &format!(
                        "λ per epoch ({ds}, {m}; mean ± std over {} seeds)",
                        runs.len()
                    ),
                    "epoch",
                    "λ (softmax weight)",
                    &series,
                )?;
                let _ = write!(md, "\n![λ per epoch, {m}]({stem}.png)\n");
                written.figures.push(out.join(format!("{stem}.png")));
            }
            // Structure before/after: each +gw method against its base, per modality.
            for (m, base) in gw_pairs(&methods) {
                let (m, base) = (&m, base.as_str());
                let per = |meth: &str| -> Vec<(f64, f64)> {
                    (0..mods.len())
                        .map(|k| {
                            mean_std(
                                &by_method(meth)
                                    .iter()
                                    .filter_map(|r| r.structure.get(k).map(|s| s.gw))
                                    .collect::<Vec<_>>(),
                            )
                        })
                        .collect()
                };
                let stem = format!("structure-{ds}-{}", base.replace('+', "_"));
                grouped_bars(
                    out,
                    &stem,
                    &format!("GW(K_x, K_z) on test batches ({ds}): {base} vs {m}"),
                    "GW(K_x, K_z) (lower = closer structure)",
                    &mods,
                    &[
                        BarSeries {
                            name: base.to_string(),
                            values: per(base),
                        },
                        BarSeries {
                            name: m.to_string(),
                            values: per(m),
                        },
                    ],
                )?;
                let _ = write!(md, "\n![structure before/after]({stem}.png)\n");
                written.figures.push(out.join(format!("{stem}.png")));
            }
        }
    }
    // Method comparison across datasets on the first column every dataset has.
    let all_reports: Vec<&EvalReport> = found.iter().map(|f| &f.report).collect();
    let cols = columns(&all_reports);
    if let Some(c) = cols.first() {
        let methods = methods_of(&found.iter().collect::<Vec<_>>());
        let series: Vec<BarSeries> = methods
            .iter()
            .map(|m| BarSeries {
                name: m.clone(),
                values: datasets
                    .iter()
                    .map(|ds| {
                        mean_std(
                            &found
                                .iter()
                                .filter(|f| &f.dataset == ds && &f.report.method == m)
                                .filter_map(|f| (c.read)(&f.report))
                                .collect::<Vec<_>>(),
                        )
                    })
                    .collect(),
            })
            .collect();
        grouped_bars(
            out,
            "methods",
            &format!("{} by method", c.label),
            &c.label,
            &datasets,
            &series,
        )?;
        let _ = write!(md, "\n## Methods side by side\n\n![methods](methods.png)\n");
        written.figures.push(out.join("methods.png"));
    }
    // Time per epoch against the number of modalities, when the grid varies M.
    let ms: BTreeSet<usize> = found.iter().map(|f| f.report.modalities.len()).collect();
    if ms.len() >= 2 {
        let methods = methods_of(&found.iter().collect::<Vec<_>>());
        let series: Vec<LineSeries> = methods
            .iter()
            .map(|m| LineSeries {
                name: m.clone(),
                points: ms
                    .iter()
                    .filter_map(|&k| {
                        let v: Vec<f64> = found
                            .iter()
                            .filter(|f| &f.report.method == m && f.report.modalities.len() == k)
                            .map(|f| f.report.seconds_per_epoch)
                            .collect();
                        point(k as f64, &v)
                    })
                    .collect(),
            })
            .collect();
        lines(
            out,
            "time-per-epoch",
            "Training time per epoch against the number of modalities",
            "modalities M",
            "seconds per epoch",
            &series,
        )?;
        let _ = write!(md, "\n## Scalability\n\n![time per epoch](time-per-epoch.png)\n\n| method | {} |\n| --- |{}\n", ms.iter().map(|m| format!("M = {m}")).collect::<Vec<_>>().join(" | "), " --- |".repeat(ms.len()));
        for s in &series {
            let cells: Vec<String> = ms
                .iter()
                .map(|&k| {
                    s.points
                        .iter()
                        .find(|p| p.0 as usize == k)
                        .map_or("–".into(), |p| format!("{:.2} ± {:.2} s", p.1, p.2))
                })
                .collect();
            let _ = writeln!(md, "| {} | {} |", s.name, cells.join(" | "));
        }
        written.figures.push(out.join("time-per-epoch.png"));
    }
    if !missing.is_empty() {
        let _ = write!(
            md,
            "\n## Cells without results\n\n{} cell folders have no `eval.json` (unfinished or failed) and are not in the tables above:\n\n",
            missing.len()
        );
        for p in &missing {
            let rel = p.strip_prefix(dir).unwrap_or(p);
            let _ = writeln!(md, "- `{}`", rel.display());
        }
    }
    written.incomplete = missing;
    let md_path = out.join("results.md");
    let csv_path = out.join("results.csv");
    unioma_io::write_atomic(&md_path, md.as_bytes())?;
    let bytes = csv
        .into_inner()
        .map_err(|e| ExperimentError::io(&csv_path, "writing", e))?;
    unioma_io::write_atomic(&csv_path, &bytes)?;
    written.markdown = md_path;
    written.csv = csv_path;
    Ok(written)
}

// ---- Sweeps: selection on validation and the trade-off figure (issue 13, item 2) --------

/// Lambda at the end of each epoch of the run in `dir`, from the epoch lines of its
/// `log.jsonl` (a resumed run may repeat an epoch: the last line wins). Empty when the log is
/// missing or has no epoch line with lambda.
pub fn lambda_per_epoch(dir: &Path) -> BTreeMap<usize, Vec<f64>> {
    let mut out = BTreeMap::new();
    let Ok(text) = std::fs::read_to_string(dir.join("log.jsonl")) else {
        return out;
    };
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        if v.get("kind").and_then(|k| k.as_str()) != Some("epoch") {
            continue;
        }
        let (Some(e), Some(lam)) = (
            v.get("epoch").and_then(|e| e.as_u64()),
            v.get("lambda").and_then(|l| l.as_array()),
        ) else {
            continue;
        };
        let lam: Option<Vec<f64>> = lam.iter().map(|x| x.as_f64()).collect();
        if let Some(lam) = lam {
            out.insert(e as usize, lam);
        }
    }
    out
}

fn mean_of(v: impl Iterator<Item = f64>) -> Option<f64> {
    let v: Vec<f64> = v.collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Selects per (dataset, method) on the cells' validation scores with the rule of
/// `dir/sweep.json` (`val_loss` without one), draws a trade-off figure per dataset, and returns
/// the selected cells, the Markdown section and the figures.
fn sweep_section(
    dir: &Path,
    out: &Path,
    found: Vec<Found>,
) -> Result<(Vec<Found>, String, Vec<PathBuf>)> {
    use crate::sweep::{select, Metric, Plan, ValCell};
    let plan = Plan::read(dir)?;
    let metric = Metric::parse(
        plan.as_ref().map_or("val_loss", |p| p.metric.as_str()),
        &dir.join(crate::sweep::PLAN_FILE).display().to_string(),
    )?;
    // Sweep order: the plan's product order, else the points as found (sorted).
    let mut order: Vec<BTreeMap<String, String>> = vec![BTreeMap::new()];
    if let Some(p) = &plan {
        for (k, vals) in &p.sweep {
            order = order
                .into_iter()
                .flat_map(|pt| {
                    vals.iter().map(move |v| {
                        let mut q = pt.clone();
                        q.insert(k.clone(), v.clone());
                        q
                    })
                })
                .collect();
        }
    } else {
        order = found
            .iter()
            .map(|f| f.report.sweep.clone())
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
    }
    let mut cells = Vec::new();
    for f in &found {
        let val = f.report.validation.as_ref().ok_or_else(|| {
            ExperimentError::spec(
                f.report.run.clone(),
                "a sweep cell without validation scores (an eval.json from before sweeps): delete it and run the grid again",
            )
        })?;
        // Selection sees the validation block only.
        cells.push(ValCell {
            dataset: &f.dataset,
            method: &f.report.method,
            point: &f.report.sweep,
            seed: f.report.seed,
            val,
        });
    }
    let selections = select(&cells, &metric, &order)?;
    let lower = selections.first().is_some_and(|s| s.lower_better);
    let chosen = |f: &Found| {
        selections.iter().any(|s| {
            s.dataset == f.dataset && s.method == f.report.method && s.point == f.report.sweep
        })
    };
    let label = |p: &BTreeMap<String, String>| crate::sweep::folder(p).unwrap_or_default();
    let mut md = format!(
        "
## Selection on validation

Each (dataset, method) takes the sweep point with the best mean over seeds of `{}` on the **val** split ({} is better; the first point in sweep order on ties); the test split is never read for it. The tables below are the test scores at the selected point; each \"+gw − base\" pairs the \"+gw\" method at its selected point with its base at the base's.

| dataset | method | selected | validation mean (seeds) at each point |
| --- | --- | --- | --- |
",
        metric.name(),
        if lower { "lower" } else { "higher" }
    );
    for s in &selections {
        let pts: Vec<String> = s
            .candidates
            .iter()
            .map(|(p, m, n)| {
                let c = format!("{}: {} ({n})", label(p), fmt(*m));
                if *p == s.point {
                    format!("**{c}**")
                } else {
                    c
                }
            })
            .collect();
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} |",
            s.dataset,
            s.method,
            label(&s.point),
            pts.join(" · ")
        );
    }
    // The trade-off figure: one numeric swept key.
    let mut figures = Vec::new();
    let keys: BTreeSet<&String> = found.iter().flat_map(|f| f.report.sweep.keys()).collect();
    let numeric = |f: &Found| -> Option<f64> {
        f.report
            .sweep
            .values()
            .next()
            .and_then(|v| v.parse::<f64>().ok())
    };
    if keys.len() == 1 && found.iter().all(|f| numeric(f).is_some()) {
        let key = keys.into_iter().next().expect("one key").clone();
        let log_x = found.iter().all(|f| numeric(f).is_some_and(|x| x > 0.0));
        let datasets: BTreeSet<&String> = found.iter().map(|f| &f.dataset).collect();
        for ds in datasets {
            let cells: Vec<&Found> = found.iter().filter(|f| &f.dataset == ds).collect();
            let methods = methods_of(&cells);
            let xs: Vec<f64> = {
                let mut v: Vec<f64> = cells.iter().filter_map(|f| numeric(f)).collect();
                v.sort_by(f64::total_cmp);
                v.dedup();
                v
            };
            // Downstream metric: the selection metric unless it is the loss, else retrieval
            // mAP, else the first probe.
            let downstream = match &metric {
                Metric::ValLoss => {
                    let r = &cells[0].report;
                    if !r.retrieval.is_empty() {
                        Some(Metric::RetrievalMap)
                    } else {
                        r.classification
                            .keys()
                            .chain(r.regression.keys())
                            .chain(r.pair_discrimination.keys())
                            .next()
                            .map(|t| Metric::Probe(t.clone()))
                    }
                }
                m => Some(m.clone()),
            };
            type Read<'a> = &'a dyn Fn(&EvalReport) -> Option<f64>;
            let curve = |m: &str, mi: usize, name: &str, dashed: bool, read: Read| Curve {
                name: format!("{m} ({name})"),
                points: xs
                    .iter()
                    .filter_map(|&x| {
                        let v: Vec<f64> = cells
                            .iter()
                            .filter(|f| f.report.method == m && numeric(f) == Some(x))
                            .filter_map(|f| read(&f.report))
                            .collect();
                        point(x, &v)
                    })
                    .collect(),
                dashed,
                color: mi,
            };
            let mut panels = Vec::new();
            if metric == Metric::ValLoss {
                panels.push(Panel {
                    y_label: "validation contrastive loss".into(),
                    curves: methods
                        .iter()
                        .enumerate()
                        .map(|(mi, m)| {
                            curve(m, mi, "val", true, &|r| {
                                r.validation.as_ref().map(|v| v.loss)
                            })
                        })
                        .collect(),
                });
            }
            if let Some(d) = &downstream {
                let mut curves = Vec::new();
                for (mi, m) in methods.iter().enumerate() {
                    curves.push(curve(m, mi, "val", true, &|r| {
                        r.validation
                            .as_ref()
                            .and_then(|v| d.read_val(v))
                            .map(|x| x.0)
                    }));
                    curves.push(curve(m, mi, "test", false, &|r| {
                        d.read_test(r).map(|x| x.0)
                    }));
                }
                panels.push(Panel {
                    y_label: d.name(),
                    curves,
                });
            }
            let gw = |s: &[crate::evaluate::StructureMetrics]| mean_of(s.iter().map(|x| x.gw));
            let mut curves = Vec::new();
            for (mi, m) in methods.iter().enumerate() {
                curves.push(curve(m, mi, "val", true, &|r| {
                    r.validation.as_ref().and_then(|v| gw(&v.structure))
                }));
                curves.push(curve(m, mi, "test", false, &|r| gw(&r.structure)));
            }
            panels.push(Panel {
                y_label: "GW(K_x, K_z), mean over modalities".into(),
                curves,
            });
            panels.push(Panel {
                y_label: "GW(C*, K_z) on val (last epoch), mean".into(),
                curves: methods
                    .iter()
                    .enumerate()
                    .map(|(mi, m)| {
                        curve(m, mi, "val", true, &|r| {
                            r.validation
                                .as_ref()
                                .and_then(|v| mean_of(v.gw_barycenter.iter().copied()))
                        })
                    })
                    .collect(),
            });
            let stem = format!("tradeoff-{ds}");
            tradeoff(out, &stem, &format!("{ds}: {key} against the downstream metric and structure (val dashed, test solid)"), &key, log_x, &panels)?;
            let _ = write!(
                md,
                "
![trade-off {ds}]({stem}.png)
"
            );
            figures.push(out.join(format!("{stem}.png")));
        }
    } else {
        md.push_str(
            "
(No trade-off figure: it needs exactly one swept key with numeric values.)
",
        );
    }
    let selected: Vec<Found> = found.into_iter().filter(|f| chosen(f)).collect();
    Ok((selected, md, figures))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paired_t_test_matches_a_hand_value() {
        // d = [1, 2, 3]: mean 2, sd 1, t = 2 sqrt(3) = 3.4641 with 2 dof; p = 0.0742.
        assert!((paired_p(&[1.0, 2.0, 3.0]) - 0.07418).abs() < 1e-4);
        assert!(paired_p(&[1.0]).is_nan());
        assert_eq!(paired_p(&[0.0, 0.0]), 1.0);
    }

    #[test]
    fn gw_methods_pair_with_their_base_by_the_registry_not_the_spelling() {
        let methods: Vec<String> = ["cmc", "unioma", "symile", "Symile+GW", "gram+gw", "otlc+gw"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let pairs = gw_pairs(&methods);
        let want = [("unioma", "cmc"), ("Symile+GW", "symile")];
        assert_eq!(
            pairs,
            want.map(|(a, b)| (a.to_string(), b.to_string())).to_vec()
        );
        assert!(with_gw("unioma") && with_gw("otlc+gw") && !with_gw("cmc"));
        // An objective from outside the registry goes by its spelling.
        let outside: Vec<String> = vec!["mine".into(), "mine+gw".into()];
        assert_eq!(gw_pairs(&outside), vec![("mine+gw".into(), "mine".into())]);
    }
}
