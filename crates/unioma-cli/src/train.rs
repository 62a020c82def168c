//! `unioma train`: one run of the trainer into a run folder.

use std::path::{Path, PathBuf};

use clap::Args;
use unioma_train::config::TckCache;
use unioma_train::{trainer, TrainConfig};

use crate::error::CliError;

/// Arguments of `unioma train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// TOML config (every key optional; unknown keys are errors). Without it: the defaults.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override one config key, e.g. `--set optim.lr=3e-4 --set objective.name=symile+gw`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Run folder (config, log.jsonl, checkpoint.bin, summary.json).
    #[arg(long, default_value = "runs/unioma-default")]
    out: PathBuf,
    /// Continue the run in `--out` from its checkpoint (same config required).
    #[arg(long)]
    resume: bool,
    /// Replace a run in `--out` that was made with a different config (refused without it).
    #[arg(long)]
    force: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Print the effective config (defaults, file and overrides) as TOML and exit.
    #[arg(long)]
    print_config: bool,
    /// Print the config reference (every key, its type, default and meaning; `docs/config.md`)
    /// and exit; with a KEY (`structure.couplings`, or a section: `structure`), that key only.
    #[arg(long, value_name = "KEY", num_args = 0..=1, default_missing_value = "")]
    explain: Option<String>,
    /// Skip the test summary (the frozen encoders before and after training).
    #[arg(long)]
    no_eval: bool,
}

/// Refuses to start a fresh run in a folder that holds a run (its `config.toml` and a
/// checkpoint or summary) made with another config: that run's weights, log and summary would be
/// replaced. The same config (a rerun) is allowed, and so is a run that failed before its
/// first checkpoint (nothing trained to lose: the corrected config simply replaces it);
/// `--force` replaces, `--resume` continues.
fn refuse_overwrite(out: &Path, cfg: &TrainConfig) -> Result<(), CliError> {
    let path = out.join("config.toml");
    let trained = out.join(unioma_train::trainer::checkpoint::FILE).exists()
        || out.join("summary.json").exists();
    // A run that failed (its `failed.json` says why) is replaced by the corrected one.
    if !path.exists() || !trained || out.join(FAILED_FILE).exists() {
        return Ok(());
    }
    let text = unioma_io::read_bounded_to_string(&path)?;
    let same = TrainConfig::from_toml_with_overrides(&text, &path.display().to_string(), &[])
        .is_ok_and(|saved| &saved == cfg);
    if same {
        return Ok(());
    }
    let what = if out.join("summary.json").exists() {
        "a finished run"
    } else {
        "a run"
    };
    Err(CliError::Usage(format!(
        "--out {}: holds {what} with a different config ({}); pass --force to replace it, or --resume with its config to continue it",
        out.display(),
        path.display()
    )))
}

/// Written into a run folder when training fails after it started: the error and the step.
/// A fresh run into the folder replaces that run without `--force`.
const FAILED_FILE: &str = "failed.json";

