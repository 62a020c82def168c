//! Step-time benchmark of the objectives over the number of modalities (the scalability study):
//! the built-in pushing data widened to M modalities ([`unioma_data::push::widen`]) or the
//! first M of a dataset, one timed optimiser step at a time, the methods' steps interleaved.

use std::path::Path;

use unioma_train::config::TrainConfig;
use unioma_train::error::{Result, TrainError};
use unioma_train::trainer::data::select;
use unioma_train::trainer::{PhaseTimes, RunData, Trainer};

/// The built-in data with `m` modalities (the native three widened, or the first `m` of
/// them); the same data as `data.builtin.widen = m` with that seed.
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

/// The first `m` modalities (in manifest order) of the data `cfg` names (`data.dir`: a
/// dataset folder or the built-in set), for timing a step at that M on any dataset.
pub fn first_modalities(cfg: &TrainConfig, m: usize) -> Result<RunData> {
    let mut all = unioma_train::trainer::load_data(cfg)?;
    if m < 2 || m > all.specs.len() {
        return Err(TrainError::invalid(
            "--modalities",
            format!(
                "{m} modalities asked of `{}`, which has {} ({}); ask for 2 to {}",
                cfg.data.source(),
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

/// A trainer and the batches it steps through, one optimiser step per call, so that the steps
/// of several methods can be interleaved and share the machine's drift.
pub struct StepTimer {
    trainer: Trainer,
    batches: Vec<unioma_data::Batch>,
    next: usize,
}

impl StepTimer {
    /// A trainer on `data` with at least `steps` batches drawn (epoch after epoch).
    pub fn new(cfg: TrainConfig, data: RunData, out: &Path, steps: usize) -> Result<Self> {
        let trainer = Trainer::from_data(cfg, data, out, false)?;
        let mut batches = Vec::new();
        let mut epoch = 0;
        while batches.len() < steps {
            let drawn = trainer.batches("train", epoch)?;
            if drawn.is_empty() {
                return Err(TrainError::invalid("optim.batch_size", "no training batch"));
            }
            batches.extend(drawn);
            epoch += 1;
        }
        Ok(StepTimer {
            trainer,
            batches,
            next: 0,
        })
    }

    /// The phase times of the next optimiser step (learning rate 1e-3).
    pub fn step(&mut self) -> Result<PhaseTimes> {
        let i = self.next % self.batches.len();
        let next = self.batches.get(i + 1);
        let (_, _, times) = self.trainer.step(&self.batches[i], next, 1e-3)?;
        self.next += 1;
        Ok(times)
    }
}

/// Steps per trainer in one block of [`interleaved`].
pub const BLOCK: usize = 5;

/// The phase times of `steps` optimiser steps of each trainer after `warmup` untimed ones,
/// interleaved in blocks of [`BLOCK`] steps (trainer 0, 1, ..., 0, 1, ...), so that all share
/// the machine's drift. Each block starts with one untimed step and ends by waiting for the
/// trainer's prefetched stage 1 (`structure.prefetch`), so that no trainer's background work
/// runs beside another's timed steps and each timed step overlaps only its own neighbours, as
/// in a run alone.
pub fn interleaved(
    timers: &mut [StepTimer],
    warmup: usize,
    steps: usize,
) -> Result<Vec<Vec<PhaseTimes>>> {
    let mut out: Vec<Vec<PhaseTimes>> = vec![Vec::with_capacity(steps); timers.len()];
    for t in timers.iter_mut() {
        for _ in 0..warmup {
            t.step()?;
        }
        t.trainer.settle_prefetch();
    }
    while out.iter().any(|o| o.len() < steps) {
        for (t, times) in timers.iter_mut().zip(out.iter_mut()) {
            let todo = BLOCK.min(steps - times.len());
            if todo == 0 {
                continue;
            }
            t.step()?;
            for _ in 0..todo {
                times.push(t.step()?);
            }
            t.trainer.settle_prefetch();
        }
    }
    Ok(out)
}
