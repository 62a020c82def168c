//! Digests beside plain-text files that are read back and trusted (an experiment cell's
//! `eval.json`): the file stays readable JSON, its CRC-32 sits in `<file>.crc32`, and a reader
//! that finds the two disagree knows the file was edited or damaged since it was written.
//!
//! A file without its digest (written before digests were kept, or by hand) reads as
//! [`Verified::NoDigest`]: the caller decides whether that is acceptable.
//!
//! ```
//! use unioma_io::digest::{read_verified, write_with_digest, Verified};
//! let dir = tempfile::tempdir().unwrap();
//! let p = dir.path().join("eval.json");
//! write_with_digest(&p, b"{\"map\": 0.5}").unwrap();
//! assert!(matches!(read_verified(&p).unwrap(), Verified::Checked(_)));
//! std::fs::write(&p, b"{\"map\": 9.5}").unwrap();
//! assert!(read_verified(&p).is_err());
//! ```

use std::path::{Path, PathBuf};

use crate::error::{IoError, Result};

/// What [`read_verified`] found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verified {
    /// The contents, matching their digest.
    Checked(Vec<u8>),
    /// The contents; there is no digest to check them against.
    NoDigest(Vec<u8>),
}

impl Verified {
    /// The contents, checked or not.
    pub fn into_bytes(self) -> Vec<u8> {
        match self {
            Verified::Checked(b) | Verified::NoDigest(b) => b,
        }
    }
}

/// The digest file of `path`: `<path>.crc32`.
pub fn digest_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".crc32");
    path.with_file_name(name)
}

/// The CRC-32 of `bytes` as eight lower-case hex digits.
pub fn crc32_hex(bytes: &[u8]) -> String {
    format!("{:08x}", crc32fast::hash(bytes))
}

/// Writes the digest, then the file, each atomically: where the file exists its digest is
/// already in place (a kill between the two leaves a digest without its file, which readers
/// ignore).
pub fn write_with_digest(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::write_atomic(&digest_path(path), crc32_hex(bytes).as_bytes())?;
    crate::write_atomic(path, bytes)
}

/// Reads `path` (bounded by the memory budget) and checks it against its digest when one is
/// there; a mismatch is an [`IoError::Envelope`] naming the file.
pub fn read_verified(path: &Path) -> Result<Verified> {
    let bytes = crate::read_bounded(path)?;
    let dpath = digest_path(path);
    let recorded = match std::fs::read(&dpath) {
        Ok(d) => d,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Ok(Verified::NoDigest(bytes));
        }
        Err(e) => return Err(IoError::io(&dpath, "read", e)),
    };
    let recorded = String::from_utf8_lossy(&recorded).trim().to_string();
    let actual = crc32_hex(&bytes);
    if recorded != actual {
        return Err(IoError::Envelope {
            path: path.to_path_buf(),
            reason: format!(
                "the contents do not match their digest ({} records CRC-32 {recorded}, the file has {actual}): edited or damaged since it was written",
                dpath.display()
            ),
        });
    }
    Ok(Verified::Checked(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_and_its_digest_round_trip_and_any_edit_is_caught() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("eval.json");
        write_with_digest(&p, b"abc").unwrap();
        assert_eq!(
            read_verified(&p).unwrap(),
            Verified::Checked(b"abc".to_vec())
        );
        assert_eq!(
            std::fs::read_to_string(digest_path(&p)).unwrap(),
            crc32_hex(b"abc")
        );
        for edit in [&b"abd"[..], b"ab", b"abcd", b""] {
            std::fs::write(&p, edit).unwrap();
            let e = read_verified(&p).unwrap_err();
            assert!(e.to_string().contains("eval.json"), "{e}");
            assert!(e.to_string().contains("edited or damaged"), "{e}");
        }
    }

    #[test]
    fn a_file_without_a_digest_says_so() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.json");
        std::fs::write(&p, b"{}").unwrap();
        assert_eq!(
            read_verified(&p).unwrap(),
            Verified::NoDigest(b"{}".to_vec())
        );
        assert_eq!(digest_path(&p), dir.path().join("x.json.crc32"));
    }
}
