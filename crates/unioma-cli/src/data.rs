//! `unioma data generate` and `unioma data inspect`.

use std::path::{Path, PathBuf};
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
    /// Retrieval difficulty before training: mAP of a linear CCA on raw features (fitted on
    /// train) for each modality pair, against chance.
    Baseline(BaselineArgs),
    /// Print a dataset's modalities, targets, splits, statistics and provenance.
    Inspect {
        /// The dataset folder.
        dir: PathBuf,
    },
}

/// Arguments of `unioma data generate`.
#[derive(Debug, Args)]
pub struct GenerateArgs {
    /// Generator: `push-builtin` (planar pushing, built in; no Python), `gap` (the controlled
    /// structural-gap set: one modality with latent clusters the others lack; built in), or a
    /// MuJoCo stand-in
    /// run in Python (`generators/`, its venv set up on first use): `push`, `vfd`, `vip`,
    /// `vat` (objects: vision, impact audio, tactile imprints).
    name: String,
    /// Samples (rounded up to whole trajectories; `vat`: to whole objects of 4 samples).
    #[arg(long, default_value_t = 2000)]
    samples: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Replace a dataset already in `--out` (refused without it).
    #[arg(long)]
    force: bool,
    /// `vfd` only: also write the Vision&Touch HDF5 chunk layout into this folder.
    #[arg(long)]
    vision_touch: Option<PathBuf>,
    /// `gap` only: latent clusters of the clustered modality (default 4).
    #[arg(long)]
    clusters: Option<usize>,
    /// `gap` only: add a pure-noise modality `noise`, independent of everything.
    #[arg(long)]
    noise_modality: bool,
    /// The MuJoCo generators' folder (the repository's `generators/`); default:
    /// `UNIOMA_GENERATORS`, then `share/unioma/generators` beside the binary's folder, then
    /// `./generators`.
    #[arg(long)]
    generators: Option<PathBuf>,
}

