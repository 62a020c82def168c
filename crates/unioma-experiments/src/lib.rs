//! From trained runs to the paper's tables and figures: [`evaluate`] turns a run folder into
//! probe scores, retrieval mAP, structure metrics and lambda; [`grid`] expands an experiment
//! file into cells (datasets x methods x seeds) and runs them resumably, shard by shard;
//! [`report`] aggregates the cells into Markdown/CSV tables with paired tests and figures,
//! which [`plots`] draws (PNG and SVG); [`sweep`] expands a `[sweep]` into cells, selects per
//! (dataset, method) on validation only and writes the report's section of it; [`baseline`]
//! measures retrieval on raw features with a linear CCA, before any training. The protocol:
//! `docs/evaluation.md` in the repository.

#![forbid(unsafe_code)]

pub mod baseline;
pub mod evaluate;
pub mod grid;
pub mod plots;
pub mod report;
pub mod sweep;

/// Errors of evaluation, grids and reports.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// Training or opening a run failed.
    #[error(transparent)]
    Train(#[from] unioma_train::TrainError),
    /// A probe refused its input.
    #[error(transparent)]
    Eval(#[from] unioma_eval::EvalError),
    /// The data layer refused its input.
    #[error(transparent)]
    Data(#[from] unioma_data::DataError),
    /// A check of the shared I/O layer failed (an unsafe name, the memory budget, a failed
    /// atomic write).
    #[error(transparent)]
    File(#[from] unioma_io::IoError),
    /// A structure metric refused its kernels.
    #[error(transparent)]
    Kernel(#[from] unioma_kernels::KernelError),
    /// One cell of a grid failed; the cause keeps its type.
    #[error("cell {cell}: {source}")]
    Cell {
        /// `dataset/method/seed k`.
        cell: String,
        /// Why it failed.
        source: Box<ExperimentError>,
    },
    /// An experiment file or option is wrong.
    #[error("{origin}: {message}")]
    Spec {
        /// File or option.
        origin: String,
        /// What to change.
        message: String,
    },
    /// A file could not be read or written.
    #[error("{action} {}: {message}", path.display())]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// "reading", "writing", ...
        action: &'static str,
        /// The cause.
        message: String,
    },
    /// Drawing a plot failed.
    #[error("plot {name}: {message}")]
    Plot {
        /// Plot file stem.
        name: String,
        /// The cause.
        message: String,
    },
}

impl ExperimentError {
    pub(crate) fn io(
        path: &std::path::Path,
        action: &'static str,
        e: impl std::fmt::Display,
    ) -> Self {
        ExperimentError::Io {
            path: path.to_path_buf(),
            action,
            message: e.to_string(),
        }
    }

    pub(crate) fn spec(origin: impl Into<String>, message: impl Into<String>) -> Self {
        ExperimentError::Spec {
            origin: origin.into(),
            message: message.into(),
        }
    }
}

/// Result alias.
pub type Result<T> = std::result::Result<T, ExperimentError>;
