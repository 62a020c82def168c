//! Stage-1 input features of every modality and split, fitted on train: standardised
//! (pooled) features for the RBF, or the TCK posterior features of series. A fitted TCK is
//! saved in the run folder and reused when the run resumes (a fresh run may have another seed
//! or data).

use std::collections::BTreeMap;
use std::path::Path;

use unioma_data::ModalityKind;
use unioma_kernels::{Tck, TckOptions};

use super::data::RunData;
use crate::config::{SeriesKernel, TrainConfig};
use crate::error::Result;
use crate::structure::{FeatureMap, FeatureOptions, InputFeatures};

/// The file of modality `name`'s fitted TCK in a run folder.
pub fn tck_path(out: &Path, name: &str) -> std::path::PathBuf {
    out.join(format!("tck-{name}.json"))
}

/// CRC-32 of every fitted TCK file of the run's modalities that exists, by file name.
pub fn tck_checksums(
    out: &Path,
    data: &RunData,
) -> Result<std::collections::BTreeMap<String, String>> {
    let mut sums = std::collections::BTreeMap::new();
    for spec in &data.specs {
        let path = tck_path(out, &spec.name);
        if path.exists() {
            let bytes = unioma_io::read_bounded(&path)?;
            let name = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            sums.insert(name, format!("{:08x}", crc32fast::hash(&bytes)));
        }
    }
    Ok(sums)
}

/// Per split, the input features of every modality in run order.
pub fn input_features(
    cfg: &TrainConfig,
    data: &RunData,
    out: &Path,
    resume: bool,
) -> Result<BTreeMap<String, Vec<InputFeatures>>> {
    let s = &cfg.structure;
    let opts = FeatureOptions {
        image_pool: s.image_pool,
        series: s.series_kernel,
        tck: TckOptions {
            randomisations: s.tck_randomisations,
            components: (s.tck_components > 0).then_some(s.tck_components),
            seed: cfg.seed,
            ..TckOptions::default()
        },
    };
    let mut result: BTreeMap<String, Vec<InputFeatures>> = BTreeMap::new();
    for spec in &data.specs {
        let train = &data.splits["train"].modalities[&spec.name];
        let cache = tck_path(out, &spec.name);
        let tck_series = opts.series == SeriesKernel::Tck && spec.kind == ModalityKind::Series;
        let (map, train_features) = if tck_series && resume && cache.exists() {
            let text = unioma_io::read_bounded_to_string(&cache)?;
            let map = FeatureMap::from_tck(Tck::from_json(&text)?);
            let f = map.apply(spec, train)?;
            (map, f)
        } else {
            let (map, f) = FeatureMap::fit(spec, train, &opts)?;
            if let Some(tck) = map.tck() {
                unioma_io::write_atomic(&cache, tck.to_json().as_bytes())?;
            }
            (map, f)
        };
        for (name, split) in &data.splits {
            let mut f = if name == "train" {
                train_features.clone()
            } else {
                map.apply(spec, &split.modalities[&spec.name])?
            };
            f.precompute();
            result.entry(name.clone()).or_default().push(f);
        }
    }
    Ok(result)
}
