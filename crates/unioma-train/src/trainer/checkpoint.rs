//! The checkpoint file: the training state (JSON), the model weights and the AdamW moments
//! (burn's binary records) in one file, written to a temporary file and renamed.
//!
//! Layout: the magic `UNIOMAC1`, then three parts, each a little-endian `u64` length and its
//! bytes: state, weights, optimiser.

use std::path::Path;

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use serde::{Deserialize, Serialize};

use super::log::EpochRecord;
use crate::error::{Result, TrainError};
use crate::model::Model;

/// The checkpoint's name in a run folder.
pub const FILE: &str = "checkpoint.bin";

/// The best epoch's checkpoint (early stopping), same format.
pub const BEST_FILE: &str = "best.bin";

const MAGIC: &[u8; 8] = b"UNIOMAC1";

/// Saved training state besides weights and optimiser moments.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    /// Optimiser steps taken.
    pub step: u64,
    /// Epoch in progress (0-based).
    pub epoch: usize,
    /// Batches of that epoch already done.
    pub batch_in_epoch: usize,
    /// Seed of the run (batch order of epoch e uses `seed + e`; step s draws its Symile
    /// permutations and augmentations from a stream seeded by `(seed, s)`).
    pub seed: u64,
    /// Sum of the losses of the epoch's steps so far (an epoch's mean survives a resume).
    pub epoch_loss_sum: f64,
    /// Samples of the epoch's steps so far.
    pub epoch_samples: usize,
    /// Per-epoch records so far.
    pub epochs: Vec<EpochRecord>,
    /// The effective alpha once fixed (`alpha_scale = relative`: from the first step).
    #[serde(default)]
    pub alpha: Option<f64>,
    /// Early stopping: the best epoch so far (1-based) and its validation loss.
    #[serde(default)]
    pub best: Option<(usize, f64)>,
    /// Early stopping: epochs since the best one.
    #[serde(default)]
    pub stale_epochs: usize,
    /// The run has ended (schedule done or stopped early); a resume has nothing to do.
    #[serde(default)]
    pub finished: bool,
}

impl TrainState {
    /// The state of a run that has not stepped.
    pub fn fresh(seed: u64) -> Self {
        TrainState {
            step: 0,
            epoch: 0,
            batch_in_epoch: 0,
            seed,
            epoch_loss_sum: 0.0,
            epoch_samples: 0,
            epochs: Vec::new(),
            alpha: None,
            best: None,
            stale_epochs: 0,
            finished: false,
        }
    }
}

/// Writes a checkpoint (state JSON, weights, optimiser) as one file, atomically.
pub fn save(path: &Path, state: &TrainState, model: &Model, optim: &ModuleOptimizer) -> Result<()> {
    let state_json = serde_json::to_vec(state).expect("state serialises");
    let weights = model
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| TrainError::io(path, "serialising weights for", e))?;
    let optim_bytes = optim
        .into_bytes()
        .map_err(|e| TrainError::io(path, "serialising optimiser for", e))?;
    let mut buf = Vec::with_capacity(state_json.len() + weights.len() + optim_bytes.len() + 32);
    buf.extend_from_slice(MAGIC);
    for part in [&state_json[..], &weights[..], &optim_bytes[..]] {
        buf.extend_from_slice(&(part.len() as u64).to_le_bytes());
        buf.extend_from_slice(part);
    }
    unioma_data::store::write_atomic(path, &buf)?;
    Ok(())
}

/// Reads a checkpoint into a model and optimiser of the same architecture.
pub fn load(
    path: &Path,
    model: Model,
    optim: ModuleOptimizer,
) -> Result<(TrainState, Model, ModuleOptimizer)> {
    if !path.exists() {
        return Err(TrainError::NoCheckpoint {
            path: path.to_path_buf(),
        });
    }
    let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, "reading", e))?;
    let corrupt = |what: String| TrainError::Corrupt {
        path: path.to_path_buf(),
        what,
    };
    if bytes.len() < 8 || &bytes[..8] != MAGIC {
        return Err(corrupt("not a unioma checkpoint (bad magic)".into()));
    }
    let mut parts = Vec::new();
    let mut at = 8usize;
    for name in ["state", "weights", "optimiser"] {
        let truncated = || corrupt(format!("truncated in the {name} part"));
        let len = bytes
            .get(at..at + 8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize)
            .ok_or_else(truncated)?;
        at += 8;
        let end = at.checked_add(len).ok_or_else(truncated)?;
        parts.push(bytes.get(at..end).ok_or_else(truncated)?.to_vec());
        at = end;
    }
    let state: TrainState =
        serde_json::from_slice(&parts[0]).map_err(|e| corrupt(format!("state: {e}")))?;
    let record = burn::store::ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(
        parts[1].clone(),
    ))
    .map_err(|e| corrupt(format!("weights: {e}")))?;
    let model = model.load_record(record);
    let optim = optim
        .from_bytes(burn::tensor::Bytes::from_bytes_vec(parts[2].clone()))
        .map_err(|e| corrupt(format!("optimiser: {e}")))?;
    Ok((state, model, optim))
}
