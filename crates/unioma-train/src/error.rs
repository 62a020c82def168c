//! Errors of the trainer: each names the config key, modality, file or shape at fault.

use std::path::PathBuf;

/// Everything that can go wrong before or during training.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The config file or a `--set` override is malformed or names a key that does not exist.
    #[error("config {origin}: {message}")]
    Config {
        /// The file, or `--set KEY=VALUE`.
        origin: String,
        /// What is wrong and, where it helps, what to write instead.
        message: String,
    },
    /// A config value is out of range or inconsistent with the data.
    #[error("config key `{key}`: {reason}")]
    Invalid {
        /// Dotted config key.
        key: String,
        /// What to change.
        reason: String,
    },
    /// The dataset, a split or a batch is unusable.
    #[error(transparent)]
    Data(#[from] unioma_data::DataError),
    /// A kernel could not be built.
    #[error(transparent)]
    Kernel(#[from] unioma_kernels::KernelError),
    /// A GW or barycenter solve failed.
    #[error("{stage}: {source}")]
    Ot {
        /// Which solve (barycenter, coupling of a modality).
        stage: String,
        /// The solver's error.
        source: unioma_ot::OtError,
    },
    /// A loss or gradient became NaN or infinite.
    #[error("step {step}: {what} is not finite ({value}); lower the learning rate or alpha")]
    NonFinite {
        /// Optimiser step.
        step: u64,
        /// The quantity.
        what: String,
        /// Its value.
        value: f64,
    },
    /// The compute device (`optim.device`) is not in this build or not on this machine.
    #[error("optim.device = \"{device}\": {reason}")]
    Device {
        /// The device asked for.
        device: String,
        /// What is missing and how to get it.
        reason: String,
    },
    /// A run folder has no checkpoint to resume from or evaluate.
    #[error("{}: no checkpoint in the run folder (train it first; a fresh `train` without --resume starts one)", path.display())]
    NoCheckpoint {
        /// The checkpoint path looked for.
        path: PathBuf,
    },
    /// A run file exists but cannot be used as it is (truncated, bad magic, corrupt part).
    #[error("{}: {what}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        what: String,
    },
    /// A check of the shared I/O layer failed (an unsafe name, the memory budget, a failed
    /// atomic write).
    #[error(transparent)]
    File(#[from] unioma_io::IoError),
    /// Reading or writing a run file failed.
    #[error("{action} {}: {message}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// "reading", "writing", ...
        action: &'static str,
        /// The cause.
        message: String,
    },
}

/// Result alias of the trainer.
pub type Result<T> = std::result::Result<T, TrainError>;

impl TrainError {
    /// A config value (or option) `key` that is out of range or inconsistent, and why.
    pub fn invalid(key: &str, reason: impl Into<String>) -> Self {
        TrainError::Invalid {
            key: key.to_string(),
            reason: reason.into(),
        }
    }

    pub(crate) fn io(
        path: &std::path::Path,
        action: &'static str,
        e: impl std::fmt::Display,
    ) -> Self {
        TrainError::Io {
            path: path.to_path_buf(),
            action,
            message: e.to_string(),
        }
    }
}
