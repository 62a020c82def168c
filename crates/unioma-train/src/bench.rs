//! Step-time benchmark of the objectives over the number of modalities (the scalability study):
//! the built-in pushing data widened to M modalities (`data.widen`), one timed optimiser step
//! at a time.

use std::path::Path;

use crate::config::TrainConfig;
use crate::error::{Result, TrainError};
use crate::trainer::{load_data, PhaseTimes, RunData, Trainer};

/// The built-in data with `m` modalities (see `data.widen`).
pub fn widened_push(m: usize, samples: usize, seed: u64) -> Result<RunData> {
    if m < 2 {
        return Err(TrainError::invalid("--modalities", "at least 2"));
    }
    let mut cfg = TrainConfig::default();
    cfg.data.samples = samples;
    cfg.seed = seed;
    cfg.data.widen = m.max(3);
    let mut data = load_data(&cfg)?;
    data.specs.truncate(m);
    Ok(data)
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
        let (_, _, times) = t.step(b, 1e-3)?;
        if i >= warmup {
            sum.add(&times);
        }
    }
    sum.scale(1.0 / steps.max(1) as f64);
    Ok(sum)
}