/// `unioma data generate gap`: the controlled structural-gap set (`unioma_data::gap`).
fn generate_gap(a: &GenerateArgs) -> Result<(), CliError> {
    if a.vision_touch.is_some() {
        return Err(CliError::Usage(
            "--vision-touch is an option of the vfd generator".into(),
        ));
    }
    refuse_existing(&a.out, a.force)?;
    let t = Instant::now();
    let defaults = unioma_data::gap::GapConfig::default();
    let (manifest, splits) = unioma_data::gap::generate(&unioma_data::gap::GapConfig {
        samples: a.samples,
        seed: a.seed,
        clusters: a.clusters.unwrap_or(defaults.clusters),
        noise_modality: a.noise_modality,
        ..defaults
    })?;
    let _lock = claim_out(&a.out, a.force)?;
    write_dataset(&a.out, &manifest, &splits)?;
    println!(
        "wrote {} ({}; modalities {}) to {} in {:.3} s",
        manifest.name,
        split_sizes(&manifest),
        manifest
            .modalities
            .iter()
            .map(|m| m.name.as_str())
            .collect::<Vec<_>>()
            .join(", "),
        a.out.display(),
        t.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Arguments of `unioma data baseline`.
#[derive(Debug, Args)]
pub struct BaselineArgs {
    /// The dataset folder.
    dir: PathBuf,
    /// Directions as QUERY:GALLERY modality names (repeat, or comma-separate); default: all.
    #[arg(long, value_delimiter = ',')]
    pairs: Vec<String>,
    /// Principal components kept per modality.
    #[arg(long, default_value_t = 64)]
    pca: usize,
    /// Canonical directions used for retrieval.
    #[arg(long, default_value_t = 16)]
    dims: usize,
    /// Ridge on each covariance (relative to its mean variance).
    #[arg(long, default_value_t = 1e-3)]
    ridge: f64,
    /// Split to retrieve in.
    #[arg(long, default_value = "test")]
    split: String,
    /// Print one JSON array instead of a table.
    #[arg(long)]
    json: bool,
}

fn baseline(a: BaselineArgs) -> Result<(), CliError> {
    use unioma_experiments::baseline::{raw_retrieval, RawRetrievalOptions};
    let pairs = a
        .pairs
        .iter()
        .map(|p| match p.split_once(':') {
            Some((q, g)) if !q.is_empty() && !g.is_empty() => Ok((q.to_string(), g.to_string())),
            _ => Err(CliError::Usage(format!(
                "--pairs '{p}': expected QUERY:GALLERY, e.g. vision:audio"
            ))),
        })
        .collect::<Result<Vec<_>, _>>()?;
    let ds = Dataset::open(&a.dir)?;
    let rows = raw_retrieval(
        &ds,
        &RawRetrievalOptions {
            pairs,
            pca: a.pca,
            dims: a.dims,
            ridge: a.ridge,
            split: a.split.clone(),
            seed: 0,
        },
    )?;
    if a.json {
        println!("{}", serde_json::to_string(&rows).expect("rows serialise"));
        return Ok(());
    }
    println!(
        "raw-feature CCA retrieval on '{}' ({} PCA dims, {} canonical dims), relevant = same group",
        a.split, a.pca, a.dims
    );
    println!(
        "{:<24} {:>8} {:>8} {:>10}",
        "direction", "mAP", "chance", "top corr"
    );
    for r in &rows {
        println!(
            "{:<24} {:>8.4} {:>8.4} {:>10.3}",
            format!("{} -> {}", r.from, r.to),
            r.map,
            r.chance,
            r.correlations.first().copied().unwrap_or(0.0)
        );
    }
    Ok(())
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

/// A strip of sample tiles (see `unioma_experiments::plots::sample_strip`).
fn preview(a: PreviewArgs) -> Result<(), CliError> {
    let ds = Dataset::open(&a.dir)?;
    let split = ds.load(&a.split)?;
    let k = a.samples.min(split.n);
    if k == 0 {
        return Err(CliError::Usage(
            "nothing to preview: --samples 0 or an empty split".into(),
        ));
    }
    let rows = unioma_experiments::plots::preview_rows(&ds.manifest, &split, k);
    if rows.is_empty() {
        return Err(CliError::Usage(
            "the dataset has no image or series modality to draw".into(),
        ));
    }
    let bytes = unioma_experiments::plots::sample_strip(&rows, &a.out.display().to_string())?;
    crate::arrays::write_atomic(&a.out, |f| std::io::Write::write_all(f, &bytes))?;
    let names: Vec<&str> = rows.iter().map(|r| r.name.as_str()).collect();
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
    /// Layout: `arrays` (per-modality .npy/CSV files), `vision-touch` (a folder of
    /// Vision&Touch HDF5 chunks) or `push` (MuJoCo push HDF5 trajectories, a file or folder).
    layout: String,
    /// The HDF5 folder or file (`vision-touch`, `push`).
    path: Option<PathBuf>,
    /// `vision-touch`: average-pool images, depth and flow by this factor (128 -> 64 with 2).
    #[arg(long, default_value_t = 1)]
    pool: usize,
    /// A modality (`arrays`): NAME=PATH[:image|series|vector] (.npy or .csv); kind inferred
    /// from rank.
    #[arg(long = "modality")]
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
    /// Replace a dataset already in `--out` (refused without it).
    #[arg(long)]
    force: bool,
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

fn import_published(a: &ImportArgs) -> Result<(), CliError> {
    let path = a.path.as_ref().ok_or_else(|| {
        CliError::Usage(format!(
            "`unioma data import {} PATH --out DIR`: give the HDF5 folder or file",
            a.layout
        ))
    })?;
    if !a.modalities.is_empty() || !a.targets.is_empty() || a.group.is_some() {
        return Err(CliError::Usage(format!(
            "--modality/--target/--group belong to the `arrays` layout; `{}` defines its own",
            a.layout
        )));
    }
    #[cfg(feature = "hdf5")]
    {
        refuse_existing(&a.out, a.force)?;
        let t = Instant::now();
        let (manifest, splits) = if a.layout == "vision-touch" {
            unioma_data::published::read_vision_touch(path, a.pool, a.seed)?
        } else {
            unioma_data::published::read_push(path, a.seed)?
        };
        let _lock = claim_out(&a.out, a.force)?;
        write_dataset(&a.out, &manifest, &splits)?;
        println!(
            "imported {} ({}) from {} to {} in {:.1} s",
            manifest.name,
            split_sizes(&manifest),
            path.display(),
            a.out.display(),
            t.elapsed().as_secs_f64()
        );
        Ok(())
    }
    #[cfg(not(feature = "hdf5"))]
    {
        Err(CliError::Usage(format!(
            "this unioma was built without HDF5 support (feature `hdf5`); cannot read {}",
            path.display()
        )))
    }
}

fn import(a: ImportArgs) -> Result<(), CliError> {
    if a.layout == "vision-touch" || a.layout == "push" {
        return import_published(&a);
    }
    if a.layout != "arrays" {
        return Err(CliError::Usage(format!(
            "unknown layout '{}': available are arrays, vision-touch and push",
            a.layout
        )));
    }
    if a.path.is_some() {
        return Err(CliError::Usage(
            "the arrays layout takes its files from --modality/--target, not a PATH".into(),
        ));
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
    // The inputs are read and checked first: their errors come before this one.
    let _lock = claim_out(&a.out, a.force)?;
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

/// Generators written in Python on MuJoCo (folder `generators/`).
const MUJOCO_GENERATORS: [&str; 4] = ["push", "vfd", "vip", "vat"];

/// The generators folder: `--generators`, `UNIOMA_GENERATORS`, an installed copy beside the
/// binary (`<prefix>/share/unioma/generators` for `<prefix>/bin/unioma`), or `./generators`
/// (a clone's root); the first that holds `setup.sh`.
fn generators_dir(explicit: Option<&Path>) -> Result<PathBuf, CliError> {
    let mut tried: Vec<PathBuf> = Vec::new();
    if let Some(p) = explicit {
        tried.push(p.to_path_buf());
    } else {
        if let Some(p) = std::env::var_os("UNIOMA_GENERATORS") {
            tried.push(PathBuf::from(p));
        }
        if let Some(bin) = std::env::current_exe()
            .ok()
            .and_then(|e| e.parent().map(Path::to_path_buf))
        {
            tried.push(bin.join("../share/unioma/generators"));
        }
        tried.push(PathBuf::from("generators"));
    }
    if let Some(dir) = tried.iter().find(|d| d.join("setup.sh").exists()) {
        return Ok(dir.clone());
    }
    let list: Vec<String> = tried.iter().map(|d| d.display().to_string()).collect();
    Err(CliError::Usage(format!(
        "the MuJoCo generators are not in {}; pass --generators DIR or set UNIOMA_GENERATORS to the repository's generators/ folder",
        list.join(", ")
    )))
}

fn generate_mujoco(a: &GenerateArgs) -> Result<(), CliError> {
    use std::process::Command;
    let dir = generators_dir(a.generators.as_deref())?;
    let setup = dir.join("setup.sh");
    let out = Command::new("bash")
        .arg(&setup)
        .stderr(std::process::Stdio::inherit())
        .output()
        .map_err(|e| CliError::Io {
            path: setup.clone(),
            action: "run",
            source: e,
        })?;
    if !out.status.success() {
        return Err(CliError::Usage(format!(
            "{} failed: the generators' Python environment could not be set up",
            setup.display()
        )));
    }
    let python = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let _lock = claim_out(&a.out, a.force)?;
    let mut cmd = Command::new(&python);
    cmd.current_dir(&dir)
        .env(
            "MUJOCO_GL",
            std::env::var("MUJOCO_GL").unwrap_or_else(|_| "egl".into()),
        )
        .args([
            "-m",
            "unioma_gen",
            &a.name,
            "--samples",
            &a.samples.to_string(),
            "--seed",
            &a.seed.to_string(),
        ])
        .arg("--out")
        .arg(std::path::absolute(&a.out).unwrap_or_else(|_| a.out.clone()));
    if let Some(vt) = &a.vision_touch {
        cmd.arg("--vision-touch")
            .arg(std::path::absolute(vt).unwrap_or_else(|_| vt.clone()));
    }
    let status = cmd.status().map_err(|e| CliError::Io {
        path: PathBuf::from(&python),
        action: "run",
        source: e,
    })?;
    if !status.success() {
        return Err(CliError::Usage(format!(
            "the {} generator failed (exit {status})",
            a.name
        )));
    }
    // The generator's output must pass the same validation as any dataset.
    let ds = unioma_data::Dataset::open(&a.out)?;
    println!(
        "validated {} ({})",
        a.out.display(),
        split_sizes(&ds.manifest)
    );
    Ok(())
}

/// Locks `out` for writing a dataset (a second writer is refused, naming the first) and
/// refuses to replace a dataset already there (its `manifest.json`) unless `force`.
fn claim_out(out: &Path, force: bool) -> Result<unioma_io::FolderLock, CliError> {
    let lock = unioma_io::FolderLock::acquire(out)?;
    refuse_existing(out, force)?;
    Ok(lock)
}

/// The check of [`claim_out`] without writing anything: run first, so a dataset already in
/// `--out` is refused before the generation's time is spent.
fn refuse_existing(out: &Path, force: bool) -> Result<(), CliError> {
    let manifest = out.join("manifest.json");
    if manifest.exists() && !force {
        return Err(CliError::Usage(format!(
            "--out {}: holds a dataset already ({}); pass --force to replace it, or choose another folder",
            out.display(),
            manifest.display()
        )));
    }
    Ok(())
}

/// Runs a data command.
pub fn run(which: DataCommand) -> Result<(), CliError> {
    match which {
        DataCommand::Generate(a) => {
            if a.samples == 0 {
                return Err(CliError::Usage(
                    "--samples 0: a dataset needs samples in each of its three splits".into(),
                ));
            }
            if a.name == "gap" {
                return generate_gap(&a);
            }
            if a.clusters.is_some() || a.noise_modality {
                return Err(CliError::Usage(
                    "--clusters and --noise-modality are options of the gap generator".into(),
                ));
            }
            if MUJOCO_GENERATORS.contains(&a.name.as_str()) {
                return generate_mujoco(&a);
            }
            if a.name != "push-builtin" {
                return Err(CliError::Usage(format!(
                    "unknown generator '{}': available are push-builtin and gap (built in), {} (MuJoCo)",
                    a.name,
                    MUJOCO_GENERATORS.join(", ")
                )));
            }
            if a.vision_touch.is_some() {
                return Err(CliError::Usage(
                    "--vision-touch is an option of the vfd generator".into(),
                ));
            }
            refuse_existing(&a.out, a.force)?;
            let t = Instant::now();
            let (manifest, splits) = generate(&PushConfig {
                samples: a.samples,
                seed: a.seed,
                ..Default::default()
            })?;
            let gen_s = t.elapsed().as_secs_f64();
            let _lock = claim_out(&a.out, a.force)?;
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
        DataCommand::Baseline(a) => baseline(a),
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
