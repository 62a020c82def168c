//! Tables and figures from the finished cells of an experiment folder: methods x tasks with
//! mean ± std over seeds (best per column in bold), each "+GW" against its base (mean
//! difference and a paired t-test over seeds), Markdown and CSV; plots of lambda, time per
//! epoch against M, structure before/after and the method comparison.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use statrs::distribution::{ContinuousCDF, StudentsT};

use crate::evaluate::EvalReport;
use crate::plots::{grouped_bars, lines, BarSeries, LineSeries};
use crate::{ExperimentError, Result};

/// One finished cell found under the folder.
#[derive(Debug, Clone)]
pub struct Found {
    /// Dataset (the first folder level).
    pub dataset: String,
    /// The report.
    pub report: EvalReport,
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
                out.push(Found { dataset, report });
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

fn columns(reports: &[&EvalReport]) -> Vec<Column> {
    let mut cols: Vec<Column> = Vec::new();
    let reg: BTreeSet<String> = reports
        .iter()
        .flat_map(|r| r.regression.keys().cloned())
        .collect();
    for k in reg {
        let key = k.clone();
        cols.push(Column {
            label: format!("{k} MSE"),
            lower_better: true,
            read: Box::new(move |r| r.regression.get(&key).map(|v| v.mse)),
        });
    }
    let cls: BTreeSet<String> = reports
        .iter()
        .flat_map(|r| r.classification.keys().cloned())
        .collect();
    for k in cls {
        let key = k.clone();
        cols.push(Column {
            label: format!("{k} acc %"),
            lower_better: false,
            read: Box::new(move |r| r.classification.get(&key).copied()),
        });
    }
    let grp: BTreeSet<String> = reports
        .iter()
        .flat_map(|r| r.pair_discrimination.keys().cloned())
        .collect();
    for k in grp {
        let key = k.clone();
        cols.push(Column {
            label: format!("{k} pairs %"),
            lower_better: false,
            read: Box::new(move |r| r.pair_discrimination.get(&key).copied()),
        });
    }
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
    cols.push(Column {
        label: "s / epoch".into(),
        lower_better: true,
        read: Box::new(|r| Some(r.seconds_per_epoch)),
    });
    cols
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

/// What [`report`] wrote.
#[derive(Debug, Clone, Default)]
pub struct Written {
    /// The Markdown page.
    pub markdown: PathBuf,
    /// The CSV table.
    pub csv: PathBuf,
    /// PNG figures (each with an SVG twin).
    pub figures: Vec<PathBuf>,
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
    if found.is_empty() {
        return Err(ExperimentError::spec(
            dir.display().to_string(),
            "no finished cells (eval.json) under this folder",
        ));
    }
    std::fs::create_dir_all(out).map_err(|e| ExperimentError::io(out, "creating", e))?;
    let datasets: Vec<String> = found
        .iter()
        .map(|f| f.dataset.clone())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let mut md = format!("# {title}\n\nMean ± std over seeds on the test split; **bold** = best per column. MSE is on targets standardised with train statistics; accuracies in %; GW(Kx,Kz) is the mean over modalities of the exact GW between input and embedding kernels of test batches.\n");
    let mut csv = csv::Writer::from_writer(Vec::new());
    csv.write_record(["dataset", "method", "metric", "mean", "std", "seeds"])
        .expect("in memory");
    let mut written = Written::default();
    for ds in &datasets {
        let cells: Vec<&Found> = found.iter().filter(|f| &f.dataset == ds).collect();
        let reports: Vec<&EvalReport> = cells.iter().map(|f| &f.report).collect();
        let cols = columns(&reports);
        let methods = methods_of(&cells);
        let by_method = |m: &str| -> Vec<&EvalReport> {
            reports.iter().copied().filter(|r| r.method == m).collect()
        };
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
        let n_seeds = methods
            .iter()
            .map(|m| by_method(m).len())
            .max()
            .unwrap_or(0);
        let _ = write!(
            md,
            "\n## {ds}\n\n{} methods, up to {n_seeds} seeds.\n\n| method | {} |\n| --- |{}\n",
            methods.len(),
            cols.iter()
                .map(|c| format!("{} {}", c.label, if c.lower_better { "↓" } else { "↑" }))
                .collect::<Vec<_>>()
                .join(" | "),
            " --- |".repeat(cols.len())
        );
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
                    ds.as_str(),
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
        for m in &methods {
            let Some(base) = m.strip_suffix("+gw") else {
                continue;
            };
            if !methods.iter().any(|x| x == base) {
                continue;
            }
            let mut row = format!("| {m} − {base} |");
            for c in &cols {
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
        // Lambda of the methods that learn it.
        let gw_methods: Vec<&String> = methods
            .iter()
            .filter(|m| m.ends_with("+gw") || *m == "unioma")
            .collect();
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
            // Structure before/after: each +gw method against its base, per modality.
            for m in &gw_methods {
                let Some(base) = m.strip_suffix("+gw") else {
                    continue;
                };
                if !methods.iter().any(|x| x == base) {
                    continue;
                }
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
                        (!v.is_empty()).then(|| {
                            let (mu, sd) = mean_std(&v);
                            (k as f64, mu, sd)
                        })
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
    let md_path = out.join("results.md");
    let csv_path = out.join("results.csv");
    unioma_data::store::write_atomic(&md_path, md.as_bytes())?;
    let bytes = csv
        .into_inner()
        .map_err(|e| ExperimentError::io(&csv_path, "writing", e))?;
    unioma_data::store::write_atomic(&csv_path, &bytes)?;
    written.markdown = md_path;
    written.csv = csv_path;
    Ok(written)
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
}
