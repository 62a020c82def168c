//! `unioma data generate` and `unioma data inspect`.

use std::path::PathBuf;
use std::time::Instant;

use clap::{Args, Subcommand};
use unioma_data::push::{generate, PushConfig};
use unioma_data::{write_dataset, Dataset, TargetData};

use crate::error::CliError;

/// Which data command.
#[derive(Debug, Subcommand)]
pub enum DataCommand {
    /// Generate a dataset in the project's format.
    Generate(GenerateArgs),
    /// Print a dataset's modalities, targets, splits, statistics and provenance.
    Inspect {
        /// The dataset folder.
        dir: PathBuf,
    },
}

/// Arguments of `unioma data generate`.
#[derive(Debug, Args)]
pub struct GenerateArgs {
    /// Generator: `push-builtin` (planar pushing, built in; no Python).
    name: String,
    /// Samples (rounded up to whole trajectories).
    #[arg(long, default_value_t = 2000)]
    samples: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

/// Runs a data command.
pub fn run(which: DataCommand) -> Result<(), CliError> {
    match which {
        DataCommand::Generate(a) => {
            if a.name != "push-builtin" {
                return Err(CliError::Usage(format!(
                    "unknown generator '{}': available is push-builtin (the MuJoCo generators push, vfd, vip and vat are not built yet)",
                    a.name
                )));
            }
            let t = Instant::now();
            let (manifest, splits) = generate(&PushConfig {
                samples: a.samples,
                seed: a.seed,
                ..Default::default()
            })?;
            let gen_s = t.elapsed().as_secs_f64();
            write_dataset(&a.out, &manifest, &splits)?;
            let sizes: Vec<String> = manifest
                .splits
                .iter()
                .map(|(k, v)| format!("{k} {v}"))
                .collect();
            println!(
                "wrote {} ({}) to {} in {:.3} s (generation {:.3} s)",
                manifest.name,
                sizes.join(", "),
                a.out.display(),
                t.elapsed().as_secs_f64(),
                gen_s
            );
            Ok(())
        }
        DataCommand::Inspect { dir } => inspect(&dir),
    }
}

fn inspect(dir: &std::path::Path) -> Result<(), CliError> {
    let ds = Dataset::open(dir)?;
    let m = &ds.manifest;
    println!("{} ({})", m.name, dir.display());
    println!(
        "provenance: {} v{}, seed {}, parameters {}",
        m.provenance.generator, m.provenance.version, m.provenance.seed, m.provenance.parameters
    );
    let sizes: Vec<String> = m.splits.iter().map(|(k, v)| format!("{k} {v}")).collect();
    println!("splits: {}", sizes.join(", "));
    let first = if m.splits.contains_key("train") {
        "train".to_string()
    } else {
        m.splits.keys().next().cloned().unwrap_or_default()
    };
    let split = ds.load(&first)?;
    println!("modalities (statistics on '{first}'):");
    for spec in &m.modalities {
        let t = &split.modalities[&spec.name];
        let vals: Vec<f64> = t
            .iter()
            .filter(|v| !v.is_nan())
            .map(|&v| v as f64)
            .collect();
        let nan = t.len() - vals.len();
        let mean = vals.iter().sum::<f64>() / vals.len().max(1) as f64;
        let sd = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / vals.len().max(1) as f64)
            .sqrt();
        let (lo, hi) = vals
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        println!(
            "  {:<10} {:<7} shape {:?}  mean {mean:.4}  std {sd:.4}  min {lo:.4}  max {hi:.4}  missing {:.2} %",
            spec.name,
            format!("{:?}", spec.kind).to_lowercase(),
            spec.shape,
            100.0 * nan as f64 / t.len().max(1) as f64
        );
    }
    println!("targets:");
    for spec in &m.targets {
        let summary = match &split.targets[&spec.name] {
            TargetData::Values(v) => {
                let mean = v.iter().map(|&x| x as f64).sum::<f64>() / v.len().max(1) as f64;
                format!("shape {:?}, mean {mean:.4}", spec.shape)
            }
            TargetData::Labels(l) => {
                let mut distinct: Vec<i64> = l.to_vec();
                distinct.sort_unstable();
                distinct.dedup();
                format!("{} distinct values in '{first}'", distinct.len())
            }
        };
        println!(
            "  {:<13} {:<10} {summary}",
            spec.name,
            format!("{:?}", spec.kind).to_lowercase()
        );
    }
    Ok(())
}
