//! Experiment files: a grid of datasets x methods x seeds sharing one training config; every
//! cell is a run folder. Re-running skips finished cells (their `eval.json` exists, parses and
//! matches its digest) and redoes broken ones; a cell another process is running is left to it
//! (each cell is locked while it runs); `--shard i/n` picks a deterministic subset for array jobs.
//!
//! ```toml
//! name = "builtin"
//! seeds = 3
//! methods = ["pairwise", "pairwise+gw"]
//! [train]                 # any training config keys, shared by every cell
//! optim = { epochs = 5, batch_size = 128 }
//! [[datasets]]
//! name = "push"
//! set = ["data.builtin.samples=2000"]
//! ```
//!
//! Optional `[sweep]` (config key -> list of values; several keys = their product) and
//! `[select]` (`metric` = `val_loss` | `retrieval_map` | `probe:<target>`): every
//! (dataset, method, sweep point, seed) is a cell `DIR/<dataset>/<method>/<key>=<value>/seed-k`,
//! and the report selects per (dataset, method) on validation ([`crate::sweep`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};
use unioma_train::trainer::Trainer;
use unioma_train::TrainConfig;

use crate::evaluate::{evaluate_trainer, EvalReport};
use crate::sweep::{label, points, Metric, Plan, SweepPoint};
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
    /// Sweep: config key -> list of values ([`crate::sweep::points`]); empty: no sweep.
    #[serde(default)]
    pub sweep: toml::Table,
    /// Selection rule of a sweep (default `val_loss`).
    #[serde(default)]
    pub select: Option<crate::sweep::SelectSpec>,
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
    /// Sweep point (key -> value label); empty outside a sweep.
    pub sweep: std::collections::BTreeMap<String, String>,
}

impl Cell {
    /// Folder of the cell under the experiment's output folder.
    pub fn dir(&self, out: &Path) -> PathBuf {
        let mut d = out.join(&self.dataset).join(method_dir(&self.method));
        if let Some(point) = crate::sweep::folder(&self.sweep) {
            d = d.join(point);
        }
        d.join(format!("seed-{}", self.seed))
    }

    /// `dataset/method[/point]/seed k`, for messages.
    pub fn name(&self) -> String {
        match crate::sweep::folder(&self.sweep) {
            Some(p) => format!("{}/{}/{p}/seed {}", self.dataset, self.method, self.seed),
            None => format!("{}/{}/seed {}", self.dataset, self.method, self.seed),
        }
    }
}

/// The folder name of a method (`+` is spelled out).
pub fn method_dir(method: &str) -> String {
    method.replace('+', "_plus_")
}

impl ExperimentSpec {
    /// Reads an experiment file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = unioma_io::read_bounded_to_string(path)?;
        let spec: ExperimentSpec = toml::from_str(&text).map_err(|e| {
            ExperimentError::spec(
                path.display().to_string(),
                unioma_train::config::toml_message(&text, &e),
            )
        })?;
        spec.check()
            .map_err(|e| ExperimentError::spec(path.display().to_string(), e))?;
        Ok(spec)
    }

    /// The rules every experiment follows before any cell is made: at least one method, one
    /// dataset and one seed; names that are safe folder names (the one rule of
    /// [`unioma_io::validate_name`]: a cell folder never leaves the output folder); no
    /// dataset or method twice (they would share cell folders).
    pub fn check(&self) -> std::result::Result<(), String> {
        use unioma_io::NameKind;
        if self.methods.is_empty() || self.datasets.is_empty() {
            return Err("needs at least one method and one dataset".into());
        }
        if self.seeds == 0 {
            return Err("seeds = 0 makes no cells; give at least 1".into());
        }
        let name_err = |e: unioma_io::IoError| e.to_string();
        unioma_io::validate_name(NameKind::Experiment, &self.name).map_err(name_err)?;
        unioma_io::validate_unique_names(
            NameKind::Dataset,
            self.datasets.iter().map(|d| d.name.as_str()),
        )
        .map_err(name_err)?;
        unioma_io::validate_unique_names(NameKind::Method, self.methods.iter().map(String::as_str))
            .map_err(name_err)?;
        // Two spellings of one folder ("a+b" and "a_plus_b") would share it too, and method
        // names are read without case ("Pairwise" is "pairwise").
        unioma_io::validate_unique_names(
            NameKind::Method,
            self.methods
                .iter()
                .map(|m| method_dir(m).to_lowercase())
                .collect::<Vec<_>>()
                .iter()
                .map(String::as_str),
        )
        .map_err(|e| format!("{} (as a folder name)", name_err(e)))?;
        Ok(())
    }

    /// Every cell, in a fixed order (dataset, method, seed); every config is checked here, so
    /// a typo fails before the first run.
    pub fn cells(&self, seeds: Option<u64>, extra: &[String]) -> Result<Vec<Cell>> {
        if seeds == Some(0) {
            return Err(ExperimentError::spec(
                "--seeds",
                "0 seeds make no cells; give at least 1",
            ));
        }
        self.check()
            .map_err(|e| ExperimentError::spec(format!("experiment `{}`", self.name), e))?;
        self.check_size(seeds)?;
        let base = toml::to_string(&self.train).expect("a table serialises");
        let points = self.sweep_points()?;
        let mut out = Vec::new();
        for d in &self.datasets {
            for m in &self.methods {
                // Sweep points x seeds (one empty point without a sweep).
                let n_seeds = seeds.unwrap_or(self.seeds);
                for (point, seed) in points
                    .iter()
                    .flat_map(|p| (0..n_seeds).map(move |s| (p, s)))
                {
                    let mut sets = d.set.clone();
                    sets.extend(point.sets());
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
                        sweep: point.labels(),
                    });
                }
            }
        }
        // A dataset folder that is not there fails now, not at its first cell.
        let mut seen = std::collections::BTreeSet::new();
        for c in &out {
            if let Some(dir) = c
                .config
                .data
                .dir
                .as_ref()
                .filter(|d| seen.insert(d.to_path_buf()))
            {
                let manifest = dir.join("manifest.json");
                if !manifest.is_file() {
                    return Err(ExperimentError::spec(
                        format!("experiment `{}` dataset `{}`", self.name, c.dataset),
                        format!(
                            "data.dir {}: no dataset there ({} is missing)",
                            dir.display(),
                            manifest.display()
                        ),
                    ));
                }
            }
        }
        self.check_selection(&out)?;
        Ok(out)
    }
}

