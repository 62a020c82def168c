//! `unioma eval`, `unioma experiment` and `unioma report`.

use std::path::PathBuf;

use clap::Args;
use unioma_experiments::grid::{
    parse_shard, run_cells, shard, slurm_script, ExperimentSpec, SlurmJob,
};
use unioma_experiments::{evaluate, report};

use crate::error::CliError;

/// Arguments of `unioma eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Run folder (from `unioma train`).
    run: PathBuf,
    /// Split scored (probes are fitted on train, penalties chosen on val).
    #[arg(long, default_value = "test")]
    split: String,
    /// Also write the report to this JSON file (default: RUN/eval-SPLIT.json).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the report as JSON instead of the summary.
    #[arg(long)]
    json: bool,
}

/// Runs `unioma eval`.
pub fn eval(a: EvalArgs) -> Result<(), CliError> {
    let r = evaluate::evaluate(&a.run, &a.split)?;
    let json = serde_json::to_string_pretty(&r).expect("report serialises");
    let out = a
        .out
        .unwrap_or_else(|| a.run.join(format!("eval-{}.json", a.split)));
    unioma_io::write_atomic(&out, json.as_bytes())?;
    if a.json {
        println!("{json}");
    } else {
        println!("{}", evaluate::summary_text(&r));
        println!("report written to {}", out.display());
    }
    Ok(())
}

/// Arguments of `unioma experiment`.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// Experiment file (TOML: name, seeds, methods, [train], [[datasets]], optional [sweep]
    /// and [select]).
    file: PathBuf,
    /// Seeds per cell (overrides the file).
    #[arg(long)]
    seeds: Option<u64>,
    /// Run only shard i of n (0-based), e.g. `--shard 3/10` in an array job.
    #[arg(long)]
    shard: Option<String>,
    /// Cells run at the same time.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Output folder (default: experiments/out/NAME).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Training config overrides for every cell, after the file's.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Write OUT/slurm.sh (one array task per cell) instead of running.
    #[arg(long)]
    emit_slurm: bool,
    /// Then write the report into OUT/report.
    #[arg(long)]
    report: bool,
}

/// Runs `unioma experiment`.
pub fn experiment(a: ExperimentArgs) -> Result<(), CliError> {
    // Checked before anything is read or written.
    if a.jobs == 0 {
        return Err(CliError::Usage(
            "--jobs 0: at least one cell must run at a time".into(),
        ));
    }
    let shard_of = a.shard.as_deref().map(parse_shard).transpose()?;
    if a.report && shard_of.is_some() {
        return Err(CliError::Usage(
            "--report with --shard: one shard's cells are not the grid; run `unioma report OUT` once every shard has finished".into(),
        ));
    }
    if a.emit_slurm && shard_of.is_some() {
        return Err(CliError::Usage(
            "--shard with --emit-slurm: the script gives each array task its own shard; leave --shard out".into(),
        ));
    }
    let spec = ExperimentSpec::load(&a.file)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("experiments/out").join(&spec.name));
    let cells = spec.cells(a.seeds, &a.sets)?;
    // A sweep: record the swept keys and the selection rule for `unioma report OUT`.
    if let Some(plan) = spec.plan()? {
        plan.write(&out)?;
    }
    if a.emit_slurm {
        std::fs::create_dir_all(&out).map_err(|e| CliError::Io {
            path: out.clone(),
            action: "create",
            source: e,
        })?;
        let bin = std::env::current_exe().map_err(|e| CliError::Io {
            path: "the unioma binary".into(),
            action: "locate",
            source: e,
        })?;
        let script = slurm_script(&SlurmJob {
            binary: &bin,
            file: &a.file,
            out: &out,
            cells: cells.len(),
            seeds: a.seeds,
            sets: &a.sets,
            memory_budget: unioma_io::budget::budget()?,
        })?;
        let path = out.join("slurm.sh");
        unioma_io::write_atomic(&path, script.as_bytes())?;
        println!(
            "{} cells; submit with: sbatch {}",
            cells.len(),
            path.display()
        );
        return Ok(());
    }
    let total = cells.len();
    let mine = match shard_of {
        Some(s) => shard(cells, s),
        None => cells,
    };
    eprintln!(
        "experiment {}: {} of {total} cells here, into {}",
        spec.name,
        mine.len(),
        out.display()
    );
    let outcome = run_cells(&mine, &out, a.jobs, None, &|line| eprintln!("{line}"))?;
    if outcome.elsewhere > 0 {
        println!(
            "{} cells run, {} already finished, {} left to another process running them",
            outcome.ran, outcome.skipped, outcome.elsewhere
        );
    } else {
        println!(
            "{} cells run, {} already finished",
            outcome.ran, outcome.skipped
        );
    }
    if a.report {
        let w = report::report(
            &out,
            &out.join("report"),
            &format!("Experiment {}", spec.name),
        )?;
        warn_incomplete(&w);
        println!(
            "report: {} ({} figures)",
            w.markdown.display(),
            w.figures.len()
        );
    }
    Ok(())
}

/// Says on stderr which cells the tables leave out for want of an `eval.json`.
fn warn_incomplete(w: &report::Written) {
    if !w.incomplete.is_empty() {
        eprintln!(
            "warning: {} cell folders have no eval.json and are left out of the tables (listed in {}):",
            w.incomplete.len(),
            w.markdown.display()
        );
        for p in &w.incomplete {
            eprintln!("  {}", p.display());
        }
    }
}

/// Arguments of `unioma report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Experiment output folder (its cells' eval.json files).
    dir: PathBuf,
    /// Where the tables and figures go (default: DIR/report).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Title of the page.
    #[arg(long, default_value = "Results")]
    title: String,
}

/// Runs `unioma report`.
pub fn report_cmd(a: ReportArgs) -> Result<(), CliError> {
    let out = a.out.unwrap_or_else(|| a.dir.join("report"));
    let w = report::report(&a.dir, &out, &a.title)?;
    warn_incomplete(&w);
    println!("tables: {} and {}", w.markdown.display(), w.csv.display());
    for f in &w.figures {
        println!("figure: {} (+ .svg)", f.display());
    }
    Ok(())
}
