//! The data of a run: the dataset (or the built-in generator, optionally widened), the
//! modalities the config selects, and the checks of the config against them.

use std::collections::BTreeMap;

use unioma_data::{Dataset, Manifest, ModalitySpec, Split, TargetSpec};

use crate::config::{DataSource, TrainConfig};
use crate::error::{Result, TrainError};
use crate::objectives::RunShape;

/// The dataset of a run: its manifest modalities and the splits.
pub struct RunData {
    /// Name of the dataset.
    pub name: String,
    /// Specs of the modalities used, in run order.
    pub specs: Vec<ModalitySpec>,
    /// All target specs.
    pub targets: Vec<TargetSpec>,
    /// Splits by name.
    pub splits: BTreeMap<String, Split>,
    /// The dataset folder's fingerprint ([`Dataset::fingerprint`]); `None` for the built-in
    /// data, which the config alone determines.
    pub fingerprint: Option<String>,
}

impl RunData {
    /// Names of the run's modalities, in run order.
    pub fn modality_names(&self) -> Vec<String> {
        self.specs.iter().map(|s| s.name.clone()).collect()
    }
}

/// Loads (or generates) the data of `cfg.data` and selects its modalities.
pub fn load_data(cfg: &TrainConfig) -> Result<RunData> {
    let mut fingerprint = None;
    let (mut manifest, mut splits): (Manifest, _) = match &cfg.data.source() {
        DataSource::Builtin => {
            let pc = unioma_data::push::PushConfig {
                samples: cfg.data.builtin.samples,
                seed: cfg.seed,
                ..Default::default()
            };
            unioma_data::push::generate(&pc)?
        }
        DataSource::Folder(dir) => {
            if !dir.is_dir() {
                return Err(TrainError::invalid(
                    "data.dir",
                    format!(
                        "`{}` is not a dataset folder; make one with `unioma data generate` or `unioma data import`",
                        dir.display(),
                    ),
                ));
            }
            let ds = Dataset::open(dir)?;
            fingerprint = Some(ds.fingerprint().to_string());
            let mut splits = BTreeMap::new();
            for name in ds.manifest.splits.keys() {
                splits.insert(name.clone(), ds.load(name)?);
            }
            (ds.manifest, splits)
        }
    };
    if cfg.data.builtin.widen > 0 {
        unioma_data::push::widen(&mut manifest, &mut splits, cfg.data.builtin.widen, cfg.seed)
            .map_err(|e| TrainError::invalid("data.builtin.widen", e.to_string()))?;
    }
    let mut data = select(manifest, splits, &cfg.data.modalities)?;
    data.fingerprint = fingerprint;
    Ok(data)
}

/// The run data of the modalities `names` (empty: all) of a dataset in memory.
pub fn select(
    manifest: Manifest,
    splits: BTreeMap<String, Split>,
    names: &[String],
) -> Result<RunData> {
    let names: Vec<String> = if names.is_empty() {
        manifest.modalities.iter().map(|m| m.name.clone()).collect()
    } else {
        names.to_vec()
    };
    let known = manifest
        .modalities
        .iter()
        .map(|m| m.name.as_str())
        .collect::<Vec<_>>()
        .join(", ");
    let mut specs: Vec<ModalitySpec> = Vec::new();
    for n in &names {
        // Modality names become file names in the run folder (the fitted TCK models).
        unioma_io::validate_name(unioma_io::NameKind::Modality, n)
            .map_err(|e| TrainError::invalid("data.modalities", e.to_string()))?;
        let spec = manifest.modality(n).ok_or_else(|| {
            TrainError::invalid(
                "data.modalities",
                format!(
                    "dataset `{}` has no modality `{n}`; it has: {known}",
                    manifest.name
                ),
            )
        })?;
        if specs.iter().any(|s| &s.name == n) {
            return Err(TrainError::invalid(
                "data.modalities",
                format!("`{n}` is listed twice; each modality trains one encoder"),
            ));
        }
        if spec.missing {
            return Err(TrainError::invalid(
                "data.modalities",
                format!("modality `{n}` has missing values; the encoders need complete inputs"),
            ));
        }
        specs.push(spec.clone());
    }
    if specs.len() < 2 {
        return Err(TrainError::invalid(
            "data.modalities",
            "contrastive training needs at least 2 modalities",
        ));
    }
    for s in ["train", "val"] {
        if !splits.contains_key(s) {
            return Err(TrainError::invalid(
                "data.dir",
                format!("the dataset has no `{s}` split"),
            ));
        }
    }
    Ok(RunData {
        name: manifest.name.clone(),
        specs,
        targets: manifest.targets.clone(),
        splits,
        fingerprint: None,
    })
}