/// The most cells one grid may have: far more than any study runs, few enough that listing
/// them (a config each) stays small.
pub const MAX_CELLS: u128 = 100_000;

impl ExperimentSpec {
    /// Refuses a grid of more than [`MAX_CELLS`] cells before any is built (the count is
    /// datasets x methods x sweep points x seeds, without overflow).
    fn check_size(&self, seeds: Option<u64>) -> Result<()> {
        let sweep = self.sweep.values().fold(1u128, |acc, v| {
            acc.saturating_mul(v.as_array().map_or(1, |l| l.len().max(1)) as u128)
        });
        let n_seeds = seeds.unwrap_or(self.seeds) as u128;
        let cells = (self.datasets.len() as u128)
            .saturating_mul(self.methods.len() as u128)
            .saturating_mul(sweep)
            .saturating_mul(n_seeds);
        if cells > MAX_CELLS {
            return Err(ExperimentError::spec(
                if seeds.is_some() { "--seeds".to_string() } else { format!("experiment `{}`", self.name) },
                format!(
                    "the grid has {} datasets x {} methods x {sweep} sweep points x {n_seeds} seeds = {cells} cells; at most {MAX_CELLS} are run in one grid",
                    self.datasets.len(),
                    self.methods.len()
                ),
            ));
        }
        Ok(())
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
    /// Cells another process was running (or finished while this one ran): left to it.
    pub elsewhere: usize,
    /// Cells left because `stop_after` was reached.
    pub left: usize,
}

/// The finished report of a cell, if its `eval.json` exists, parses and matches its digest
/// (an edited or damaged report is not finished: the cell runs again).
pub fn finished(dir: &Path) -> Option<EvalReport> {
    crate::evaluate::read_report(dir).ok().flatten()
}

/// The lock of a cell, beside its folder (`.seed-0.lock`): the folder itself is cleared
/// under it when a broken cell starts again.
fn cell_lock(dir: &Path) -> Result<Option<unioma_io::FolderLock>> {
    let parent = dir.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| ExperimentError::io(parent, "creating", e))?;
    let name = dir.file_name().unwrap_or_default().to_string_lossy();
    match unioma_io::FolderLock::acquire_file(&parent.join(format!(".{name}.lock"))) {
        Ok(lock) => Ok(Some(lock)),
        Err(unioma_io::IoError::Locked { .. }) => Ok(None),
        Err(e) => Err(e.into()),
    }
}

/// What became of one cell.
enum CellRun {
    /// Trained and evaluated now.
    Ran(Box<EvalReport>),
    /// Another process is running it, or finished it meanwhile.
    Elsewhere,
}

