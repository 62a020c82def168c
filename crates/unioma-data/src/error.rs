//! Typed errors of the data layer, each naming the file and field at fault.

use std::path::PathBuf;

use thiserror::Error;

/// Everything the dataset reader and writer refuse.
#[derive(Debug, Error)]
pub enum DataError {
    /// A file could not be read or written.
    #[error("cannot {action} {path}: {source}")]
    Io {
        path: PathBuf,
        action: &'static str,
        source: std::io::Error,
    },
    /// The manifest is not valid JSON of the expected form (unknown keys included).
    #[error("{path}: {reason}")]
    Manifest { path: PathBuf, reason: String },
    /// A split file is not a readable safetensors file (truncated, corrupt).
    #[error("{path}: not a readable safetensors file ({reason})")]
    Corrupt { path: PathBuf, reason: String },
    /// A split file's bytes do not match the checksum its manifest records.
    #[error("{path}: {reason}")]
    Checksum { path: PathBuf, reason: String },
    /// A split file disagrees with the manifest.
    #[error("{path}: field '{field}': {reason}")]
    Field {
        path: PathBuf,
        field: String,
        reason: String,
    },
    /// A group (trajectory, object) appears in two splits.
    #[error("group {group} of target '{target}' is in both '{a}' and '{b}': splits must be disjoint by group")]
    GroupLeak {
        target: String,
        group: i64,
        a: String,
        b: String,
    },
    /// A name that the dataset does not have.
    #[error("dataset has no {what} '{name}' (it has: {known})")]
    Unknown {
        what: &'static str,
        name: String,
        known: String,
    },
    /// A file check of the shared I/O layer failed: an unsafe name, the memory budget, a
    /// damaged or oversized file, a failed atomic write.
    #[error(transparent)]
    File(#[from] unioma_io::IoError),
    /// An invalid option value.
    #[error("invalid option {name}: {reason}")]
    InvalidOption { name: &'static str, reason: String },
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, DataError>;
