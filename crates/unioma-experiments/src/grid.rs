//! Experiment files: a grid of datasets x methods x seeds sharing one training config; every
//! cell is a run folder. Re-running skips finished cells (their `eval.json` exists and parses)
//! and redoes broken ones; `--shard i/n` picks a deterministic subset for array jobs.
//!
//! ```toml
//! name = "builtin"
//! seeds = 3
//! methods = ["pairwise", "pairwise+gw"]
//! [train]                 # any training config keys, shared by every cell
//! optim = { epochs = 5, batch_size = 128 }
//! [[datasets]]
//! name = "push"
//! set = ["data.source=push-builtin", "data.samples=2000"]
//! ```

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};
use unioma_train::trainer::Trainer;
use unioma_train::TrainConfig;

use crate::evaluate::{evaluate_trainer, EvalReport};
use crate::{ExperimentError, Result};

/// One dataset (or dataset variant) of a grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetSpec {
    /// Name of the row group in the tables and of the folder.
    pub name: String,
    /// Training config overrides for this dataset (`key=value`, as `unioma train --set`).
    #[serde(default)]
    pub set: Vec<String>,
}

/// An experiment file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentSpec {
    /// Name (the default output folder is `experiments/out/<name>`).
    pub name: String,
    /// Seeds per cell: 0, 1, ..., seeds - 1.
    #[serde(default = "default_seeds")]
    pub seeds: u64,
    /// Methods (objective names).
    pub methods: Vec<String>,
    /// Training config shared by every cell (a `TrainConfig` TOML fragment).
    #[serde(default)]
    pub train: toml::Table,
    /// Datasets.
    pub datasets: Vec<DatasetSpec>,
    /// Method whose cells are the reference of the time ratios in the report.
    #[serde(default)]
    pub baseline: Option<String>,
}

fn default_seeds() -> u64 {
    3
}

/// One run of the grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    /// Dataset name.
    pub dataset: String,
    /// Method.
    pub method: String,
    /// Seed.
    pub seed: u64,
    /// Training config of the cell.
    pub config: TrainConfig,
}

impl Cell {
    /// Folder of the cell under the experiment's output folder.
    pub fn dir(&self, out: &Path) -> PathBuf {
        out.join(&self.dataset)
            .join(self.method.replace('+', "_plus_"))
            .join(format!("seed-{}", self.seed))
    }
}

impl ExperimentSpec {
    /// Reads an experiment file.
    pub fn load(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).map_err(|e| ExperimentError::io(path, "reading", e))?;
        let spec: ExperimentSpec = toml::from_str(&text)
            .map_err(|e| ExperimentError::spec(path.display().to_string(), e.message()))?;
        if spec.methods.is_empty() || spec.datasets.is_empty() {
            return Err(ExperimentError::spec(
                path.display().to_string(),
                "needs at least one method and one dataset",
            ));
        }
        Ok(spec)
    }

    /// Every cell, in a fixed order (dataset, method, seed); every config is checked here, so
    /// a typo fails before the first run.
    pub fn cells(&self, seeds: Option<u64>, extra: &[String]) -> Result<Vec<Cell>> {
        let base = toml::to_string(&self.train).expect("a table serialises");
        let mut out = Vec::new();
        for d in &self.datasets {
            for m in &self.methods {
                for seed in 0..seeds.unwrap_or(self.seeds) {
                    let mut sets = d.set.clone();
                    sets.push(format!("objective.name={m}"));
                    sets.push(format!("seed={seed}"));
                    sets.push("log.progress=false".into());
                    sets.extend(extra.iter().cloned());
                    let origin = format!(
                        "experiment `{}` [train] with dataset `{}`",
                        self.name, d.name
                    );
                    let config = TrainConfig::from_toml_with_overrides(&base, &origin, &sets)?;
                    out.push(Cell {
                        dataset: d.name.clone(),
                        method: m.clone(),
                        seed,
                        config,
                    });
                }
            }
        }
        Ok(out)
    }
}