fn run_cell(cell: &Cell, out: &Path) -> Result<CellRun> {
    let dir = cell.dir(out);
    let Some(_lock) = cell_lock(&dir)? else {
        return Ok(CellRun::Elsewhere);
    };
    // Checked again under the lock: another process may have finished it since the grid
    // was listed.
    if finished(&dir).is_some() {
        return Ok(CellRun::Elsewhere);
    }
    if dir.exists() {
        // A broken cell (killed before its eval.json, or a damaged one): start it again.
        std::fs::remove_dir_all(&dir).map_err(|e| ExperimentError::io(&dir, "clearing", e))?;
    }
    let mut t = Trainer::new(run_config(cell, out), &dir, false)?;
    t.run(None)?;
    let mut report = evaluate_trainer(&t, "test")?;
    report.sweep = cell.sweep.clone();
    report.validation = Some(crate::evaluate::validation_scores(&t)?);
    // Written last: its presence marks the cell finished.
    crate::evaluate::write_report(&dir, &report)?;
    Ok(CellRun::Ran(Box::new(report)))
}

/// The config a cell's run is trained with: the cell's, its TCK cache in the grid's folder.
fn run_config(cell: &Cell, out: &Path) -> TrainConfig {
    let mut config = cell.config.clone();
    if config.structure.tck_cache == unioma_train::config::TckCache::Default {
        // Cells of one dataset and seed fit the same TCK: fit it once for the grid.
        config.structure.tck_cache = unioma_train::config::TckCache::Folder(out.join("tck-cache"));
    }
    config
}

/// The first dotted key whose value differs between two TOML documents, with both values.
fn first_difference(
    a: &toml::Table,
    b: &toml::Table,
    prefix: &str,
) -> Option<(String, String, String)> {
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    for k in keys {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match (a.get(k), b.get(k)) {
            (Some(toml::Value::Table(x)), Some(toml::Value::Table(y))) => {
                if let Some(d) = first_difference(x, y, &key) {
                    return Some(d);
                }
            }
            (x, y) if x != y => {
                let show =
                    |v: Option<&toml::Value>| v.map_or("(unset)".to_string(), |v| v.to_string());
                return Some((key, show(x), show(y)));
            }
            _ => {}
        }
    }
    None
}

/// Refuses a finished cell whose run does not belong to the grid as it is now: trained with
/// another config (the spec or `--set` changed since) or on another version of its
/// dataset (`fingerprints`: each data folder's now). Its results would be reported under the
/// new spec.
fn check_finished(
    cell: &Cell,
    out: &Path,
    report: &EvalReport,
    fingerprints: &mut BTreeMap<PathBuf, String>,
) -> Result<()> {
    let dir = cell.dir(out);
    let path = dir.join("config.toml");
    let remedy = format!(
        "give another --out, or remove {} to train it again",
        dir.display()
    );
    let text = unioma_io::read_bounded_to_string(&path)?;
    let mut want = run_config(cell, out);
    let saved = TrainConfig::from_toml_with_overrides(&text, &path.display().to_string(), &[]).ok();
    if let Some(s) = &saved {
        // Where the TCK cache lies follows from how `--out` was spelled, not from the run.
        want.structure.tck_cache = s.structure.tck_cache.clone();
    }
    if saved.as_ref() != Some(&want) {
        let parse = |t: &str| t.parse::<toml::Table>().unwrap_or_default();
        let (key, old, new) = first_difference(&parse(&text), &parse(&want.to_toml()), "")
            .unwrap_or_else(|| ("(the file)".into(), "unreadable".into(), "a config".into()));
        return Err(ExperimentError::spec(
            format!("cell {}", cell.name()),
            format!(
                "finished with another config ({key} = {old} in {}, {new} now): the grid changed since it ran; {remedy}",
                path.display()
            ),
        ));
    }
    if let (Some(data_dir), Some(trained)) = (&want.data.dir, &report.dataset) {
        if !fingerprints.contains_key(data_dir) {
            let now = unioma_data::Dataset::open(data_dir)?
                .fingerprint()
                .to_string();
            fingerprints.insert(data_dir.clone(), now);
        }
        let now = &fingerprints[data_dir];
        if now != trained {
            return Err(ExperimentError::spec(
                format!("cell {}", cell.name()),
                format!(
                    "finished on another version of {} (fingerprint {trained}, now {now}); {remedy}",
                    data_dir.display()
                ),
            ));
        }
    }
    Ok(())
}

