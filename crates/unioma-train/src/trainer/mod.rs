//! The training loop (Algorithm 1): per batch, stage 1 (input kernels and their barycenter,
//! on a helper thread while the encoders run) and stage 2 (the objective's loss, the embedding
//! kernels and couplings of the GW term, AdamW); per epoch, validation and a checkpoint.
//!
//! This file holds the epoch loop; the parts live beside it: `build` (a trainer from a config,
//! fresh or resumed), `step` (one optimiser step), `weights` (alpha and lambda), `validate`
//! (losses, embeddings and kernels without gradients), [`data`] (the dataset and its checks),
//! [`features`] (stage-1 input features and the TCK fit), [`checkpoint`], [`log`] (JSONL,
//! progress), [`schedule`] (learning rate). Each trainer runs its rayon work on its own pool of
//! `optim.threads` threads, so trainers side by side in one process keep their counts.

mod build;
pub mod checkpoint;
pub mod data;
pub mod features;
pub mod log;
pub mod schedule;
mod step;
mod validate;
mod weights;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use serde::Serialize;

pub use checkpoint::TrainState;
pub use data::{load_data, RunData};
pub use log::{EpochRecord, PhaseTimes};
pub use validate::{embed_split, BatchKernels, SplitLosses};

use crate::config::TrainConfig;
use crate::error::{Result, TrainError};
use crate::loss::LossSettings;
use crate::model::{InputScaler, Model};
use crate::objectives::Objective;
use crate::structure::InputFeatures;
use build::optimizer;

/// Outcome of [`train`].
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// The run folder.
    pub out: PathBuf,
    /// Method name.
    pub method: String,
    /// Modalities in run order.
    pub modalities: Vec<String>,
    /// Steps taken in all.
    pub steps: u64,
    /// Per-epoch records.
    pub epochs: Vec<EpochRecord>,
    /// Final lambda.
    pub lambda: Vec<f64>,
    /// Threads of the run's solver pool (input kernels, barycenters, couplings).
    pub threads: usize,
    /// The alpha the GW term was weighed with (see `objective.alpha_scale`).
    pub alpha: f64,
    /// Early stopping: the epoch whose weights the run kept.
    pub best_epoch: Option<usize>,
}

/// A prepared run: data, features, model and optimiser, ready to step.
pub struct Trainer {
    /// Config.
    pub cfg: TrainConfig,
    /// Run folder.
    pub out: PathBuf,
    /// Data.
    pub data: RunData,
    features: Arc<BTreeMap<String, Vec<InputFeatures>>>,
    /// With `structure.prefetch`: the next step's stage 1, running.
    prefetch: Option<step::Prefetch>,
    /// Model.
    pub model: Model,
    optim: ModuleOptimizer,
    device: Device,
    objective: Box<dyn Objective>,
    gw: bool,
    /// Training state.
    pub state: TrainState,
    settings: LossSettings,
    scalers: Vec<InputScaler>,
    pool: Option<Arc<rayon::ThreadPool>>,
    /// The run folder's lock, held while this trainer lives: no second writer.
    lock: unioma_io::FolderLock,
}

/// Runs `f` on `pool` (or on the caller's pool when there is none).
fn install<R: Send>(pool: Option<&rayon::ThreadPool>, f: impl FnOnce() -> R + Send) -> R {
    match pool {
        Some(p) => p.install(f),
        None => f(),
    }
}

impl Trainer {
    /// The process that held the run folder's lock last and ended without releasing it
    /// (killed, crashed): its lock was taken over.
    pub fn took_over_from(&self) -> Option<&unioma_io::lock::Holder> {
        self.lock.stale()
    }

    /// Threads of this trainer's solver pool.
    pub fn threads(&self) -> usize {
        install(self.pool.as_deref(), rayon::current_num_threads)
    }

    /// The batches of `split` in epoch `epoch`'s seeded order.
    pub fn batches(&self, split: &str, epoch: usize) -> Result<Vec<unioma_data::Batch>> {
        let mut b = unioma_data::batches(
            &self.data.splits[split],
            self.cfg.optim.batch_size,
            self.cfg.seed.wrapping_add(epoch as u64),
            self.cfg.data.downsample.as_deref(),
        )?;
        // A short last batch changes N (and the step time); drop it unless it is the only one.
        if b.len() > 1
            && b.last()
                .is_some_and(|l| l.indices.len() < self.cfg.optim.batch_size)
        {
            b.pop();
        }
        Ok(b)
    }

    fn steps_per_epoch(&self) -> Result<usize> {
        Ok(self.batches("train", 0)?.len())
    }

    fn save_checkpoint(&self) -> Result<()> {
        // Never over a good checkpoint with weights the last update made non-finite.
        if !self.model.weights_finite() {
            return Err(TrainError::NonFinite {
                step: self.state.step,
                what: "a weight after the update".into(),
                value: f64::NAN,
            });
        }
        checkpoint::save(
            &self.out.join(checkpoint::FILE),
            &self.state,
            &self.model,
            &self.optim,
        )
    }

