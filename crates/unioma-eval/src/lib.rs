//! Evaluation of frozen representations (the protocol: `docs/evaluation.md`): a ridge probe
//! for regression targets and a multinomial logistic probe for classes (penalties chosen on
//! validation), trajectory-pair discrimination, cross-modal retrieval mAP, and PCA/CCA for
//! linear raw-feature baselines.
//! Pure numerics on `ndarray`; no deep-learning dependency.

// `deny`, not `forbid`: ndarray's `s!` macro allows `unsafe_code` inside its expansion.
#![deny(unsafe_code)]

pub mod cca;
pub mod logistic;
pub mod probe;
pub mod retrieval;

/// Errors of the probes and metrics.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Inputs of inconsistent shapes.
    #[error("{what}: {reason}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// What does not fit.
        reason: String,
    },
    /// NaN or infinite input.
    #[error("{what} has a non-finite value at row {row}")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// First row at fault.
        row: usize,
    },
}

/// Result alias.
pub type Result<T> = std::result::Result<T, EvalError>;