/// Refuses a grid whose (dataset, method) has sweep points while the folder holds plain seed
/// folders of it (or the other way round), from a run of the spec before a `[sweep]` was
/// added or removed: the report would take them for a point of the sweep.
fn check_layout(cells: &[Cell], out: &Path) -> Result<()> {
    let mut seen = std::collections::BTreeSet::new();
    for c in cells {
        let base = out.join(&c.dataset).join(method_dir(&c.method));
        if !seen.insert(base.clone()) {
            continue;
        }
        let swept = crate::sweep::folder(&c.sweep).is_some();
        let Ok(entries) = std::fs::read_dir(&base) else {
            continue;
        };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if !e.path().is_dir() || name.starts_with('.') {
                continue;
            }
            let plain_seed = name.starts_with("seed-");
            if swept == plain_seed {
                return Err(ExperimentError::spec(
                    format!("experiment folder {}", base.display()),
                    format!(
                        "holds {} (from a run {} a [sweep]), but this grid {} one: give another --out, or remove it",
                        e.path().display(),
                        if plain_seed { "without" } else { "with" },
                        if swept { "has" } else { "has no" }
                    ),
                ));
            }
        }
    }
    Ok(())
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
    check_layout(cells, out)?;
    let mut fingerprints = BTreeMap::new();
    let mut todo: Vec<&Cell> = Vec::new();
    for c in cells {
        match finished(&c.dir(out)) {
            Some(report) => check_finished(c, out, &report, &mut fingerprints)?,
            None => todo.push(c),
        }
    }
    let skipped = cells.len() - todo.len();
    let next = AtomicUsize::new(0);
    let started = AtomicUsize::new(0);
    let elsewhere = AtomicUsize::new(0);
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
                    Ok(CellRun::Elsewhere) => {
                        elsewhere.fetch_add(1, Ordering::SeqCst);
                        progress(&format!(
                            "{} is run (or was finished) by another process: skipped",
                            cell.name()
                        ));
                    }
                    Ok(CellRun::Ran(r)) => progress(&format!(
                        "{} done in {:.1} s: {}",
                        cell.name(),
                        t0.elapsed().as_secs_f64(),
                        crate::evaluate::summary_text(&r)
                            .lines()
                            .next()
                            .unwrap_or("")
                    )),
                    Err(e) => {
                        let e = ExperimentError::Cell {
                            cell: cell.name(),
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
    let reached = todo.len().min(limit);
    let elsewhere = elsewhere.into_inner();
    Ok(GridOutcome {
        ran: reached - elsewhere,
        skipped,
        elsewhere,
        left: todo.len() - reached,
    })
}

/// What a Slurm array script runs: the grid of `file` into `out`, one cell per array task,
/// with the options the emitting command was given.
#[derive(Debug, Clone)]
pub struct SlurmJob<'a> {
    /// The `unioma` binary.
    pub binary: &'a Path,
    /// The experiment file.
    pub file: &'a Path,
    /// The experiment folder (created if needed).
    pub out: &'a Path,
    /// Cells in the grid (one array task each).
    pub cells: usize,
    /// `--seeds`, when given.
    pub seeds: Option<u64>,
    /// `--set` overrides, in order.
    pub sets: &'a [String],
    /// The memory budget in force, in bytes.
    pub memory_budget: u64,
}

/// `path` made absolute (relative to the current folder) without resolving links, so the
/// script runs the same from any folder sbatch is called in.
fn absolute(path: &Path) -> Result<PathBuf> {
    std::path::absolute(path).map_err(|e| ExperimentError::io(path, "resolving", e))
}

/// One word for the shell: single-quoted where needed, so `$(...)`, spaces and quotes in a
/// path are never run or split.
fn quoted(what: &str, text: &str) -> Result<String> {
    shlex::try_quote(text)
        .map(|q| q.into_owned())
        .map_err(|_| ExperimentError::spec(what, format!("{text:?} holds a NUL byte")))
}

fn utf8<'p>(what: &str, p: &'p Path) -> Result<&'p str> {
    p.to_str()
        .ok_or_else(|| ExperimentError::spec(what, format!("{} is not valid UTF-8", p.display())))
}