    /// Trains to the end of the schedule (or until `stop_after` steps in all, to simulate an
    /// interruption), checkpointing every `log.checkpoint_every` steps and at each epoch end.
    pub fn run(&mut self, stop_after: Option<u64>) -> Result<TrainSummary> {
        let per_epoch = self.steps_per_epoch()?;
        let total_steps = (per_epoch * self.cfg.optim.epochs) as u64;
        let mut log = log::RunLog::open(&self.out)?;
        let bar = log::progress(self.cfg.log.progress, total_steps, self.state.step);
        while !self.state.finished && self.state.epoch < self.cfg.optim.epochs {
            let epoch = self.state.epoch;
            let batches = self.batches("train", epoch)?;
            // After a resume this times only the epoch's remaining steps.
            let t_epoch = Instant::now();
            let mut seen_now = 0usize;
            for batch in batches.iter().skip(self.state.batch_in_epoch) {
                if stop_after.is_some_and(|s| self.state.step >= s) {
                    self.save_checkpoint()?;
                    bar.abandon();
                    return Ok(self.summary());
                }
                let lr = schedule::learning_rate(&self.cfg.optim, self.state.step, total_steps);
                let next = batches.get(self.state.batch_in_epoch + 1);
                let step = self.state.step;
                let (loss, parts, times) = self.step(batch, next, lr)?;
                self.state.epoch_loss_sum += loss;
                self.state.epoch_samples += batch.indices.len();
                seen_now += batch.indices.len();
                log.step(step, epoch + 1, lr, loss, &parts, &times)?;
                self.state.batch_in_epoch += 1;
                bar.set_message(log::progress_message(
                    loss,
                    &parts,
                    batch.indices.len(),
                    times.total,
                ));
                bar.inc(1);
                let every = self.cfg.log.checkpoint_every as u64;
                if every > 0 && self.state.step.is_multiple_of(every) {
                    self.save_checkpoint()?;
                }
            }
            let seconds = t_epoch.elapsed().as_secs_f64();
            let val = self.split_losses("val")?;
            let lambda = self.model.lambda_values(self.cfg.objective.learn_lambda);
            let val_loss = val.contrastive
                + if self.gw {
                    self.alpha() * val.gw.iter().zip(&lambda).map(|(d, l)| d * l).sum::<f64>()
                } else {
                    0.0
                };
            if !val_loss.is_finite() {
                // The weights went non-finite: the last checkpoint (the step before) stays the
                // run's readable state.
                return Err(TrainError::NonFinite {
                    step: self.state.step,
                    what: "the validation loss".into(),
                    value: val_loss,
                });
            }
            let record = EpochRecord {
                epoch: epoch + 1,
                train_loss: self.state.epoch_loss_sum / per_epoch.max(1) as f64,
                val_contrastive: val.contrastive,
                val_gw: val.gw,
                val_loss,
                lambda,
                seconds,
                samples_per_second: seen_now as f64 / seconds.max(1e-9),
            };
            log.epoch(&record)?;
            self.state.epochs.push(record);
            self.state.epoch += 1;
            self.state.batch_in_epoch = 0;
            self.state.epoch_loss_sum = 0.0;
            self.state.epoch_samples = 0;
            if self.cfg.optim.patience > 0 {
                self.early_stopping(val_loss)?;
            }
            if self.state.epoch == self.cfg.optim.epochs {
                self.state.finished = true;
                if self.state.best.is_some() {
                    self.keep_best()?;
                }
            }
            self.save_checkpoint()?;
        }
        bar.finish_and_clear();
        let summary = self.summary();
        let path = self.out.join("summary.json");
        unioma_io::write_atomic(
            &path,
            serde_json::to_string_pretty(&summary)
                .expect("summary serialises")
                .as_bytes(),
        )?;
        Ok(summary)
    }

    /// Records the epoch's validation loss; past `optim.patience` epochs without improvement,
    /// ends the run with the best epoch's weights.
    fn early_stopping(&mut self, val_loss: f64) -> Result<()> {
        let epoch = self.state.epoch;
        let better = self
            .state
            .best
            .is_none_or(|(_, b)| val_loss < b - self.cfg.optim.min_delta);
        if better {
            self.state.best = Some((epoch, val_loss));
            self.state.stale_epochs = 0;
            checkpoint::save(
                &self.out.join(checkpoint::BEST_FILE),
                &self.state,
                &self.model,
                &self.optim,
            )?;
        } else {
            self.state.stale_epochs += 1;
            if self.state.stale_epochs >= self.cfg.optim.patience {
                self.state.finished = true;
                self.keep_best()?;
            }
        }
        Ok(())
    }

    /// Puts the best epoch's weights (and optimiser state) back in place of the last ones.
    fn keep_best(&mut self) -> Result<()> {
        let (_, model, optim) = checkpoint::load(
            &self.out.join(checkpoint::BEST_FILE),
            self.model.clone(),
            optimizer(&self.cfg),
        )?;
        self.model = model;
        self.optim = optim;
        Ok(())
    }

    fn summary(&self) -> TrainSummary {
        TrainSummary {
            out: self.out.clone(),
            method: self.cfg.objective.name.clone(),
            modalities: self.data.modality_names(),
            steps: self.state.step,
            epochs: self.state.epochs.clone(),
            lambda: self.model.lambda_values(self.cfg.objective.learn_lambda),
            threads: self.threads(),
            alpha: self.alpha(),
            best_epoch: self.state.best.map(|(e, _)| e),
        }
    }
}

/// Trains `cfg` into `out` (or resumes the run there) and returns its summary.
pub fn train(cfg: TrainConfig, out: &Path, resume: bool) -> Result<TrainSummary> {
    Trainer::new(cfg, out, resume)?.run(None)
}
