//! What a run reports: `log.jsonl` (one line per step with every loss part, GW term, lambda,
//! learning rate and phase time; one line per epoch with the validation losses), the progress
//! bar, and the per-epoch records kept in the training state.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};
use crate::loss::LossParts;

/// The log's name in a run folder.
pub const FILE: &str = "log.jsonl";

/// Time spent per phase of one step, in seconds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct PhaseTimes {
    /// Batch assembly and host-to-device copies.
    pub data: f64,
    /// Input kernels (stage 1; on its own thread, by default during the step before).
    pub kernels: f64,
    /// Barycenter (stage 1; on its own thread, by default during the step before).
    pub barycenter: f64,
    /// The GW worker's wait for stage 1 (beside the encoders and the objective's loss: it adds
    /// to the step only through `couplings_wait`).
    pub stage1_wait: f64,
    /// Encoders and loss graph.
    pub forward: f64,
    /// The GW terms' host work: `K_z^m`, the couplings, values and gradients (on their own
    /// thread beside the objective's loss, so only `couplings_wait` adds to the step).
    pub couplings: f64,
    /// Waiting for the GW terms' host work after the objective's loss.
    pub couplings_wait: f64,
    /// Copies across the device boundary: the embeddings to the host, the GW gradients back (a
    /// memcpy on the CPU backend).
    #[serde(default)]
    pub transfer: f64,
    /// Backward pass.
    pub backward: f64,
    /// Optimiser update.
    pub optimiser: f64,
    /// Whole step.
    pub total: f64,
}

impl PhaseTimes {
    /// Adds `o` phase by phase.
    pub fn add(&mut self, o: &PhaseTimes) {
        for (a, b) in self.fields_mut().into_iter().zip(o.fields()) {
            *a += b;
        }
    }

    /// Multiplies every phase by `f`.
    pub fn scale(&mut self, f: f64) {
        for a in self.fields_mut() {
            *a *= f;
        }
    }

    /// Phase names, in the order of [`PhaseTimes::fields`].
    pub const NAMES: [&'static str; 11] = [
        "data",
        "kernels",
        "barycenter",
        "stage1_wait",
        "forward",
        "couplings",
        "couplings_wait",
        "transfer",
        "backward",
        "optimiser",
        "total",
    ];

    /// The phases in [`PhaseTimes::NAMES`] order.
    pub fn fields(&self) -> [f64; 11] {
        [
            self.data,
            self.kernels,
            self.barycenter,
            self.stage1_wait,
            self.forward,
            self.couplings,
            self.couplings_wait,
            self.transfer,
            self.backward,
            self.optimiser,
            self.total,
        ]
    }

    fn fields_mut(&mut self) -> [&mut f64; 11] {
        [
            &mut self.data,
            &mut self.kernels,
            &mut self.barycenter,
            &mut self.stage1_wait,
            &mut self.forward,
            &mut self.couplings,
            &mut self.couplings_wait,
            &mut self.transfer,
            &mut self.backward,
            &mut self.optimiser,
            &mut self.total,
        ]
    }
}

/// One epoch's summary.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EpochRecord {
    /// Epoch (1-based).
    pub epoch: usize,
    /// Mean training loss.
    pub train_loss: f64,
    /// Mean validation contrastive loss.
    pub val_contrastive: f64,
    /// Mean validation `GW(C*, K_z^m)` per modality.
    pub val_gw: Vec<f64>,
    /// The validation loss early stopping compares: `val_contrastive`, plus `alpha sum
    /// lambda_m val_gw_m` with the GW term.
    #[serde(default)]
    pub val_loss: f64,
    /// lambda at the end of the epoch (the sensor importance score).
    pub lambda: Vec<f64>,
    /// Wall time of the epoch's training steps.
    pub seconds: f64,
    /// Training samples per second.
    pub samples_per_second: f64,
}

#[derive(Serialize)]
struct StepLine<'a> {
    kind: &'static str,
    step: u64,
    epoch: usize,
    lr: f64,
    loss: f64,
    contrastive: f64,
    ot: f64,
    gw: &'a [f64],
    lambda: &'a [f64],
    times: &'a PhaseTimes,
}

/// The run's `log.jsonl`, opened for appending (a resumed run goes on in the same file).
pub struct RunLog {
    path: PathBuf,
    file: File,
}

