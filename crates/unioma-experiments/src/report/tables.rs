//! The report's tables: which columns a set of reports has, `mean ± std` over seeds per method
//! with the best per column in bold, and the columns left out because they say nothing.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use super::numbers::{fmt, mean_of, mean_std};
use super::page::Page;
use super::paired::{gw_pairs, paired_p};
use crate::evaluate::{EvalReport, ProbeScores, RegressionScore, FEW_LABEL_FRACTIONS};

/// Reads one score from a report (`None`: the report lacks it).
type Reader = Box<dyn Fn(&EvalReport) -> Option<f64>>;

/// A task column: its label, whether lower is better, the range of its values and how to
/// read it from a report.
pub(crate) struct Column {
    pub(crate) label: String,
    pub(crate) lower_better: bool,
    /// The least and greatest values the metric can take (infinite where it has none): a
    /// column whose every value sits on one of them is degenerate ([`degenerate`]).
    bounds: (f64, f64),
    pub(crate) read: Reader,
}

/// Accuracies in %.
const PERCENT: (f64, f64) = (0.0, 100.0);
/// Errors and distances.
const NON_NEGATIVE: (f64, f64) = (0.0, f64::INFINITY);
/// Timings: never degenerate.
const UNBOUNDED: (f64, f64) = (f64::NEG_INFINITY, f64::INFINITY);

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
            bounds: NON_NEGATIVE,
            read: Box::new(move |r| p.of(r)?.0.get(&key).map(|v| v.mse)),
        });
    }
    for k in keys(|p| p.1.keys().cloned().collect()) {
        let (key, p) = (k.clone(), probes.clone());
        cols.push(Column {
            label: format!("{prefix}{k} acc %"),
            lower_better: false,
            bounds: PERCENT,
            read: Box::new(move |r| p.of(r)?.1.get(&key).copied()),
        });
    }
    for k in keys(|p| p.2.keys().cloned().collect()) {
        let (key, p) = (k.clone(), probes.clone());
        cols.push(Column {
            label: format!("{prefix}{k} pairs %"),
            lower_better: false,
            bounds: PERCENT,
            read: Box::new(move |r| p.of(r)?.2.get(&key).copied()),
        });
    }
    cols
}

/// The mean over modalities of `GW(C*, K_z)` (`None` for a report without it).
fn mean_gw_barycenter(r: &EvalReport) -> Option<f64> {
    let v: Vec<f64> = r
        .structure
        .iter()
        .map(|s| s.gw_barycenter)
        .collect::<Option<_>>()?;
    mean_of(v.into_iter())
}

/// The main table's columns: the concatenation's probes, retrieval, structure and time.
pub(crate) fn columns(reports: &[&EvalReport]) -> Vec<Column> {
    let mut cols = probe_columns(reports, &Probes::Joint, "");
    if reports.iter().any(|r| !r.retrieval.is_empty()) {
        cols.push(Column {
            label: "retrieval mAP".into(),
            lower_better: false,
            bounds: (0.0, 1.0),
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
        bounds: NON_NEGATIVE,
        read: Box::new(|r| {
            (!r.structure.is_empty())
                .then(|| r.structure.iter().map(|s| s.gw).sum::<f64>() / r.structure.len() as f64)
        }),
    });
    if reports.iter().any(|r| mean_gw_barycenter(r).is_some()) {
        cols.push(Column {
            label: "GW(C*,Kz)".into(),
            lower_better: true,
            bounds: NON_NEGATIVE,
            read: Box::new(mean_gw_barycenter),
        });
    }
    cols.push(Column {
        label: "s / epoch".into(),
        lower_better: true,
        bounds: UNBOUNDED,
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
pub(crate) fn per_modality_columns(reports: &[&EvalReport]) -> Vec<Column> {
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
                bounds: NON_NEGATIVE,
                read: Box::new(move |r| modality_gw_barycenter(r, &m)),
            });
        }
    }
    cols
}

/// The few-label probes, one group of columns per label fraction.
pub(crate) fn few_label_columns(reports: &[&EvalReport]) -> Vec<Column> {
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

/// Why column `c` says nothing about the methods, or `None` when it is shown. The rule: every
/// value of every method and seed is the same bound of the metric (100 % pair accuracy when
/// no pair is hard, an mAP of 1 with one group): a ceiling or a floor that ranks no method
/// above another and is no measure of the embeddings. A constant inside the range is kept (a
/// probe at chance for every method is a result), and so is a column without values.
pub(crate) fn degenerate(c: &Column, reports: &[&EvalReport]) -> Option<String> {
    let v: Vec<f64> = reports.iter().filter_map(|r| (c.read)(r)).collect();
    let on = |b: f64| {
        b.is_finite() && !v.is_empty() && v.iter().all(|x| (x - b).abs() <= 1e-9 * b.abs().max(1.0))
    };
    let (lo, hi) = c.bounds;
    let (value, side) = if on(hi) {
        (hi, "upper")
    } else if on(lo) {
        (lo, "lower")
    } else {
        return None;
    };
    Some(format!(
        "Skipped `{}`: every method and seed scores {}, the metric's {side} bound, so it ranks no method above another.",
        c.label,
        fmt(value)
    ))
}

/// One note per group target of `reports` whose pair discrimination is undefined (the
/// evaluation gave it no score; its `pairs %` columns are absent from every table).
pub(crate) fn undefined_notes(reports: &[&EvalReport]) -> Vec<String> {
    let mut why: BTreeMap<&str, &str> = BTreeMap::new();
    for r in reports {
        for (target, reason) in &r.undefined_pairs {
            why.entry(target).or_insert(reason);
        }
    }
    why.into_iter()
        .map(|(t, w)| {
            format!("Skipped `{t} pairs %` in every table: undefined on this data ({w}).")
        })
        .collect()
}

fn of_method<'a>(reports: &[&'a EvalReport], m: &str) -> Vec<&'a EvalReport> {
    reports.iter().copied().filter(|r| r.method == m).collect()
}