/// `i/n`: shard i (0-based) of n.
pub fn parse_shard(s: &str) -> Result<(usize, usize)> {
    let bad = || {
        ExperimentError::spec(
            "--shard",
            format!("expected i/n with 0 <= i < n, got `{s}`"),
        )
    };
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let (i, n): (usize, usize) = (
        i.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// The cells of shard `i` of `n`: every n-th cell from the i-th, so the shards partition the
/// grid exactly and balance datasets and methods.
pub fn shard(cells: Vec<Cell>, (i, n): (usize, usize)) -> Vec<Cell> {
    cells
        .into_iter()
        .enumerate()
        .filter(|(k, _)| k % n == i)
        .map(|(_, c)| c)
        .collect()
}

/// Outcome of running (part of) a grid.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GridOutcome {
    /// Cells trained and evaluated now.
    pub ran: usize,
    /// Cells already finished.
    pub skipped: usize,
    /// Cells left because `stop_after` was reached.
    pub left: usize,
}

/// The finished report of a cell, if its `eval.json` exists and parses.
pub fn finished(dir: &Path) -> Option<EvalReport> {
    let text = std::fs::read_to_string(dir.join("eval.json")).ok()?;
    serde_json::from_str(&text).ok()
}

fn run_cell(cell: &Cell, out: &Path) -> Result<EvalReport> {
    let dir = cell.dir(out);
    if dir.exists() {
        // A broken cell (killed before its eval.json): start it again.
        std::fs::remove_dir_all(&dir).map_err(|e| ExperimentError::io(&dir, "clearing", e))?;
    }
    let mut t = Trainer::new(cell.config.clone(), &dir, false)?;
    t.run(None)?;
    let report = evaluate_trainer(&t, "test")?;
    let json = serde_json::to_string_pretty(&report).expect("report serialises");
    // Written last, atomically: its presence marks the cell finished.
    unioma_data::store::write_atomic(&dir.join("eval.json"), json.as_bytes())?;
    Ok(report)
}

/// Runs `cells` under `out` with `jobs` cells at a time, skipping finished ones; stops
/// starting new cells after `stop_after` (to test interruption). `progress` gets one line per
/// cell.
pub fn run_cells(
    cells: &[Cell],
    out: &Path,
    jobs: usize,
    stop_after: Option<usize>,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<GridOutcome> {
    let todo: Vec<&Cell> = cells
        .iter()
        .filter(|c| finished(&c.dir(out)).is_none())
        .collect();
    let skipped = cells.len() - todo.len();
    let next = AtomicUsize::new(0);
    let started = AtomicUsize::new(0);
    let first_error: Mutex<Option<ExperimentError>> = Mutex::new(None);
    let limit = stop_after.unwrap_or(usize::MAX);
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1) {
            scope.spawn(|| loop {
                if first_error.lock().expect("lock").is_some() {
                    return;
                }
                let k = next.fetch_add(1, Ordering::SeqCst);
                if k >= todo.len() || started.fetch_add(1, Ordering::SeqCst) >= limit {
                    return;
                }
                let cell = todo[k];
                let t0 = std::time::Instant::now();
                match run_cell(cell, out) {
                    Ok(r) => progress(&format!(
                        "{}/{}/seed {} done in {:.1} s: {}",
                        cell.dataset,
                        cell.method,
                        cell.seed,
                        t0.elapsed().as_secs_f64(),
                        crate::evaluate::summary_text(&r)
                            .lines()
                            .next()
                            .unwrap_or("")
                    )),
                    Err(e) => {
                        let e = ExperimentError::Cell {
                            cell: format!("{}/{}/seed {}", cell.dataset, cell.method, cell.seed),
                            source: Box::new(e),
                        };
                        first_error.lock().expect("lock").get_or_insert(e);
                    }
                }
            });
        }
    });
    if let Some(e) = first_error.into_inner().expect("lock") {
        return Err(e);
    }
    let ran = todo.len().min(limit);
    Ok(GridOutcome {
        ran,
        skipped,
        left: todo.len() - ran,
    })
}

/// A Slurm array script running one cell per array task of the grid in `file`.
pub fn slurm_script(
    file: &Path,
    out: &Path,
    cells: usize,
    seeds: Option<u64>,
    binary: &str,
) -> String {
    let seeds = seeds.map(|s| format!(" --seeds {s}")).unwrap_or_default();
    format!(
        "#!/bin/bash\n\
         # One cell of the experiment grid per array task; re-submitting skips finished cells.\n\
         #SBATCH --job-name=unioma\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --cpus-per-task=4\n\
         #SBATCH --time=04:00:00\n\
         #SBATCH --output={out}/slurm-%A_%a.log\n\
         set -euo pipefail\n\
         {binary} experiment {file}{seeds} --out {out} --shard ${{SLURM_ARRAY_TASK_ID}}/{cells} --jobs 1\n",
        last = cells.saturating_sub(1),
        out = out.display(),
        file = file.display(),
    )
}
