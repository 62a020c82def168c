//! `unioma train`: one run of the trainer into a run folder.

use std::path::{Path, PathBuf};

use clap::Args;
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
}

/// Refuses to start a fresh run in a folder that holds a run (its `config.toml`) made with
/// another config: that run's weights, log and summary would be replaced. The same config
/// (a rerun) is allowed; `--force` replaces, `--resume` continues.
fn refuse_overwrite(out: &Path, cfg: &TrainConfig) -> Result<(), CliError> {
    let path = out.join("config.toml");
    if !path.exists() {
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

/// Runs `unioma train`.
pub fn train(a: TrainArgs) -> Result<(), CliError> {
    let cfg = TrainConfig::load(a.config.as_deref(), &a.sets)?;
    if a.print_config {
        print!("{}", cfg.to_toml());
        return Ok(());
    }
    if !a.resume && !a.force {
        refuse_overwrite(&a.out, &cfg)?;
    }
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
        "training {} ({}{}) on {} for {} epochs, batch {}, into {}",
        cfg.objective.name,
        method.entry.name,
        if method.gw { " + GW" } else { "" },
        cfg.data.source,
        cfg.optim.epochs,
        cfg.optim.batch_size,
        a.out.display()
    );
    let summary = trainer::train(cfg, &a.out, a.resume)?;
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
    println!(
        "run written to {} ({} steps)",
        summary.out.display(),
        summary.steps
    );
    Ok(())
}
