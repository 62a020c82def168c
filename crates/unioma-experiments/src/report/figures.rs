//! The report's figures (drawn by [`crate::plots`]): lambda per modality and over epochs,
//! structure before/after the GW term, the methods side by side, time per epoch against M.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::Path;

use super::cells::{methods_of, Found};
use super::numbers::mean_std;
use super::page::Page;
use super::paired::{gw_pairs, with_gw};
use super::tables::{columns, degenerate};
use crate::evaluate::EvalReport;
use crate::plots::{grouped_bars, lines, BarSeries, LineSeries};
use crate::Result;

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

/// A figure point at `x`: the mean and standard deviation of `v`; none when `v` is empty.
pub(crate) fn point(x: f64, v: &[f64]) -> Option<(f64, f64, f64)> {
    (!v.is_empty()).then(|| {
        let (mu, sd) = mean_std(v);
        (x, mu, sd)
    })
}

/// The cells of one dataset with what its figures need.
struct DatasetCells<'a> {
    ds: &'a str,
    cells: &'a [&'a Found],
    mods: Vec<String>,
}

impl DatasetCells<'_> {
    fn of_method(&self, m: &str) -> Vec<&EvalReport> {
        self.cells
            .iter()
            .map(|f| &f.report)
            .filter(|r| r.method == m)
            .collect()
    }

    /// Per modality, mean and std over `m`'s seeds of `read` on its report.
    fn per_modality(
        &self,
        m: &str,
        read: impl Fn(&EvalReport, usize) -> Option<f64>,
    ) -> Vec<(f64, f64)> {
        (0..self.mods.len())
            .map(|k| {
                let v: Vec<f64> = self
                    .of_method(m)
                    .iter()
                    .filter_map(|r| read(r, k))
                    .collect();
                mean_std(&v)
            })
            .collect()
    }
}

/// The figures of the methods with the GW term on one dataset: lambda per modality, lambda
/// over epochs, and the structure of each against its base. None without such a method.
pub(crate) fn gw_figures(
    out: &Path,
    page: &mut Page,
    ds: &str,
    cells: &[&Found],
    methods: &[String],
) -> Result<()> {
    let gw_methods: Vec<&String> = methods.iter().filter(|m| with_gw(m)).collect();
    if gw_methods.is_empty() {
        return Ok(());
    }
    let d = DatasetCells {
        ds,
        cells,
        mods: cells[0].report.modalities.clone(),
    };
    lambda_bars(out, page, &d, &gw_methods)?;
    for m in &gw_methods {
        lambda_over_epochs(out, page, &d, m)?;
    }
    for (m, base) in gw_pairs(methods) {
        structure_bars(out, page, &d, &m, &base)?;
    }
    Ok(())
}

/// The learned lambda per modality (mean over seeds), as bars and as one line of text.
fn lambda_bars(
    out: &Path,
    page: &mut Page,
    d: &DatasetCells,
    gw_methods: &[&String],
) -> Result<()> {
    let ds = d.ds;
    let series: Vec<BarSeries> = gw_methods
        .iter()
        .map(|m| BarSeries {
            name: m.to_string(),
            values: d.per_modality(m, |r, k| r.lambda.get(k).copied()),
        })
        .collect();
    let stem = format!("lambda-{ds}");
    grouped_bars(
        out,
        &stem,
        &format!("Learned modality weights λ ({ds})"),
        "λ (softmax weight)",
        &d.mods,
        &series,
    )?;
    let _ = write!(page.md, "\n![λ per modality]({stem}.png)\n");
    let mut lam = String::from("\nLearned λ (mean over seeds): ");
    for s in &series {
        let v: Vec<String> = d
            .mods
            .iter()
            .zip(&s.values)
            .map(|(m, v)| format!("{m} {:.3}", v.0))
            .collect();
        let _ = write!(lam, "{}: {}; ", s.name, v.join(", "));
    }
    page.md.push_str(lam.trim_end_matches("; "));
    page.md.push('\n');
    page.figures.push(out.join(format!("{stem}.png")));
    Ok(())
}

/// Lambda over epochs (the epoch lines of each cell's `log.jsonl`), mean over seeds; nothing
/// when no cell of `m` logged one.
fn lambda_over_epochs(out: &Path, page: &mut Page, d: &DatasetCells, m: &str) -> Result<()> {
    let ds = d.ds;
    let runs: Vec<BTreeMap<usize, Vec<f64>>> = d
        .cells
        .iter()
        .filter(|f| f.report.method == m)
        .map(|f| lambda_per_epoch(&f.dir))
        .filter(|t| !t.is_empty())
        .collect();
    if runs.is_empty() {
        return Ok(());
    }
    let epochs: BTreeSet<usize> = runs.iter().flat_map(|t| t.keys().copied()).collect();
    let series: Vec<LineSeries> = d
        .mods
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
    let _ = write!(page.md, "\n![λ per epoch, {m}]({stem}.png)\n");
    page.figures.push(out.join(format!("{stem}.png")));
    Ok(())
}

/// `GW(K_x, K_z)` per modality of a "+gw" method against its base.
fn structure_bars(
    out: &Path,
    page: &mut Page,
    d: &DatasetCells,
    m: &str,
    base: &str,
) -> Result<()> {
    let ds = d.ds;
    let gw = |r: &EvalReport, k: usize| r.structure.get(k).map(|s| s.gw);
    let stem = format!("structure-{ds}-{}", base.replace('+', "_"));
    grouped_bars(
        out,
        &stem,
        &format!("GW(K_x, K_z) on test batches ({ds}): {base} vs {m}"),
        "GW(K_x, K_z) (lower = closer structure)",
        &d.mods,
        &[
            BarSeries {
                name: base.to_string(),
                values: d.per_modality(base, gw),
            },
            BarSeries {
                name: m.to_string(),
                values: d.per_modality(m, gw),
            },
        ],
    )?;
    let _ = write!(page.md, "\n![structure before/after]({stem}.png)\n");
    page.figures.push(out.join(format!("{stem}.png")));
    Ok(())
}

/// The methods compared across datasets on the first column of the main table that is not
/// degenerate.
pub(crate) fn methods_figure(
    out: &Path,
    page: &mut Page,
    found: &[Found],
    datasets: &[String],
) -> Result<()> {
    let all_reports: Vec<&EvalReport> = found.iter().map(|f| &f.report).collect();
    let cols = columns(&all_reports);
    let Some(c) = cols.iter().find(|c| degenerate(c, &all_reports).is_none()) else {
        return Ok(());
    };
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
        datasets,
        &series,
    )?;
    let _ = write!(
        page.md,
        "\n## Methods side by side\n\n![methods](methods.png)\n"
    );
    page.figures.push(out.join("methods.png"));
    Ok(())
}

/// Time per epoch against the number of modalities, figure and table, when the grid varies M.
pub(crate) fn scalability(out: &Path, page: &mut Page, found: &[Found]) -> Result<()> {
    let ms: BTreeSet<usize> = found.iter().map(|f| f.report.modalities.len()).collect();
    if ms.len() < 2 {
        return Ok(());
    }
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
    let _ = write!(
        page.md,
        "\n## Scalability\n\n![time per epoch](time-per-epoch.png)\n\n| method | {} |\n| --- |{}\n",
        ms.iter()
            .map(|m| format!("M = {m}"))
            .collect::<Vec<_>>()
            .join(" | "),
        " --- |".repeat(ms.len())
    );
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
        let _ = writeln!(page.md, "| {} | {} |", s.name, cells.join(" | "));
    }
    page.figures.push(out.join("time-per-epoch.png"));
    Ok(())
}