/// One table of `cols` into the page: methods × columns, `mean ± std` over seeds with the
/// best per column in bold, each "+gw" method minus its base below it, then one note per
/// degenerate column left out, and `notes`. Every table of the page is drawn by this.
pub(crate) fn write_table(
    page: &mut Page,
    ds: &str,
    cols: &[Column],
    methods: &[String],
    reports: &[&EvalReport],
    notes: &[String],
) {
    let mut shown = Vec::new();
    let mut notes_here = Vec::new();
    for c in cols {
        match degenerate(c, reports) {
            Some(note) => notes_here.push(note),
            None => shown.push(c),
        }
    }
    if !shown.is_empty() {
        write_header(&mut page.md, &shown);
        write_rows(page, ds, &shown, methods, reports);
        write_paired(&mut page.md, &shown, methods, reports);
    }
    for note in notes_here.iter().chain(notes) {
        let _ = write!(page.md, "\n{note}\n");
    }
}

fn write_header(md: &mut String, cols: &[&Column]) {
    let _ = write!(
        md,
        "\n| method | {} |\n| --- |{}\n",
        cols.iter()
            .map(|c| format!("{} {}", c.label, if c.lower_better { "↓" } else { "↑" }))
            .collect::<Vec<_>>()
            .join(" | "),
        " --- |".repeat(cols.len())
    );
}

/// One row per method into the Markdown table and one CSV record per (method, column).
fn write_rows(
    page: &mut Page,
    ds: &str,
    cols: &[&Column],
    methods: &[String],
    reports: &[&EvalReport],
) {
    // (mean, std, seeds) per method and column.
    let stats: Vec<Vec<(f64, f64, usize)>> = methods
        .iter()
        .map(|m| {
            cols.iter()
                .map(|c| {
                    let v: Vec<f64> = of_method(reports, m)
                        .iter()
                        .filter_map(|r| (c.read)(r))
                        .collect();
                    let (mu, sd) = mean_std(&v);
                    (mu, sd, v.len())
                })
                .collect()
        })
        .collect();
    let best = |ci: usize, lower: bool| {
        stats
            .iter()
            .map(|s| s[ci].0)
            .filter(|v| v.is_finite())
            .fold(None, |b: Option<f64>, v| {
                Some(match b {
                    None => v,
                    Some(b) if lower => b.min(v),
                    Some(b) => b.max(v),
                })
            })
    };
    for (mi, m) in methods.iter().enumerate() {
        let mut row = format!("| {m} |");
        for (ci, c) in cols.iter().enumerate() {
            let (mu, sd, n) = stats[mi][ci];
            let cell = if n == 0 {
                "–".to_string()
            } else {
                format!("{} ± {}", fmt(mu), fmt(sd))
            };
            let bold = best(ci, c.lower_better) == Some(mu) && methods.len() > 1 && n > 0;
            let _ = write!(
                row,
                " {} |",
                if bold { format!("**{cell}**") } else { cell }
            );
            page.csv
                .write_record([
                    ds,
                    m.as_str(),
                    c.label.as_str(),
                    &mu.to_string(),
                    &sd.to_string(),
                    &n.to_string(),
                ])
                .expect("in memory");
        }
        page.md.push_str(&row);
        page.md.push('\n');
    }
}

/// Below a table: each "+gw" method of `methods` minus its base on every column, paired by
/// seed (nothing when no method has its base among them).
pub(crate) fn write_paired(
    md: &mut String,
    cols: &[&Column],
    methods: &[String],
    reports: &[&EvalReport],
) {
    let by_method = |m: &str| -> Vec<&EvalReport> {
        reports.iter().copied().filter(|r| r.method == m).collect()
    };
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
        let _ = write!(
            md,
            "\nPaired by seed, each \"+gw\" minus its base (two-sided paired t-test):\n\n| difference | {} |\n| --- |{}\n{paired}",
            cols.iter()
                .map(|c| c.label.clone())
                .collect::<Vec<_>>()
                .join(" | "),
            " --- |".repeat(cols.len())
        );
    }
}
