//! Step-time benchmark of the objectives over the number of modalities (the scalability study):
//! the built-in pushing data widened to M modalities ([`unioma_data::push::widen`]), one timed
//! optimiser step at a time.

use std::path::Path;

use crate::config::TrainConfig;
use crate::error::{Result, TrainError};
use crate::trainer::data::select;
use crate::trainer::{PhaseTimes, RunData, Trainer};

/// The built-in data with `m` modalities (the native three widened, or the first `m` of
/// them); the same data as `data.widen = m` with that seed.
pub fn widened_push(m: usize, samples: usize, seed: u64) -> Result<RunData> {
    if m < 2 {
        return Err(TrainError::invalid("--modalities", "at least 2"));
    }
    let (mut manifest, mut splits) = unioma_data::push::generate(&unioma_data::push::PushConfig {
        samples,
        seed,
        ..Default::default()
    })?;
    unioma_data::push::widen(&mut manifest, &mut splits, m.max(3), seed)?;
    let names: Vec<String> = manifest.modalities[..m]
        .iter()
        .map(|s| s.name.clone())
        .collect();
    select(manifest, splits, &names)
}

/// The first `m` modalities (in manifest order) of the data `cfg` names (`data.source`: a
/// dataset folder or the built-in set), for timing a step at that M on any dataset.
pub fn first_modalities(cfg: &TrainConfig, m: usize) -> Result<RunData> {
    let mut all = crate::trainer::load_data(cfg)?;
    if m < 2 || m > all.specs.len() {
        return Err(TrainError::invalid(
            "--modalities",
            format!(
                "{m} modalities asked of `{}`, which has {} ({}); ask for 2 to {}",
                cfg.data.source,
                all.specs.len(),
                all.specs
                    .iter()
                    .map(|s| s.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                all.specs.len()
            ),
        ));
    }
    // The run's modalities are its specs; the splits may hold more.
    all.specs.truncate(m);
    Ok(all)
}

/// Mean phase times of `steps` optimiser steps after `warmup` untimed ones.
pub fn time_steps(
    cfg: TrainConfig,
    data: RunData,
    out: &Path,
    warmup: usize,
    steps: usize,
) -> Result<PhaseTimes> {
    let mut t = Trainer::from_data(cfg, data, out, false)?;
    let mut batches = Vec::new();
    let mut epoch = 0;
    while batches.len() < warmup + steps {
        batches.extend(t.batches("train", epoch)?);
        epoch += 1;
    }
    let mut sum = PhaseTimes::default();
    for (i, b) in batches.iter().take(warmup + steps).enumerate() {
        let (_, _, times) = t.step(b, batches.get(i + 1), 1e-3)?;
        if i >= warmup {
            sum.add(&times);
        }
    }
    sum.scale(1.0 / steps.max(1) as f64);
    Ok(sum)
}
