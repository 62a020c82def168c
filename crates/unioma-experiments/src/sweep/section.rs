//! The report's part of a sweep: selection on validation per (dataset, method), the table of
//! candidates, a flag per selection at the edge of its sweep, and the trade-off figure.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::{folder, select, Metric, Plan, Selection, ValCell, PLAN_FILE};
use crate::evaluate::{EvalReport, StructureMetrics};
use crate::plots::{tradeoff, Curve, Panel};
use crate::report::cells::{methods_of, Found};
use crate::report::figures::point;
use crate::report::numbers::{fmt, mean_of};
use crate::{ExperimentError, Result};

/// What a sweep adds to the report.
pub(crate) struct SweepSection {
    /// The cells at the selected points: the tables' input.
    pub(crate) selected: Vec<Found>,
    /// The Markdown section.
    pub(crate) markdown: String,
    /// The trade-off figures (PNG, each with an SVG twin).
    pub(crate) figures: Vec<PathBuf>,
}

/// Selects per (dataset, method) on the cells' validation scores with the rule of
/// `dir/sweep.json` (`val_loss` without one) and draws a trade-off figure per dataset.
pub(crate) fn sweep_section(dir: &Path, out: &Path, found: Vec<Found>) -> Result<SweepSection> {
    let plan = Plan::read(dir)?;
    let metric = Metric::parse(
        plan.as_ref().map_or("val_loss", |p| p.metric.as_str()),
        &dir.join(PLAN_FILE).display().to_string(),
    )?;
    let order = sweep_order(plan.as_ref(), &found);
    let selections = select_on_validation(&found, &metric, &order)?;
    let mut markdown = selection_table(&metric, &selections);
    markdown.push_str(&edge_flags(&selections));
    let figures = tradeoff_figures(out, &found, &metric, &mut markdown)?;
    let chosen = |f: &Found| {
        selections.iter().any(|s| {
            s.dataset == f.dataset && s.method == f.report.method && s.point == f.report.sweep
        })
    };
    let selected = found.into_iter().filter(|f| chosen(f)).collect();
    Ok(SweepSection {
        selected,
        markdown,
        figures,
    })
}

/// The order of the sweep's points: the plan's product order, else the points as found
/// (sorted).
fn sweep_order(plan: Option<&Plan>, found: &[Found]) -> Vec<BTreeMap<String, String>> {
    let Some(p) = plan else {
        return found
            .iter()
            .map(|f| f.report.sweep.clone())
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
    };
    let mut order: Vec<BTreeMap<String, String>> = vec![BTreeMap::new()];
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
    order
}

/// [`select`] on the cells' validation blocks: selection sees nothing else of a cell.
fn select_on_validation(
    found: &[Found],
    metric: &Metric,
    order: &[BTreeMap<String, String>],
) -> Result<Vec<Selection>> {
    let mut cells = Vec::new();
    for f in found {
        let val = f.report.validation.as_ref().ok_or_else(|| {
            ExperimentError::spec(
                // The folder read, not the one the cell was first written in (`run`).
                f.dir.display().to_string(),
                "a sweep cell without validation scores (its eval.json was written without them): delete it and run the grid again",
            )
        })?;
        cells.push(ValCell {
            dataset: &f.dataset,
            method: &f.report.method,
            point: &f.report.sweep,
            seed: f.report.seed,
            val,
        });
    }
    select(&cells, metric, order)
}

fn label(p: &BTreeMap<String, String>) -> String {
    folder(p).unwrap_or_default()
}

