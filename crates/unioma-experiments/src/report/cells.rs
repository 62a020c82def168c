//! The cells of an experiment folder: the finished ones (their `eval.json`) and the cell
//! folders without one.

use std::path::{Path, PathBuf};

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
                let cell = p.parent().unwrap_or(dir);
                let Some(report) = crate::evaluate::read_report(cell)? else {
                    continue;
                };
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
