//! # unioma-io
//!
//! General file I/O that every unioma crate uses, in one place:
//!
//! - [`write_atomic`] / [`write_atomic_with`]: a temporary file and a rename, the temporary
//!   removed on failure; [`write_atomic_group`] for files that belong together (all renamed
//!   only once all are written);
//! - [`validate_name`]: the one rule for names that become path components (modalities,
//!   targets, splits, datasets, methods, experiments, runs);
//! - [`budget`]: the memory budget checked before allocating from a header, an option or a
//!   file length (default 8 GiB, `UNIOMA_MEMORY_BUDGET` or `--memory-budget` override it);
//! - [`envelope`]: magic + format version + payload length + CRC-32 around files the project
//!   writes and later trusts;
//! - [`npy`]: `.npy` header checks against the file's real length and the budget;
//! - [`lock`]: exclusive locks on the folders a command writes;
//! - [`digest`]: CRC-32 digests beside plain-text files that are read back.
//!
//! Every failure is an [`IoError`] naming the file, option or name and what failed.
//!
//! ```
//! let dir = tempfile::tempdir().unwrap();
//! let name = "image";
//! unioma_io::validate_name(unioma_io::NameKind::Modality, name).unwrap();
//! let path = dir.path().join(format!("{name}.bin"));
//! unioma_io::envelope::write_sealed(&path, b"UNIOMADC", 1, b"weights").unwrap();
//! let (_, payload) = unioma_io::envelope::read_sealed(&path, b"UNIOMADC", &[1]).unwrap();
//! assert_eq!(payload, b"weights");
//! ```

#![forbid(unsafe_code)]
#![warn(missing_docs)]

mod atomic;
pub mod budget;
pub mod digest;
pub mod envelope;
mod error;
pub mod lock;
mod name;
pub mod npy;

use std::path::Path;

pub use atomic::{temp_path, write_atomic, write_atomic_group, write_atomic_with};
pub use error::{IoError, Result};
pub use lock::FolderLock;
pub use name::{name_problem, validate_name, validate_unique_names, NameKind, MAX_NAME_BYTES};

/// Reads a whole file after checking its length against the memory budget.
pub fn read_bounded(path: &Path) -> Result<Vec<u8>> {
    let len = std::fs::metadata(path)
        .map_err(|e| IoError::io(path, "read", e))?
        .len();
    budget::check(path.display().to_string(), len as u128)?;
    std::fs::read(path).map_err(|e| IoError::io(path, "read", e))
}

/// [`read_bounded`] for text (UTF-8 required; the error names the file).
pub fn read_bounded_to_string(path: &Path) -> Result<String> {
    let bytes = read_bounded(path)?;
    String::from_utf8(bytes).map_err(|e| {
        IoError::io(
            path,
            "read",
            std::io::Error::new(std::io::ErrorKind::InvalidData, e),
        )
    })
}
