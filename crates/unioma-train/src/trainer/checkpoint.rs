//! The checkpoint file: the training state (JSON), the model weights and the AdamW moments
//! (burn's binary records) in one file, written to a temporary file and renamed.
//!
//! Layout (format version 2): a [`unioma_io::envelope`] — magic `UNIOMACK`, the format
//! version, the payload length and a CRC-32 of all of it — around three parts, each a
//! little-endian `u64` length and its bytes: state, weights, optimiser. Reading verifies the
//! envelope first (one flipped byte or a truncation anywhere is refused), then parses; burn's
//! record loaders run under `catch_unwind`, so a record that does not fit the model is a
//! [`TrainError::Corrupt`], not a panic; the state is then checked against the config and the
//! data ([`check_state`]). Version-1 files (`UNIOMAC1`, no checksum) are refused with a
//! message saying so.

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

const MAGIC: &[u8; 8] = b"UNIOMACK";

/// The magic of format version 1, which had no checksum.
const LEGACY_MAGIC: &[u8; 8] = b"UNIOMAC1";

/// The format version written and read.
pub const VERSION: u32 = 2;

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
    /// CRC-32 (8 hex digits) of each fitted TCK file the run uses, by file name: a resume
    /// refuses a file that changed since the checkpoint was written.
    #[serde(default)]
    pub inputs: std::collections::BTreeMap<String, String>,
    /// With `structure.prefetch`: the lambda the next batch's `C*` is computed with (the one
    /// at the start of the step before it), so a resumed run computes the same `C*`.
    #[serde(default)]
    pub stage1_lambda: Option<Vec<f64>>,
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
            inputs: Default::default(),
            stage1_lambda: None,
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
    let mut buf = Vec::with_capacity(state_json.len() + weights.len() + optim_bytes.len() + 24);
    for part in [&state_json[..], &weights[..], &optim_bytes[..]] {
        buf.extend_from_slice(&(part.len() as u64).to_le_bytes());
        buf.extend_from_slice(part);
    }
    unioma_io::envelope::write_sealed(path, MAGIC, VERSION, &buf)?;
    Ok(())
}

/// The message of a caught panic.
fn panic_text(p: Box<dyn std::any::Any + Send>) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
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
    let bytes = unioma_io::read_bounded(path)?;
    load_bytes(path, &bytes, model, optim)
}

/// [`load`] on the bytes of a checkpoint file (`path` names it in errors).
pub fn load_bytes(
    path: &Path,
    bytes: &[u8],
    model: Model,
    optim: ModuleOptimizer,
) -> Result<(TrainState, Model, ModuleOptimizer)> {
    let corrupt = |what: String| TrainError::Corrupt {
        path: path.to_path_buf(),
        what,
    };
    if bytes.starts_with(LEGACY_MAGIC) {
        return Err(corrupt(format!(
            "checkpoint format 1 carries no checksum and is no longer read (this build reads version {VERSION}); train the run again"
        )));
    }
    let (_, payload) =
        unioma_io::envelope::open(path, bytes, MAGIC, &[VERSION]).map_err(|e| match e {
            unioma_io::IoError::Envelope { reason, .. } => corrupt(reason),
            other => TrainError::File(other),
        })?;
    let mut parts: Vec<&[u8]> = Vec::new();
    let mut at = 0usize;
    for name in ["state", "weights", "optimiser"] {
        let truncated = || corrupt(format!("truncated in the {name} part"));
        let len = payload
            .get(at..at + 8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
            .ok_or_else(truncated)?;
        at += 8;
        let end = usize::try_from(len)
            .ok()
            .and_then(|l| at.checked_add(l))
            .ok_or_else(truncated)?;
        parts.push(payload.get(at..end).ok_or_else(truncated)?);
        at = end;
    }
    if at != payload.len() {
        return Err(corrupt(format!(
            "{} bytes after the optimiser part",
            payload.len() - at
        )));
    }
    let state: TrainState =
        serde_json::from_slice(parts[0]).map_err(|e| corrupt(format!("state: {e}")))?;
    let (weights, moments) = (parts[1].to_vec(), parts[2].to_vec());
    // burn's loaders panic on records that do not fit ("Missing tensors"): catch that.
    let model = crate::quiet::catch_quietly(|| {
        let record =
            burn::store::ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(weights))
                .map_err(|e| format!("weights: {e}"))?;
        Ok::<_, String>(model.load_record(record))
    })
    .map_err(|p| corrupt(format!("weights do not fit the model ({})", panic_text(p))))?
    .map_err(corrupt)?;
    let optim = crate::quiet::catch_quietly(|| {
        optim.from_bytes(burn::tensor::Bytes::from_bytes_vec(moments))
    })
    .map_err(|p| {
        corrupt(format!(
            "optimiser moments do not fit the model ({})",
            panic_text(p)
        ))
    })?
    .map_err(|e| corrupt(format!("optimiser: {e}")))?;
    Ok((state, model, optim))
}

/// Checks a loaded state against the run: its seed, and a position within the schedule
/// (`epochs` epochs of `steps_per_epoch` steps) consistent with its step count and records.
/// A state that fails (an edited `epoch = 99`, a step beyond the schedule) is refused rather
/// than resumed or declared finished.
pub fn check_state(
    path: &Path,
    state: &TrainState,
    seed: u64,
    epochs: usize,
    steps_per_epoch: usize,
    batch_size: usize,
) -> Result<()> {
    let bad = |what: String| TrainError::Corrupt {
        path: path.to_path_buf(),
        what: format!("state does not fit the run: {what}"),
    };
    if state.seed != seed {
        return Err(bad(format!(
            "seed {} but the config says {seed}",
            state.seed
        )));
    }
    if state.epoch > epochs {
        return Err(bad(format!(
            "epoch {} is beyond the schedule of {epochs} epochs",
            state.epoch
        )));
    }
    let limit = if state.epoch == epochs {
        1
    } else {
        steps_per_epoch
    };
    if state.batch_in_epoch >= limit {
        return Err(bad(format!(
            "batch {} of epoch {}, but an epoch has {steps_per_epoch} batches",
            state.batch_in_epoch, state.epoch
        )));
    }
    let want = (state.epoch as u64) * steps_per_epoch as u64 + state.batch_in_epoch as u64;
    if state.step != want {
        return Err(bad(format!(
            "step {} but epoch {} batch {} means step {want}",
            state.step, state.epoch, state.batch_in_epoch
        )));
    }
    if state.epochs.len() != state.epoch {
        return Err(bad(format!(
            "{} epoch records for {} finished epochs",
            state.epochs.len(),
            state.epoch
        )));
    }
    if let Some((best, loss)) = state.best {
        if best == 0 || best > state.epoch || !loss.is_finite() {
            return Err(bad(format!(
                "best epoch {best} (validation loss {loss}) after {} epochs",
                state.epoch
            )));
        }
    }
    if state.alpha.is_some_and(|a| !(a.is_finite() && a >= 0.0)) {
        return Err(bad(format!(
            "alpha {:?} is not a finite weight",
            state.alpha
        )));
    }
    if state.finished && state.batch_in_epoch != 0 {
        return Err(bad("finished in the middle of an epoch".into()));
    }
    if state.epoch_samples > state.batch_in_epoch * batch_size || !state.epoch_loss_sum.is_finite()
    {
        return Err(bad(format!(
            "the running epoch sums ({} samples, loss {}) do not fit {} batches",
            state.epoch_samples, state.epoch_loss_sum, state.batch_in_epoch
        )));
    }
    Ok(())
}
