//! The CLI's error type: every failure names the file, option or input at fault.

use std::path::PathBuf;

use thiserror::Error;
use unioma_ot::OtError;

/// A failure of one command.
#[derive(Debug, Error)]
pub enum CliError {
    /// A file could not be opened, written or renamed.
    #[error("cannot {action} {path}: {source}")]
    Io {
        path: PathBuf,
        action: &'static str,
        source: std::io::Error,
    },
    /// A file is not a readable `.npy` array of the expected kind.
    #[error("{path}: {reason}")]
    Npy { path: PathBuf, reason: String },
    /// The solver refused its input; `context` says which files it came from.
    #[error("{context}: {source}")]
    Solver { context: String, source: OtError },
    /// The kernel layer refused its input; `context` says which file it came from.
    #[error("{context}: {source}")]
    Kernel {
        context: String,
        source: unioma_kernels::KernelError,
    },
    /// A check of the shared I/O layer failed: an unsafe name, the memory budget, a damaged
    /// or oversized file, a failed atomic write.
    #[error(transparent)]
    File(#[from] unioma_io::IoError),
    /// The data layer refused its input.
    #[error(transparent)]
    Data(#[from] unioma_data::DataError),
    /// Training failed or its config was refused.
    #[error(transparent)]
    Train(#[from] unioma_train::TrainError),
    /// An experiment, evaluation or report failed.
    #[error(transparent)]
    Experiment(#[from] unioma_experiments::ExperimentError),
    /// Arguments that parse but do not fit together.
    #[error("{0}")]
    Usage(String),
}

impl CliError {
    /// Wraps a kernel error with the file it concerns.
    pub fn kernel(
        context: impl Into<String>,
    ) -> impl FnOnce(unioma_kernels::KernelError) -> CliError {
        let context = context.into();
        move |source| CliError::Kernel { context, source }
    }

    /// Wraps a solver error with the files it concerns.
    pub fn solver(context: impl Into<String>) -> impl FnOnce(OtError) -> CliError {
        let context = context.into();
        move |source| CliError::Solver { context, source }
    }
}
