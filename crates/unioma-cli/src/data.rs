//! `unioma data generate` and `unioma data inspect`.

use std::path::PathBuf;
use std::time::Instant;

use clap::{Args, Subcommand};
use unioma_data::import::{ImportSpec, Source};
use unioma_data::push::{generate, PushConfig};
use unioma_data::{write_dataset, Dataset, ModalityKind, TargetData, TargetKind};

use crate::error::CliError;

/// Which data command.
#[derive(Debug, Subcommand)]
pub enum DataCommand {
    /// Generate a dataset in the project's format.
    Generate(GenerateArgs),
    /// Import data in another layout: `arrays` (per-modality .npy/.csv files).
    Import(ImportArgs),
    /// A PNG strip of sample frames: one row per image or series modality.
    Preview(PreviewArgs),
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

/// Arguments of `unioma data preview`.
#[derive(Debug, Args)]
pub struct PreviewArgs {
    /// The dataset folder.
    dir: PathBuf,
    /// Split to draw from.
    #[arg(long, default_value = "train")]
    split: String,
    /// Consecutive samples to show.
    #[arg(long, default_value_t = 8)]
    samples: usize,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
}

/// Grayscale tiles, one row per image or series modality: images as they are (first channel,
/// or the mean of three), series as heat maps (time down, variables across), each tile
/// min-max scaled over the row and enlarged to 64 pixels.
fn preview(a: PreviewArgs) -> Result<(), CliError> {
    const TILE: usize = 64;
    const GAP: usize = 4;
    let ds = Dataset::open(&a.dir)?;
    let split = ds.load(&a.split)?;
    let k = a.samples.min(split.n);
    if k == 0 {
        return Err(CliError::Usage(
            "nothing to preview: --samples 0 or an empty split".into(),
        ));
    }
    let mut rows: Vec<(String, Vec<Vec<f32>>, usize, usize)> = Vec::new();
    for spec in &ds.manifest.modalities {
        let t = &split.modalities[&spec.name];
        let (h, w) = match spec.kind {
            ModalityKind::Image => (spec.shape[1], spec.shape[2]),
            ModalityKind::Series => (spec.shape[0], spec.shape[1]),
            ModalityKind::Vector => continue,
        };
        let per = t.len() / split.n;
        let channels = per / (h * w);
        let tiles = (0..k)
            .map(|i| {
                let s = &t.as_slice().expect("standard layout")[i * per..(i + 1) * per];
                (0..h * w)
                    .map(|p| {
                        let c = if spec.kind == ModalityKind::Image && channels == 3 {
                            3
                        } else {
                            1
                        };
                        (0..c).map(|ch| s[ch * h * w + p]).sum::<f32>() / c as f32
                    })
                    .collect()
            })
            .collect();
        rows.push((spec.name.clone(), tiles, h, w));
    }
    if rows.is_empty() {
        return Err(CliError::Usage(
            "the dataset has no image or series modality to draw".into(),
        ));
    }
    let width = k * (TILE + GAP) + GAP;
    let height = rows.len() * (TILE + GAP) + GAP;
    let mut px = vec![255u8; width * height];
    for (r, (_, tiles, h, w)) in rows.iter().enumerate() {
        let vals = tiles.iter().flatten().filter(|v| v.is_finite());
        let (lo, hi) = vals.fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
        let span = if hi > lo { hi - lo } else { 1.0 };
        for (c, tile) in tiles.iter().enumerate() {
            for y in 0..TILE {
                for x in 0..TILE {
                    let v = tile[(y * h / TILE) * w + x * w / TILE];
                    let g = if v.is_finite() {
                        (255.0 * (v - lo) / span).round() as u8
                    } else {
                        128
                    };
                    px[(GAP + r * (TILE + GAP) + y) * width + GAP + c * (TILE + GAP) + x] = g;
                }
            }
        }
    }
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, width as u32, height as u32);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc
            .write_header()
            .map_err(|e| CliError::Usage(format!("PNG encoding failed: {e}")))?;
        w.write_image_data(&px)
            .map_err(|e| CliError::Usage(format!("PNG encoding failed: {e}")))?;
    }
    crate::arrays::write_atomic(&a.out, |f| std::io::Write::write_all(f, &bytes))?;
    let names: Vec<&str> = rows.iter().map(|r| r.0.as_str()).collect();
    println!(
        "wrote {} ({} samples of '{}'; rows: {})",
        a.out.display(),
        k,
        a.split,
        names.join(", ")
    );
    Ok(())
}

