//! Typed errors of the kernel layer, each naming the input at fault.

use thiserror::Error;

/// Everything the kernels and metrics refuse.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum KernelError {
    /// An input has no entries.
    #[error("{name} is empty")]
    Empty { name: &'static str },
    /// A NaN or infinite value where none may be.
    #[error("{name} has a non-finite value ({value}) at {index:?}")]
    NonFinite {
        name: &'static str,
        index: Vec<usize>,
        value: f64,
    },
    /// Two arguments disagree in shape.
    #[error("{name} has shape {got:?}, expected {expected}")]
    Shape {
        name: &'static str,
        got: Vec<usize>,
        expected: String,
    },
    /// Finite inputs whose result is outside what `f64` can represent, or at a scale where the
    /// method degenerates; `reason` says what and what to do.
    #[error("{name}: {reason}")]
    Range { name: &'static str, reason: String },
    /// A series with no observed value at all.
    #[error("series {index} has every value missing")]
    AllMissing { index: usize },
    /// A fitted TCK model applied to series with another variable count or length.
    #[error("the TCK model was fitted on series of {fitted_t} steps × {fitted_v} variables, got {got_t} × {got_v}")]
    ModelMismatch {
        fitted_t: usize,
        fitted_v: usize,
        got_t: usize,
        got_v: usize,
    },
    /// The median heuristic has nothing to work with.
    #[error("cannot choose an RBF bandwidth: {0}")]
    Bandwidth(String),
    /// An invalid option value.
    #[error("invalid option {name}: {reason}")]
    InvalidOption { name: &'static str, reason: String },
    /// A saved model that cannot be read.
    #[error("TCK model: {0}")]
    Model(String),
    /// A pretrained encoder file that cannot be used.
    #[error("encoder {source_name}: {reason}")]
    Encoder { source_name: String, reason: String },
    /// An error of the GW core.
    #[error(transparent)]
    Ot(#[from] unioma_ot::OtError),
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, KernelError>;

pub(crate) use unioma_ot::pow2_scale;

/// Largest magnitude of finite values (0 when none).
pub(crate) fn max_abs(values: impl IntoIterator<Item = f64>) -> f64 {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(0.0, |m, v| m.max(v.abs()))
}

/// Refuses a NaN or infinite entry of `x`, naming `name` and the entry's index.
pub(crate) fn check_finite<S, D>(name: &'static str, x: &ndarray::ArrayBase<S, D>) -> Result<()>
where
    S: ndarray::Data<Elem = f64>,
    D: ndarray::Dimension,
{
    // Contiguous inputs (nearly all) are scanned branch-free first.
    if let Some(s) = x.as_slice() {
        if unioma_ot::first_non_finite(s).is_none() {
            return Ok(());
        }
    }
    let shape = x.shape();
    for (k, &v) in x.iter().enumerate() {
        if !v.is_finite() {
            let mut index = vec![0; shape.len()];
            let mut rest = k;
            for (d, &len) in shape.iter().enumerate().rev() {
                index[d] = rest % len.max(1);
                rest /= len.max(1);
            }
            return Err(KernelError::NonFinite {
                name,
                index,
                value: v,
            });
        }
    }
    Ok(())
}
