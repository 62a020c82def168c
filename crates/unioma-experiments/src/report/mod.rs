//! Tables and figures from the finished cells of an experiment folder: methods x tasks with
//! mean ± std over seeds (best per column in bold; [`tables`]), each "+GW" against its base
//! (mean difference and a paired t-test over seeds; [`paired`]), Markdown and CSV; plots of
//! lambda, time per epoch against M, structure before/after and the method comparison
//! ([`figures`]). A sweep's selection and trade-off figure come from [`crate::sweep`].

pub(crate) mod cells;
pub(crate) mod figures;
pub(crate) mod numbers;
mod page;
mod paired;
mod tables;

use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use cells::methods_of;
pub use cells::{collect, incomplete, Found};
pub use figures::lambda_per_epoch;
pub use numbers::mean_std;
use page::Page;
pub use page::Written;
pub use paired::paired_p;

use crate::evaluate::EvalReport;
use crate::{ExperimentError, Result};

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
