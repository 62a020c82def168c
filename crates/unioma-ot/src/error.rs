//! Typed errors for every way an OT/GW input can be wrong.

use thiserror::Error;

/// Everything the solvers refuse, each naming the argument at fault.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum OtError {
    /// An input has no entries.
    #[error("{name} is empty")]
    Empty {
        /// The argument.
        name: &'static str,
    },
    /// A structure matrix is not square.
    #[error("{name} must be square, got shape ({rows}, {cols})")]
    NotSquare {
        /// The argument.
        name: &'static str,
        /// Rows.
        rows: usize,
        /// Columns.
        cols: usize,
    },
    /// Two arguments disagree in size.
    #[error("{name} has length {got}, but {against} needs {expected}")]
    ShapeMismatch {
        /// The argument.
        name: &'static str,
        /// Its length.
        got: usize,
        /// The length needed.
        expected: usize,
        /// The argument it must match.
        against: &'static str,
    },
    /// A matrix whose shape does not fit the other inputs.
    #[error("{name} has shape ({rows}, {cols}), expected ({expected_rows}, {expected_cols}): {expected_from}")]
    MatrixShape {
        /// The argument.
        name: &'static str,
        /// Its rows.
        rows: usize,
        /// Its columns.
        cols: usize,
        /// The rows needed.
        expected_rows: usize,
        /// The columns needed.
        expected_cols: usize,
        /// Where the expected shape comes from.
        expected_from: &'static str,
    },
    /// A NaN or infinite value.
    #[error("{name} has a non-finite value ({value}) at {index:?}")]
    NonFinite {
        /// The argument.
        name: &'static str,
        /// Row and column.
        index: (usize, usize),
        /// The value found.
        value: f64,
    },
    /// A marginal with a negative (or zero) entry.
    #[error("marginal {name} has entry {value} at index {index}; masses must be positive")]
    NonPositiveMass {
        /// The argument.
        name: &'static str,
        /// Position.
        index: usize,
        /// The value found.
        value: f64,
    },
    /// A marginal that does not sum to one.
    #[error("marginal {name} sums to {sum}, not 1 (tolerance {tol})")]
    NotNormalised {
        /// The argument.
        name: &'static str,
        /// Its sum.
        sum: f64,
        /// Tolerance.
        tol: f64,
    },
    /// The KL loss needs positive entries where it takes logarithms.
    #[error("kl loss needs {requirement} entries in {name}, found {value} at {index:?}")]
    KlDomain {
        /// The argument.
        name: &'static str,
        /// `nonnegative` or `positive`.
        requirement: &'static str,
        /// Row and column.
        index: (usize, usize),
        /// The value found.
        value: f64,
    },
    /// A start coupling whose marginals are not p and q.
    #[error("initial plan has {axis} sums off the marginal by {error} (tolerance {tol})")]
    InfeasibleInit {
        /// `row` or `column`.
        axis: &'static str,
        /// Largest deviation.
        error: f64,
        /// Tolerance.
        tol: f64,
    },
    /// An input of a barycenter is invalid (`index` counts from 0).
    #[error("barycenter input {index}: {source}")]
    BarycenterInput {
        /// Position.
        index: usize,
        /// What is wrong with it.
        source: Box<OtError>,
    },
    /// An invalid option value.
    #[error("invalid option {name}: {reason}")]
    InvalidOption {
        /// The argument.
        name: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A numerical breakdown the solver could not recover from.
    #[error("numerical failure in {stage}: {reason}")]
    Numerical {
        /// Where it failed.
        stage: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, OtError>;