/// A Slurm array script running one cell of the grid per array task: absolute, shell-quoted
/// paths (binary, experiment file, folder, logs) and the `--seeds`, `--set` and memory budget
/// the emitting command had.
pub fn slurm_script(job: &SlurmJob<'_>) -> Result<String> {
    let binary = absolute(job.binary)?;
    let file = absolute(job.file)?;
    let out = absolute(job.out)?;
    let out_text = utf8("--out", &out)?;
    // sbatch reads `#SBATCH` lines itself, without a shell: `%` starts a file-name pattern
    // there and quotes cannot be escaped.
    if let Some(c) = out_text
        .chars()
        .find(|c| matches!(c, '%' | '"' | '\\' | '\n' | '\r'))
    {
        return Err(ExperimentError::spec(
            "--out",
            format!("{out_text:?}: the character {c:?} cannot be written in an #SBATCH --output line; choose a folder without it"),
        ));
    }
    let mut args = vec![
        quoted("the unioma binary", utf8("the unioma binary", &binary)?)?,
        "experiment".to_string(),
        quoted("the experiment file", utf8("the experiment file", &file)?)?,
    ];
    if let Some(s) = job.seeds {
        args.push(format!("--seeds {s}"));
    }
    args.push(format!("--out {}", quoted("--out", out_text)?));
    for set in job.sets {
        args.push(format!("--set {}", quoted("--set", set)?));
    }
    args.push(format!("--memory-budget {}", job.memory_budget));
    args.push(format!(
        "--shard \"${{SLURM_ARRAY_TASK_ID}}/{}\" --jobs 1",
        job.cells
    ));
    Ok(format!(
        "#!/bin/bash\n\
         # One cell of the experiment grid per array task; re-submitting skips finished cells.\n\
         #SBATCH --job-name=unioma\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --cpus-per-task=4\n\
         #SBATCH --time=04:00:00\n\
         #SBATCH --output=\"{out_text}/slurm-%A_%a.log\"\n\
         set -euo pipefail\n\
         {command}\n",
        last = job.cells.saturating_sub(1),
        command = args.join(" "),
    ))
}

/// The dataset check of a sweep; the rest of the sweep is in [`crate::sweep`].
impl ExperimentSpec {
    /// With a sweep: every dataset has the selection metric (its manifest read, or the
    /// built-in generator's), checked before any cell runs.
    fn check_selection(&self, cells: &[Cell]) -> Result<()> {
        let Some(metric) = self.metric()? else {
            return Ok(());
        };
        for d in &self.datasets {
            let Some(cell) = cells.iter().find(|c| c.dataset == d.name) else {
                continue;
            };
            let cfg = &cell.config;
            let manifest = match &cfg.data.source() {
                unioma_train::config::DataSource::Builtin => {
                    // The smallest built-in set (three trajectories of four samples): only
                    // its manifest is read.
                    unioma_data::push::generate(&unioma_data::push::PushConfig {
                        samples: 12,
                        steps: 8,
                        ..Default::default()
                    })?
                    .0
                }
                unioma_train::config::DataSource::Folder(dir) => {
                    unioma_data::Dataset::open(dir)?.manifest
                }
            };
            let modalities = if !cfg.data.modalities.is_empty() {
                cfg.data.modalities.len()
            } else {
                manifest.modalities.len().max(cfg.data.builtin.widen)
            };
            metric.check(&manifest, modalities, &d.name)?;
        }
        Ok(())
    }
}

/// What an experiment file's `[sweep]` and `[select]` make of the grid (their parsing and
/// rules are [`crate::sweep`]'s).
impl ExperimentSpec {
    /// The sweep points of `[sweep]` (one empty point without a sweep).
    pub fn sweep_points(&self) -> Result<Vec<SweepPoint>> {
        if self.select.is_some() && self.sweep.is_empty() {
            return Err(ExperimentError::spec(
                format!("experiment `{}`", self.name),
                "[select] needs a [sweep] to select from",
            ));
        }
        points(&self.sweep, &format!("experiment `{}`", self.name))
    }

    /// The selection metric: `[select] metric`, `val_loss` by default; `None` without a
    /// sweep.
    pub fn metric(&self) -> Result<Option<Metric>> {
        if self.sweep.is_empty() {
            return Ok(None);
        }
        let name = self
            .select
            .as_ref()
            .map_or("val_loss", |s| s.metric.as_str());
        Metric::parse(name, &format!("experiment `{}`", self.name)).map(Some)
    }

    /// What `unioma report` needs to select the same way ([`PLAN_FILE`]).
    pub fn plan(&self) -> Result<Option<Plan>> {
        let Some(metric) = self.metric()? else {
            return Ok(None);
        };
        Ok(Some(Plan {
            sweep: self
                .sweep
                .iter()
                .map(|(k, v)| {
                    (
                        k.clone(),
                        v.as_array()
                            .map(|a| a.iter().map(label).collect())
                            .unwrap_or_default(),
                    )
                })
                .collect(),
            metric: metric.name(),
        }))
    }
}