/// Arguments of `unioma data import`.
#[derive(Debug, Args)]
pub struct ImportArgs {
    /// Layout: `arrays` (the HDF5 readers `vision-touch` and `push` are not built yet).
    layout: String,
    /// A modality: NAME=PATH[:image|series|vector] (.npy or .csv); kind inferred from rank.
    #[arg(long = "modality", required = true)]
    modalities: Vec<String>,
    /// A target: NAME=PATH:regression|class|group.
    #[arg(long = "target")]
    targets: Vec<String>,
    /// Group ids per sample (trajectory, object); splits never share a group.
    #[arg(long)]
    group: Option<PathBuf>,
    /// Fractions of groups for train, val and test.
    #[arg(long, value_delimiter = ',', default_value = "0.7,0.15,0.15")]
    split_by_group: Vec<f64>,
    /// Seed of the split.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Dataset name.
    #[arg(long, default_value = "imported")]
    name: String,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

fn parse_source<K>(
    arg: &str,
    what: &str,
    kind: impl Fn(Option<&str>) -> Result<K, String>,
) -> Result<Source<K>, CliError> {
    let (name, rest) = arg
        .split_once('=')
        .ok_or_else(|| CliError::Usage(format!("--{what} '{arg}': expected NAME=PATH[:kind]")))?;
    let (path, k) = match rest.rsplit_once(':') {
        Some((p, k)) if !k.contains('/') => (p, Some(k)),
        _ => (rest, None),
    };
    if name.is_empty() || path.is_empty() {
        return Err(CliError::Usage(format!(
            "--{what} '{arg}': expected NAME=PATH[:kind]"
        )));
    }
    Ok(Source {
        name: name.to_string(),
        path: PathBuf::from(path),
        kind: kind(k).map_err(|e| CliError::Usage(format!("--{what} '{arg}': {e}")))?,
    })
}

fn import(a: ImportArgs) -> Result<(), CliError> {
    if a.layout != "arrays" {
        return Err(CliError::Usage(format!(
            "unknown layout '{}': available is arrays (the HDF5 readers vision-touch and push are not built yet)",
            a.layout
        )));
    }
    let modalities = a
        .modalities
        .iter()
        .map(|m| {
            parse_source(m, "modality", |k| match k {
                None => Ok(None),
                Some("image") => Ok(Some(ModalityKind::Image)),
                Some("series") => Ok(Some(ModalityKind::Series)),
                Some("vector") => Ok(Some(ModalityKind::Vector)),
                Some(o) => Err(format!(
                    "unknown modality kind '{o}' (image, series or vector)"
                )),
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let targets = a
        .targets
        .iter()
        .map(|t| {
            parse_source(t, "target", |k| match k {
                Some("regression") => Ok(TargetKind::Regression),
                Some("class") => Ok(TargetKind::Class),
                Some("group") => Ok(TargetKind::Group),
                Some(o) => Err(format!(
                    "unknown target kind '{o}' (regression, class or group)"
                )),
                None => Err("a target needs its kind: NAME=PATH:regression|class|group".into()),
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let split = match a.split_by_group.as_slice() {
        [tr, va, te] => (*tr, *va, *te),
        other => {
            return Err(CliError::Usage(format!(
                "--split-by-group needs three fractions, got {}",
                other.len()
            )))
        }
    };
    let (manifest, splits) = unioma_data::import::import(&ImportSpec {
        name: a.name,
        modalities,
        targets,
        group: a.group,
        split,
        seed: a.seed,
    })?;
    write_dataset(&a.out, &manifest, &splits)?;
    println!(
        "wrote {} ({}) to {}",
        manifest.name,
        split_sizes(&manifest),
        a.out.display()
    );
    Ok(())
}

/// `train 700, val 150, test 150`-style summary of a manifest's splits.
fn split_sizes(m: &unioma_data::Manifest) -> String {
    m.splits
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect::<Vec<_>>()
        .join(", ")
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
            println!(
                "wrote {} ({}) to {} in {:.3} s (generation {:.3} s)",
                manifest.name,
                split_sizes(&manifest),
                a.out.display(),
                t.elapsed().as_secs_f64(),
                gen_s
            );
            Ok(())
        }
        DataCommand::Import(a) => import(a),
        DataCommand::Preview(a) => preview(a),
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
    println!("splits: {}", split_sizes(m));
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