/// The checks of the config against the data that are not the objective's: the downsampled
/// modality is one of the run's, the train split fills a batch of 4. Returns what the
/// objective is then checked against.
pub fn check_against_data(cfg: &TrainConfig, data: &RunData) -> Result<RunShape> {
    let names = data.modality_names();
    if let Some(d) = &cfg.data.downsample {
        if !names.contains(d) {
            return Err(TrainError::invalid(
                "data.downsample",
                format!(
                    "`{d}` is not one of the run's modalities ({})",
                    names.join(", ")
                ),
            ));
        }
    }
    check_sizes(cfg, data.specs.len())?;
    let pool = cfg.structure.image_pool;
    for spec in data
        .specs
        .iter()
        .filter(|s| s.kind == unioma_data::ModalityKind::Image)
    {
        // Per-sample shape (channels, height, width): the pooling window must fit.
        let side = spec.shape.iter().skip(1).copied().min().unwrap_or(0);
        if pool > side {
            return Err(TrainError::invalid(
                "structure.image_pool",
                format!(
                    "{pool} is larger than the `{}` images ({}); use at most {side}",
                    spec.name,
                    spec.shape
                        .iter()
                        .map(usize::to_string)
                        .collect::<Vec<_>>()
                        .join("x")
                ),
            ));
        }
    }
    let tck = cfg.structure.series_kernel == crate::config::SeriesKernel::Tck
        && data
            .specs
            .iter()
            .any(|s| s.kind == unioma_data::ModalityKind::Series);
    if let Some(dir) = cfg.structure.tck_cache.folder().filter(|_| tck) {
        check_writable_folder(dir)?;
    }
    let train_n = data.splits["train"].n;
    if train_n < 4 {
        return Err(TrainError::invalid(
            "data.dir",
            format!(
                "the train split has only {train_n} samples; contrastive batches need at least 4"
            ),
        ));
    }
    Ok(RunShape {
        modalities: names,
        batch_size: cfg.optim.batch_size,
        downsampled: cfg.data.downsample.clone(),
    })
}

/// The TCK cache folder can be created and written: checked before the run writes anything,
/// so a cache that is a file or read-only fails as a config error.
fn check_writable_folder(dir: &std::path::Path) -> Result<()> {
    let bad = |why: String| {
        TrainError::invalid(
            "structure.tck_cache",
            format!(
                "`{}` {why}; give a writable folder, or false to keep no cache",
                dir.display()
            ),
        )
    };
    if dir.exists() && !dir.is_dir() {
        return Err(bad("is a file, not a folder".into()));
    }
    std::fs::create_dir_all(dir).map_err(|e| bad(format!("cannot be created ({e})")))?;
    let probe = unioma_io::temp_path(&dir.join("write-probe"));
    std::fs::write(&probe, b"")
        .and_then(|()| std::fs::remove_file(&probe))
        .map_err(|e| bad(format!("cannot be written ({e})")))
}

/// Refuses widths and batch sizes whose arrays would not fit the memory budget, before any is
/// allocated. The model's bytes are bounded from above (the widest conv layer, the MLP, the
/// heads and the fusion transformer, with AdamW's two moments and the gradient: x4), the
/// batch's by its N x N kernels (input, embedding and barycenter per modality).
fn check_sizes(cfg: &TrainConfig, modalities: usize) -> Result<()> {
    let m = &cfg.model;
    let (w, e, h, c) = (
        m.width as u128,
        m.embed_dim as u128,
        m.head_hidden as u128,
        m.comm_width as u128,
    );
    let conv = 9 * (8 * w).saturating_mul(8 * w);
    let mlp = (2 * w).saturating_mul(2 * w).saturating_mul(2);
    let heads = h.saturating_mul(8 * w) + h.saturating_mul(e);
    let fusion = 12 * c.saturating_mul(c);
    let params = (conv + mlp + heads + fusion).saturating_mul(modalities as u128 + 1);
    unioma_io::budget::check(
        format!(
            "the model (model.width = {}, model.embed_dim = {}, model.head_hidden = {}, model.comm_width = {})",
            m.width, m.embed_dim, m.head_hidden, m.comm_width
        ),
        params.saturating_mul(16),
    )?;
    let n = cfg.optim.batch_size as u128;
    unioma_io::budget::check(
        format!("a batch's N x N kernels (optim.batch_size = {n})"),
        n.saturating_mul(n)
            .saturating_mul(8)
            .saturating_mul(3 * modalities as u128 + 1),
    )?;
    Ok(())
}
