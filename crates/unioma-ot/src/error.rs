//! Typed errors for every way an OT/GW input can be wrong.

use thiserror::Error;

/// Everything the solvers refuse, each naming the argument at fault.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum OtError {
    /// An input has no entries.
    #[error("{name} is empty")]
    Empty { name: &'static str },
    /// A structure matrix is not square.
    #[error("{name} must be square, got shape ({rows}, {cols})")]
    NotSquare {
        name: &'static str,
        rows: usize,
        cols: usize,
    },
    /// Two arguments disagree in size.
    #[error("{name} has length {got}, but {against} needs {expected}")]
    ShapeMismatch {
        name: &'static str,
        got: usize,
        expected: usize,
        against: &'static str,
    },
    /// A NaN or infinite value.
    #[error("{name} has a non-finite value ({value}) at {index:?}")]
    NonFinite {
        name: &'static str,
        index: (usize, usize),
        value: f64,
    },
    /// A marginal with a negative (or zero) entry.
    #[error("marginal {name} has entry {value} at index {index}; masses must be positive")]
    NonPositiveMass {
        name: &'static str,
        index: usize,
        value: f64,
    },
    /// A marginal that does not sum to one.
    #[error("marginal {name} sums to {sum}, not 1 (tolerance {tol})")]
    NotNormalised {
        name: &'static str,
        sum: f64,
        tol: f64,
    },
    /// The KL loss needs positive entries where it takes logarithms.
    #[error("kl loss needs {requirement} entries in {name}, found {value} at {index:?}")]
    KlDomain {
        name: &'static str,
        requirement: &'static str,
        index: (usize, usize),
        value: f64,
    },
    /// A start coupling whose marginals are not p and q.
    #[error("initial plan has {axis} sums off the marginal by {error} (tolerance {tol})")]
    InfeasibleInit {
        axis: &'static str,
        error: f64,
        tol: f64,
    },
    /// An input of a barycenter is invalid (`index` counts from 0).
    #[error("barycenter input {index}: {source}")]
    BarycenterInput { index: usize, source: Box<OtError> },
    /// An invalid option value.
    #[error("invalid option {name}: {reason}")]
    InvalidOption { name: &'static str, reason: String },
    /// A numerical breakdown the solver could not recover from.
    #[error("numerical failure in {stage}: {reason}")]
    Numerical { stage: &'static str, reason: String },
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, OtError>;
