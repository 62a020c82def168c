//! Atomic writes: a temporary file in the same folder, flushed and synced, then renamed over
//! the target, so an interrupted or failed write never leaves a half-written file where a good
//! one was. The temporary file is removed on every failure, a panic of the writer included.
//!
//! ```
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("out.txt");
//! unioma_io::write_atomic(&path, b"hello").unwrap();
//! assert_eq!(std::fs::read(&path).unwrap(), b"hello");
//! // A failing writer leaves the old contents and no temporary file.
//! let err = unioma_io::write_atomic_with(&path, |_| Err(std::io::Error::other("disk full")));
//! assert!(err.is_err());
//! assert_eq!(std::fs::read(&path).unwrap(), b"hello");
//! assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
//! ```

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{IoError, Result};

/// Distinguishes temporary files of concurrent writers in one process.
static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Removes the temporary file when dropped before [`TempGuard::keep`].
struct TempGuard {
    path: PathBuf,
    armed: bool,
}

impl TempGuard {
    fn keep(mut self) {
        self.armed = false;
    }
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if self.armed {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// The temporary file used for `path`: hidden, in the same folder (so the rename stays on one
/// file system), unique per process and call.
pub fn temp_path(path: &Path) -> PathBuf {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    dir.join(format!(
        ".{}.tmp{}-{}",
        path.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ))
}

/// `path`'s contents written by `write` to its temporary file, flushed and synced: what is
/// left is the rename (the guard removes the temporary file if that never happens).
fn stage(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<TempGuard> {
    let tmp = temp_path(path);
    let file =
        File::create(&tmp).map_err(|e| IoError::io(path, "create a temporary file for", e))?;
    let guard = TempGuard {
        path: tmp,
        armed: true,
    };
    let mut w = BufWriter::new(file);
    write(&mut w)
        .and_then(|()| w.flush())
        .and_then(|()| w.get_ref().sync_all())
        .map_err(|e| IoError::io(path, "write", e))?;
    Ok(guard)
}

/// Renames a staged file over `path`.
fn commit(path: &Path, guard: TempGuard) -> Result<()> {
    std::fs::rename(&guard.path, path).map_err(|e| IoError::io(path, "rename into", e))?;
    guard.keep();
    Ok(())
}

/// Writes `path` atomically; `write` streams the contents.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<()> {
    commit(path, stage(path, write)?)
}

/// [`write_atomic_with`] for bytes in memory.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// Writes files that belong together (a dataset's splits and manifest, a solve's factors):
/// every one to its temporary file first, and only when all are written and synced, each
/// renamed over its target in the order given. A failed write (a full disk, a folder that is
/// a file) leaves every old file as it was and no temporary file.
///
/// ```
/// let dir = tempfile::tempdir().unwrap();
/// let (a, b) = (dir.path().join("a"), dir.path().join("b"));
/// unioma_io::write_atomic_group(&[(a.as_path(), b"1".as_slice()), (b.as_path(), b"2")]).unwrap();
/// // The second target cannot be written (its folder does not exist): the first keeps "1".
/// let bad = dir.path().join("missing/c");
/// assert!(unioma_io::write_atomic_group(&[(a.as_path(), b"new".as_slice()), (bad.as_path(), b"3")]).is_err());
/// assert_eq!(std::fs::read(&a).unwrap(), b"1");
/// ```
pub fn write_atomic_group(files: &[(&Path, &[u8])]) -> Result<()> {
    let staged = files
        .iter()
        .map(|&(path, bytes)| Ok((path, stage(path, |w| w.write_all(bytes))?)))
        .collect::<Result<Vec<_>>>()?;
    for (path, guard) in staged {
        commit(path, guard)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_group_is_written_whole_or_not_at_all() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.bin"), dir.path().join("b.bin"));
        write_atomic_group(&[(a.as_path(), b"a1".as_slice()), (b.as_path(), b"b1")]).unwrap();
        // The second file's folder is a file: nothing of the new group lands.
        let blocked = dir.path().join("a.bin").join("c.bin");
        let e = write_atomic_group(&[
            (a.as_path(), b"a2".as_slice()),
            (b.as_path(), b"b2"),
            (blocked.as_path(), b"c2"),
        ])
        .unwrap_err();
        assert!(e.to_string().contains("c.bin"), "{e}");
        assert_eq!(std::fs::read(&a).unwrap(), b"a1");
        assert_eq!(std::fs::read(&b).unwrap(), b"b1");
        assert_eq!(entries(dir.path()), vec!["a.bin", "b.bin"]);
        write_atomic_group(&[(a.as_path(), b"a3".as_slice()), (b.as_path(), b"b3")]).unwrap();
        assert_eq!(std::fs::read(&b).unwrap(), b"b3");
    }

    #[test]
    fn replaces_the_old_contents() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.bin");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        assert_eq!(entries(dir.path()), vec!["a.bin"]);
    }

    #[test]
    fn a_failed_write_removes_the_temporary_file_and_keeps_the_old_one() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.bin");
        write_atomic(&p, b"good").unwrap();
        let e = write_atomic_with(&p, |w| {
            w.write_all(b"half")?;
            Err(std::io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(
            matches!(
                e,
                IoError::Io {
                    action: "write",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("a.bin") && e.to_string().contains("disk full"));
        assert_eq!(std::fs::read(&p).unwrap(), b"good");
        assert_eq!(entries(dir.path()), vec!["a.bin"]);
    }

    #[test]
    fn a_panicking_writer_removes_the_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.bin");
        let r = std::panic::catch_unwind(|| {
            let _ = write_atomic_with(&p, |_| panic!("writer bug"));
        });
        assert!(r.is_err());
        assert!(entries(dir.path()).is_empty());
    }

    #[test]
    fn a_failed_rename_removes_the_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        // The target is a non-empty folder: the rename fails after the write succeeded.
        let p = dir.path().join("taken");
        std::fs::create_dir(&p).unwrap();
        std::fs::write(p.join("x"), b"x").unwrap();
        let e = write_atomic(&p, b"data").unwrap_err();
        assert!(
            matches!(
                e,
                IoError::Io {
                    action: "rename into",
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(entries(dir.path()), vec!["taken"]);
    }

    #[test]
    fn a_missing_folder_is_a_typed_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("no/such/a.bin");
        let e = write_atomic(&p, b"x").unwrap_err();
        assert!(e.to_string().contains("no/such/a.bin"), "{e}");
    }

    #[test]
    fn temporary_names_are_unique() {
        let p = Path::new("/x/y.json");
        assert_ne!(temp_path(p), temp_path(p));
        assert_eq!(temp_path(p).parent(), Some(Path::new("/x")));
    }
}
