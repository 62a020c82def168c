//! Tables and figures from the finished cells of an experiment folder: methods x tasks with
//! mean ± std over seeds (best per column in bold; [`tables`]), each "+GW" against its base
//! (mean difference and a paired t-test over seeds; [`paired`]), Markdown and CSV; plots of
//! lambda, time per epoch against M, structure before/after and the method comparison
//! ([`figures`]). A sweep's selection and trade-off figure come from [`crate::sweep`].

mod figures;
mod paired;
mod tables;

use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

pub use figures::lambda_per_epoch;
pub(crate) use figures::point;
pub use paired::paired_p;
pub use tables::mean_std;
pub(crate) use tables::{fmt, mean_of};

use crate::evaluate::EvalReport;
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

/// The methods of `found`, in the order first met.
pub(crate) fn methods_of(found: &[&Found]) -> Vec<String> {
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
        return Err(no_cells(dir, &missing));
    }
    std::fs::create_dir_all(out).map_err(|e| ExperimentError::io(out, "creating", e))?;
    let mut page = Page::new(title);
    // A sweep: select per (dataset, method) on validation, then report the selected cells.
    let found = if found.iter().any(|f| !f.report.sweep.is_empty()) {
        let s = crate::sweep::section::sweep_section(dir, out, found)?;
        page.md.push_str(&s.markdown);
        page.figures.extend(s.figures);
        s.selected
    } else {
        found
    };
    let datasets: Vec<String> = found
        .iter()
        .map(|f| f.dataset.clone())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    for ds in &datasets {
        let cells: Vec<&Found> = found.iter().filter(|f| &f.dataset == ds).collect();
        dataset_section(out, &mut page, ds, &cells)?;
    }
    figures::methods_figure(out, &mut page, &found, &datasets)?;
    figures::scalability(out, &mut page, &found)?;
    missing_section(&mut page.md, dir, &missing);
    page.write(out, missing)
}

fn no_cells(dir: &Path, missing: &[PathBuf]) -> ExperimentError {
    ExperimentError::spec(
        dir.display().to_string(),
        format!(
            "no finished cells (eval.json) under this folder{}",
            if missing.is_empty() {
                String::new()
            } else {
                format!(" ({} cell folders without one)", missing.len())
            }
        ),
    )
}

/// The page as it is written: Markdown, the CSV of every table, the figures drawn.
pub(crate) struct Page {
    pub(crate) md: String,
    pub(crate) csv: csv::Writer<Vec<u8>>,
    pub(crate) figures: Vec<PathBuf>,
}

impl Page {
    fn new(title: &str) -> Page {
        let md = format!("# {title}\n\nMean ± std over seeds on the test split; **bold** = best per column. MSE is on targets standardised with train statistics; accuracies in %; GW(Kx,Kz) is the mean over modalities of the exact GW between input and embedding kernels of test batches, GW(C*,Kz) the same against the lambda-weighted barycenter C* of the input kernels (what the GW term minimises).\n");
        let mut csv = csv::Writer::from_writer(Vec::new());
        csv.write_record(["dataset", "method", "metric", "mean", "std", "seeds"])
            .expect("in memory");
        Page {
            md,
            csv,
            figures: Vec::new(),
        }
    }

    /// Writes `results.md` and `results.csv` into `out` (atomically).
    fn write(self, out: &Path, incomplete: Vec<PathBuf>) -> Result<Written> {
        let md_path = out.join("results.md");
        let csv_path = out.join("results.csv");
        unioma_io::write_atomic(&md_path, self.md.as_bytes())?;
        let bytes = self
            .csv
            .into_inner()
            .map_err(|e| ExperimentError::io(&csv_path, "writing", e))?;
        unioma_io::write_atomic(&csv_path, &bytes)?;
        Ok(Written {
            markdown: md_path,
            csv: csv_path,
            figures: self.figures,
            incomplete,
        })
    }
}

/// One dataset's section: its tables (main, few labels, each modality alone) and the figures
/// of its methods with the GW term.
fn dataset_section(out: &Path, page: &mut Page, ds: &str, cells: &[&Found]) -> Result<()> {
    let reports: Vec<&EvalReport> = cells.iter().map(|f| &f.report).collect();
    let methods = methods_of(cells);
    let n_seeds = methods
        .iter()
        .map(|m| reports.iter().filter(|r| &r.method == m).count())
        .max()
        .unwrap_or(0);
    let _ = write!(
        page.md,
        "\n## {ds}\n\n{} methods, up to {n_seeds} seeds.\n",
        methods.len()
    );
    let undefined = tables::undefined_notes(&reports);
    let cols = tables::columns(&reports);
    tables::write_table(page, ds, &cols, &methods, &reports, &undefined);
    let few = tables::few_label_columns(&reports);
    if !few.is_empty() {
        page.md.push_str("\n### Few labels\n\nThe probes of the concatenation fitted on 1 % and 10 % of the train labels (a subsample drawn from the run's seed, stratified by class; pair discrimination: of the train pairs, by same / different); penalty chosen on the whole val split, scores on test.\n");
        tables::write_table(page, ds, &few, &methods, &reports, &[]);
    }
    let per = tables::per_modality_columns(&reports);
    if !per.is_empty() {
        page.md.push_str("\n### Each modality alone\n\nThe same probes on one modality's frozen embedding at a time (not the concatenation), and that modality's GW(C*,Kz).\n");
        tables::write_table(page, ds, &per, &methods, &reports, &[]);
    }
    figures::gw_figures(out, page, ds, cells, &methods)
}

/// The cell folders without results, listed so that none is left out silently.
fn missing_section(md: &mut String, dir: &Path, missing: &[PathBuf]) {
    if missing.is_empty() {
        return;
    }
    let _ = write!(
        md,
        "\n## Cells without results\n\n{} cell folders have no `eval.json` (unfinished or failed) and are not in the tables above:\n\n",
        missing.len()
    );
    for p in missing {
        let rel = p.strip_prefix(dir).unwrap_or(p);
        let _ = writeln!(md, "- `{}`", rel.display());
    }
}
