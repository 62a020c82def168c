//! Stage-1 input features of every modality and split, fitted on train: standardised
//! (pooled) features for the RBF, or the TCK posterior features of series. A fitted TCK is
//! saved in the run folder and reused when the run resumes (a fresh run may have another seed
//! or data); with a `structure.tck_cache` folder it is also kept by fingerprint for later runs.

use std::collections::BTreeMap;
use std::path::Path;

use unioma_data::ModalityKind;
use unioma_kernels::{Tck, TckOptions};

use super::data::RunData;
use crate::config::{SeriesKernel, TrainConfig};
use crate::error::{Result, TrainError};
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

/// Version of the cache key: bump it when a change to the TCK fit changes what it returns.
const TCK_CACHE_VERSION: u32 = 1;

/// The cache file of a TCK fitted on `train` with `opts`: CRC-32 of the series' shape and
/// values and the options, seed included.
pub fn tck_cache_path(
    dir: &Path,
    name: &str,
    train: &ndarray::ArrayD<f32>,
    opts: &TckOptions,
) -> std::path::PathBuf {
    let mut h = crc32fast::Hasher::new();
    h.update(&TCK_CACHE_VERSION.to_le_bytes());
    for d in train.shape() {
        h.update(&(*d as u64).to_le_bytes());
    }
    for v in train.iter() {
        h.update(&v.to_le_bytes());
    }
    h.update(format!("{opts:?}").as_bytes());
    let n = train.shape().first().copied().unwrap_or(0);
    dir.join(format!(
        "tck-{name}-n{n}-s{}-{:08x}.json",
        opts.seed,
        h.finalize()
    ))
}

/// A fitted TCK from the cache and its file's text, if one is there, matches its digest and
/// reads back; a damaged, edited or unchecked file is ignored (and replaced by the fit that
/// follows), never trusted.
fn cached_tck(path: &Path) -> Option<(Tck, String)> {
    let unioma_io::digest::Verified::Checked(bytes) =
        unioma_io::digest::read_verified(path).ok()?
    else {
        return None;
    };
    let text = String::from_utf8(bytes).ok()?;
    Tck::from_json(&text).ok().map(|t| (t, text))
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
        let shared = s
            .tck_cache
            .folder()
            .filter(|_| tck_series)
            .map(|dir| (dir, tck_cache_path(dir, &spec.name, train, &opts.tck)));
        let (map, train_features) = if tck_series && resume && cache.exists() {
            // Checked against its digest here and against the checkpoint's record after.
            let bytes = unioma_io::digest::read_verified(&cache)?.into_bytes();
            let text = String::from_utf8_lossy(&bytes);
            let map = FeatureMap::from_tck(Tck::from_json(&text)?);
            let f = map.apply(spec, train)?;
            (map, f)
        } else if let Some((tck, json)) = shared.as_ref().and_then(|(_, p)| cached_tck(p)) {
            let map = FeatureMap::from_tck(tck);
            let f = map.apply(spec, train)?;
            unioma_io::digest::write_with_digest(&cache, json.as_bytes())?;
            if cfg.log.progress {
                let dir = shared.as_ref().map(|(d, _)| d.display());
                eprintln!("TCK of {}: reused from {}", spec.name, dir.expect("cached"));
            }
            (map, f)
        } else {
            let t0 = std::time::Instant::now();
            let (map, f) = FeatureMap::fit(spec, train, &opts)?;
            if let Some(tck) = map.tck() {
                let json = tck.to_json();
                unioma_io::digest::write_with_digest(&cache, json.as_bytes())?;
                if let Some((dir, path)) = &shared {
                    std::fs::create_dir_all(dir).map_err(|e| TrainError::io(dir, "creating", e))?;
                    unioma_io::digest::write_with_digest(path, json.as_bytes())?;
                }
                if cfg.log.progress {
                    eprintln!(
                        "TCK of {}: fitted in {:.1} s ({} randomisations per component count)",
                        spec.name,
                        t0.elapsed().as_secs_f64(),
                        opts.tck.randomisations
                    );
                }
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