/// The rule and, per (dataset, method), the selected point and the validation mean at each.
fn selection_table(metric: &Metric, selections: &[Selection]) -> String {
    let lower = selections.first().is_some_and(|s| s.lower_better);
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
    for s in selections {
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
    md
}

/// One line per selection whose value of a numeric key is the smallest or largest swept (the
/// optimum may lie outside the range); empty when none is.
fn edge_flags(selections: &[Selection]) -> String {
    let mut lines = String::new();
    for s in selections {
        for e in s.edges() {
            let (end, side) = if e.largest {
                ("largest", "above")
            } else {
                ("smallest", "below")
            };
            let _ = writeln!(
                lines,
                "- **At the edge of the sweep:** {} / {} selected `{}` = {}, the {end} value swept; the optimum on validation may lie {side} it.",
                s.dataset, s.method, e.key, e.value
            );
        }
    }
    if lines.is_empty() {
        lines
    } else {
        format!("\n{lines}")
    }
}

/// The swept value of a cell when the sweep has one numeric key.
fn numeric(f: &Found) -> Option<f64> {
    f.report
        .sweep
        .values()
        .next()
        .and_then(|v| v.parse::<f64>().ok())
}

/// One trade-off figure per dataset when exactly one key is swept, with numeric values; a
/// one-line note instead otherwise.
fn tradeoff_figures(
    out: &Path,
    found: &[Found],
    metric: &Metric,
    md: &mut String,
) -> Result<Vec<PathBuf>> {
    let keys: BTreeSet<&String> = found.iter().flat_map(|f| f.report.sweep.keys()).collect();
    if keys.len() != 1 || !found.iter().all(|f| numeric(f).is_some()) {
        md.push_str(
            "
(No trade-off figure: it needs exactly one swept key with numeric values.)
",
        );
        return Ok(Vec::new());
    }
    let key = keys.into_iter().next().expect("one key").clone();
    let log_x = found.iter().all(|f| numeric(f).is_some_and(|x| x > 0.0));
    let datasets: BTreeSet<&String> = found.iter().map(|f| &f.dataset).collect();
    let mut figures = Vec::new();
    for ds in datasets {
        let cells: Vec<&Found> = found.iter().filter(|f| &f.dataset == ds).collect();
        let panels = tradeoff_panels(&cells, metric);
        let stem = format!("tradeoff-{ds}");
        tradeoff(
            out,
            &stem,
            &format!(
                "{ds}: {key} against the downstream metric and structure (val dashed, test solid)"
            ),
            &key,
            log_x,
            &panels,
        )?;
        let _ = write!(
            md,
            "
![trade-off {ds}]({stem}.png)
"
        );
        figures.push(out.join(format!("{stem}.png")));
    }
    Ok(figures)
}

/// The metric the figure shows beside structure: the selection metric unless it is the
/// loss, else retrieval mAP, else the first probe.
fn downstream(metric: &Metric, r: &EvalReport) -> Option<Metric> {
    match metric {
        Metric::ValLoss if !r.retrieval.is_empty() => Some(Metric::RetrievalMap),
        Metric::ValLoss => r
            .classification
            .keys()
            .chain(r.regression.keys())
            .chain(r.pair_discrimination.keys())
            .next()
            .map(|t| Metric::Probe(t.clone())),
        m => Some(m.clone()),
    }
}

type Read<'a> = &'a dyn Fn(&EvalReport) -> Option<f64>;

/// The panels of one dataset's figure: the validation loss (when it selects), the downstream
/// metric, `GW(K_x, K_z)` and `GW(C*, K_z)`, each per method against the swept value.
fn tradeoff_panels(cells: &[&Found], metric: &Metric) -> Vec<Panel> {
    let methods = methods_of(cells);
    let xs: Vec<f64> = {
        let mut v: Vec<f64> = cells.iter().filter_map(|f| numeric(f)).collect();
        v.sort_by(f64::total_cmp);
        v.dedup();
        v
    };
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
    // Per method, a validation curve and (where the split has one) a test curve.
    let val_and_test = |val: Read, test: Option<Read>| -> Vec<Curve> {
        let mut curves = Vec::new();
        for (mi, m) in methods.iter().enumerate() {
            curves.push(curve(m, mi, "val", true, val));
            if let Some(test) = test {
                curves.push(curve(m, mi, "test", false, test));
            }
        }
        curves
    };
    let mut panels = Vec::new();
    if *metric == Metric::ValLoss {
        panels.push(Panel {
            y_label: "validation contrastive loss".into(),
            curves: val_and_test(&|r| r.validation.as_ref().map(|v| v.loss), None),
        });
    }
    if let Some(d) = downstream(metric, &cells[0].report) {
        let val = |r: &EvalReport| {
            r.validation
                .as_ref()
                .and_then(|v| d.read_val(v))
                .map(|x| x.0)
        };
        let test = |r: &EvalReport| d.read_test(r).map(|x| x.0);
        panels.push(Panel {
            y_label: d.name(),
            curves: val_and_test(&val, Some(&test)),
        });
    }
    let gw = |s: &[StructureMetrics]| mean_of(s.iter().map(|x| x.gw));
    panels.push(Panel {
        y_label: "GW(K_x, K_z), mean over modalities".into(),
        curves: val_and_test(
            &|r| r.validation.as_ref().and_then(|v| gw(&v.structure)),
            Some(&|r| gw(&r.structure)),
        ),
    });
    panels.push(Panel {
        y_label: "GW(C*, K_z) on val (last epoch), mean".into(),
        curves: val_and_test(
            &|r| {
                r.validation
                    .as_ref()
                    .and_then(|v| mean_of(v.gw_barycenter.iter().copied()))
            },
            None,
        ),
    });
    panels
}