/// Runs `unioma train`.
pub fn train(a: TrainArgs) -> Result<(), CliError> {
    if let Some(key) = &a.explain {
        let key = (!key.is_empty()).then_some(key.as_str());
        print!("{}", unioma_train::config::explain(key)?);
        return Ok(());
    }
    let mut cfg = TrainConfig::load(a.config.as_deref(), &a.sets)?;
    if cfg.structure.tck_cache == TckCache::Default {
        // A later run of the same data and seed (the README's main command again, another
        // objective) reads the fitted TCK instead of fitting it.
        let root = a.out.parent().unwrap_or(std::path::Path::new("."));
        cfg.structure.tck_cache = TckCache::Folder(root.join(".tck-cache"));
    }
    if a.print_config {
        print!("{}", cfg.to_toml());
        return Ok(());
    }
    if !a.resume && !a.force {
        refuse_overwrite(&a.out, &cfg)?;
    }
    // A device this binary or machine lacks fails here, before anything is written.
    unioma_train::device::open(cfg.optim.device)?;
    if cfg.optim.threads > 0 {
        // One run per process: burn's kernels (on rayon's global pool) get the same count as
        // the run's solver pool. Fails only if a pool exists already, which then stays.
        let _ = rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.optim.threads)
            .build_global();
    }
    let registry = unioma_train::objectives::Registry::builtin();
    let method = registry.method(&cfg.objective.name)?;
    eprintln!(
        "training {} ({}{}) on {} for {} epochs, batch {}, on {}, into {}",
        cfg.objective.name,
        method.entry.name,
        if method.gw { " + GW" } else { "" },
        cfg.data.source(),
        cfg.optim.epochs,
        cfg.optim.batch_size,
        cfg.optim.device.name(),
        a.out.display()
    );
    let mut t = trainer::Trainer::new(cfg, &a.out, a.resume)?;
    if let Some(h) = t.took_over_from() {
        eprintln!(
            "note: {} was locked by a process that ended without releasing it ({h}); taken over",
            a.out.display()
        );
    }
    let eval = !a.no_eval && t.data.splits.contains_key("test");
    // The untrained encoders of the same seed: what training has to beat.
    let before = (eval && t.state.step == 0)
        .then(|| unioma_experiments::evaluate::evaluate_trainer_short(&t, "test"))
        .transpose()?;
    let failed = a.out.join(FAILED_FILE);
    if failed.exists() {
        std::fs::remove_file(&failed).map_err(|e| CliError::Io {
            path: failed.clone(),
            action: "remove",
            source: e,
        })?;
    }
    let summary = match t.run(None) {
        Ok(s) => s,
        Err(e) => {
            let record = serde_json::json!({
                "error": e.to_string(),
                "step": t.state.step,
                "checkpoint": a.out.join(unioma_train::trainer::checkpoint::FILE).exists(),
            });
            // Best effort: the error itself is what the user must see.
            let _ = unioma_io::write_atomic(&failed, record.to_string().as_bytes());
            return Err(e.into());
        }
    };
    let after = eval
        .then(|| unioma_experiments::evaluate::evaluate_trainer_short(&t, "test"))
        .transpose()?;
    let test_gw = if eval {
        t.split_losses("test")?.gw
    } else {
        Vec::new()
    };
    if let Some(r) = &after {
        let json = serde_json::to_string_pretty(r).expect("report serialises");
        unioma_io::write_atomic(&a.out.join("eval-test.json"), json.as_bytes())?;
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string(&summary).expect("summary serialises")
        );
        return Ok(());
    }
    for e in &summary.epochs {
        let lam: Vec<String> = e.lambda.iter().map(|l| format!("{l:.3}")).collect();
        let gw: Vec<String> = e.val_gw.iter().map(|g| format!("{g:.4}")).collect();
        println!(
            "epoch {:>3}  train loss {:.4}  val contrastive {:.4}  val GW [{}]  lambda [{}]  {:.1} s ({:.0} samples/s)",
            e.epoch, e.train_loss, e.val_contrastive, gw.join(" "), lam.join(" "), e.seconds, e.samples_per_second
        );
    }
    let lam: Vec<String> = summary
        .modalities
        .iter()
        .zip(&summary.lambda)
        .map(|(m, l)| format!("{m} {l:.3}"))
        .collect();
    println!("modality weights (sensor importance): {}", lam.join(", "));
    if let Some(after) = &after {
        println!(
            "test split, frozen encoders{}:",
            if before.is_some() {
                " (untrained -> trained)"
            } else {
                ""
            }
        );
        for line in test_lines(before.as_ref(), after) {
            println!("  {line}");
        }
        let gw: Vec<String> = summary
            .modalities
            .iter()
            .zip(&test_gw)
            .map(|(m, g)| format!("{m} {g:.4}"))
            .collect();
        println!("  GW(C*, K_z) per modality: {}", gw.join(", "));
    }
    println!(
        "run written to {} ({} steps)",
        summary.out.display(),
        summary.steps
    );
    Ok(())
}

/// One line per score of the test report, with the untrained value before it when known.
fn test_lines(
    before: Option<&unioma_experiments::evaluate::EvalReport>,
    after: &unioma_experiments::evaluate::EvalReport,
) -> Vec<String> {
    let pair = |b: Option<f64>, a: f64, digits: usize| match b {
        Some(b) => format!("{b:.digits$} -> {a:.digits$}"),
        None => format!("{a:.digits$}"),
    };
    let mut out = Vec::new();
    for (k, v) in &after.regression {
        let b = before.and_then(|r| r.regression.get(k)).map(|x| x.mse);
        out.push(format!(
            "{k}: probe MSE {} (lower is better)",
            pair(b, v.mse, 4)
        ));
    }
    for (k, v) in &after.classification {
        let b = before.and_then(|r| r.classification.get(k)).copied();
        out.push(format!("{k}: probe accuracy {} %", pair(b, *v, 1)));
    }
    for (k, v) in &after.pair_discrimination {
        let b = before.and_then(|r| r.pair_discrimination.get(k)).copied();
        out.push(format!("{k}: same-group pairs {} %", pair(b, *v, 1)));
    }
    let mean_map = |r: &unioma_experiments::evaluate::EvalReport| {
        (!r.retrieval.is_empty())
            .then(|| r.retrieval.iter().map(|x| x.map).sum::<f64>() / r.retrieval.len() as f64)
    };
    if let Some(a) = mean_map(after) {
        out.push(format!(
            "cross-modal retrieval mAP {}",
            pair(before.and_then(mean_map), a, 3)
        ));
    }
    out
}
