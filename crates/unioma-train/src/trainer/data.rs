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
}

impl RunData {
    /// Names of the run's modalities, in run order.
    pub fn modality_names(&self) -> Vec<String> {
        self.specs.iter().map(|s| s.name.clone()).collect()
    }
}

/// Loads (or generates) the data of `cfg.data` and selects its modalities.
pub fn load_data(cfg: &TrainConfig) -> Result<RunData> {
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
    select(manifest, splits, &cfg.data.modalities)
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
