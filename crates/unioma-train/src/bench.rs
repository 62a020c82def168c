//! Step-time benchmark of the objectives over the number of modalities (the scalability study):
//! the built-in pushing data widened to M modalities, one timed optimiser step at a time.

use std::path::Path;

use ndarray::ArrayD;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use unioma_data::ModalitySpec;

use crate::config::TrainConfig;
use crate::error::{Result, TrainError};
use crate::trainer::{load_data, PhaseTimes, RunData, Trainer};

/// The built-in data with `m` modalities: the three native ones (image, force, proprio) and,
/// beyond, noisy copies cycling through those kinds (`image_2`, `force_2`, ...), so that every
/// extra modality costs what a real one of its kind costs.
pub fn widened_push(m: usize, samples: usize, seed: u64) -> Result<RunData> {
    if m < 2 {
        return Err(TrainError::invalid("--modalities", "at least 2"));
    }
    let mut cfg = TrainConfig::default();
    cfg.data.samples = samples;
    cfg.seed = seed;
    let mut data = load_data(&cfg)?;
    let base: Vec<ModalitySpec> = data.specs.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xB3AC);
    let mut specs: Vec<ModalitySpec> = base.iter().take(m).cloned().collect();
    for k in base.len()..m {
        let src = &base[k % base.len()];
        let mut spec = src.clone();
        spec.name = format!("{}_{}", src.name, k / base.len() + 1);
        for split in data.splits.values_mut() {
            let x: &ArrayD<f32> = &split.modalities[&src.name];
            let scale = x.iter().map(|v| v.abs()).fold(0.0f32, f32::max).max(1e-6) * 0.05;
            let noisy = x.mapv(|v| v + scale * (rng.random::<f32>() - 0.5));
            split.modalities.insert(spec.name.clone(), noisy);
        }
        specs.push(spec);
    }
    data.specs = specs;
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
