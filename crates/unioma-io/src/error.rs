//! The typed error of this crate: every variant names the file, option or name at fault and
//! what failed.

use std::path::PathBuf;

use thiserror::Error;

/// Everything the helpers of this crate refuse.
#[derive(Debug, Error)]
pub enum IoError {
    /// A file could not be read, written, renamed or created.
    #[error("cannot {action} {path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// "read", "write", "rename into", ...
        action: &'static str,
        /// The cause.
        source: std::io::Error,
    },
    /// A name that would become a path component is unsafe or malformed.
    #[error("invalid {kind} name {name:?}: {reason}")]
    Name {
        /// What the name names ("modality", "dataset", ...).
        kind: &'static str,
        /// The name as given.
        name: String,
        /// Which rule it breaks.
        reason: String,
    },
    /// An allocation that a header, option or file asks for exceeds the memory budget.
    #[error("{what} needs {} but the memory budget is {} (set {} or --memory-budget to raise it)", human(*bytes), human(*budget), BUDGET_ENV_VAR)]
    Budget {
        /// What would be allocated, with the file or option it comes from.
        what: String,
        /// Bytes asked for (saturated at `u128::MAX` when the size itself overflows).
        bytes: u128,
        /// The budget in bytes.
        budget: u128,
    },
    /// The memory budget itself is malformed (`UNIOMA_MEMORY_BUDGET` or `--memory-budget`).
    #[error("invalid memory budget {value:?}: {reason}")]
    BudgetSpec {
        /// The value given.
        value: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A checksummed file failed its checks (magic, version, length or checksum).
    #[error("{path}: {reason}")]
    Envelope {
        /// The file.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
    /// An `.npy` header is unreadable or declares more data than the file or the budget holds.
    #[error("{path}: {reason}")]
    Npy {
        /// The file.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
    /// A folder is locked by another process writing it.
    #[error("{}: in use by another unioma process ({}); wait for it to end or write elsewhere", path.display(), holder.as_ref().map_or_else(|| "holder not recorded".to_string(), |h| h.to_string()))]
    Locked {
        /// The lock file.
        path: PathBuf,
        /// The holder, as its lock file records it.
        holder: Option<crate::lock::Holder>,
    },
}

impl IoError {
    pub(crate) fn io(path: &std::path::Path, action: &'static str, source: std::io::Error) -> Self {
        IoError::Io {
            path: path.to_path_buf(),
            action,
            source,
        }
    }
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, IoError>;

/// The environment variable that overrides the memory budget (`crate::budget::ENV_VAR`): the
/// over-budget message names it.
pub const BUDGET_ENV_VAR: &str = "UNIOMA_MEMORY_BUDGET";

/// `8.0 GiB`-style size for messages.
pub fn human(bytes: u128) -> String {
    if bytes == u128::MAX {
        return "more bytes than fit in 128 bits".into();
    }
    let units = ["B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut v = bytes as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < units.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{bytes} B")
    } else {
        format!("{v:.1} {} ({bytes} bytes)", units[u])
    }
}