impl RunLog {
    /// Opens (creating) `dir/log.jsonl` for appending.
    pub fn open(dir: &Path) -> Result<Self> {
        let path = dir.join(FILE);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| TrainError::io(&path, "opening", e))?;
        Ok(RunLog { path, file })
    }

    /// Removes the log of an earlier run in `dir` (a fresh run starts a fresh log).
    pub fn remove(dir: &Path) -> Result<()> {
        let path = dir.join(FILE);
        if path.exists() {
            std::fs::remove_file(&path).map_err(|e| TrainError::io(&path, "replacing", e))?;
        }
        Ok(())
    }

    /// Keeps the lines of `dir/log.jsonl` that a checkpoint at `step` (with `epochs` epochs
    /// done) covers: step lines before `step`, epoch lines up to `epochs`; a line cut by a kill
    /// goes too. Replaced atomically, so a second kill leaves either log whole.
    pub fn truncate_to(dir: &Path, step: u64, epochs: usize) -> Result<()> {
        let path = dir.join(FILE);
        if !path.exists() {
            return Ok(());
        }
        let text = unioma_io::read_bounded(&path)?;
        let text = String::from_utf8_lossy(&text);
        let mut kept = String::with_capacity(text.len());
        let mut dropped = false;
        for line in text.split_inclusive('\n') {
            let keep = line.ends_with('\n')
                && serde_json::from_str::<serde_json::Value>(line).is_ok_and(|v| {
                    match v["kind"].as_str() {
                        Some("step") => v["step"].as_u64().is_some_and(|s| s < step),
                        Some("epoch") => v["epoch"].as_u64().is_some_and(|e| e as usize <= epochs),
                        _ => true,
                    }
                });
            if keep {
                kept.push_str(line);
            } else {
                dropped = true;
            }
        }
        if dropped {
            unioma_io::write_atomic(&path, kept.as_bytes())?;
        }
        Ok(())
    }

    fn line(&mut self, text: &str) -> Result<()> {
        // One write per line: a kill leaves at most the last line cut, never two mixed.
        let mut bytes = Vec::with_capacity(text.len() + 1);
        bytes.extend_from_slice(text.as_bytes());
        bytes.push(b'\n');
        self.file
            .write_all(&bytes)
            .map_err(|e| TrainError::io(&self.path, "writing", e))
    }

    /// One step's line.
    pub fn step(
        &mut self,
        step: u64,
        epoch: usize,
        lr: f64,
        loss: f64,
        parts: &LossParts,
        times: &PhaseTimes,
    ) -> Result<()> {
        let line = StepLine {
            kind: "step",
            step,
            epoch,
            lr,
            loss,
            contrastive: parts.contrastive,
            ot: parts.ot,
            gw: &parts.gw,
            lambda: &parts.lambda,
            times,
        };
        self.line(&serde_json::to_string(&line).expect("log serialises"))
    }

    /// One epoch's line.
    pub fn epoch(&mut self, record: &EpochRecord) -> Result<()> {
        let mut line = serde_json::to_value(record).expect("record serialises");
        line["kind"] = "epoch".into();
        self.line(&line.to_string())
    }
}

/// The progress bar of `total` steps starting at `done` (hidden unless `show` and stderr is
/// a terminal).
pub fn progress(show: bool, total: u64, done: u64) -> ProgressBar {
    if !(show && std::io::IsTerminal::is_terminal(&std::io::stderr())) {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::new(total);
    b.set_style(
        ProgressStyle::with_template(
            "{bar:30} {pos}/{len} steps {elapsed_precise} eta {eta} {msg}",
        )
        .expect("valid template"),
    );
    b.set_position(done);
    b
}

/// The progress bar's message after a step.
pub fn progress_message(loss: f64, parts: &LossParts, samples: usize, seconds: f64) -> String {
    let lam: Vec<String> = parts.lambda.iter().map(|l| format!("{l:.2}")).collect();
    format!(
        "loss {loss:.4} (c {:.4}, gw {:.4}) λ [{}] {:.0} samples/s",
        parts.contrastive,
        parts.gw.iter().sum::<f64>(),
        lam.join(" "),
        samples as f64 / seconds
    )
}
