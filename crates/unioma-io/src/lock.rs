//! Exclusive locks on the folders a command writes (a run, an experiment cell, a dataset), so
//! that two processes never write one folder at once.
//!
//! The lock is an advisory `flock` on a small file (`.unioma.lock` in the folder), held for as
//! long as the [`FolderLock`] lives. The operating system releases it when the process ends,
//! however it ends, so a crash never leaves a folder locked: the next writer takes it over.
//! The file records the holder (pid, host, start time, command) for the message a second
//! writer gets, and is emptied on a clean release; a holder still recorded when the lock is
//! taken is one that ended without releasing it ([`FolderLock::stale`]).
//!
//! The file itself is never removed: removing a lock file while another process has it open
//! would let two processes lock two different files of the same name.
//!
//! ```
//! let dir = tempfile::tempdir().unwrap();
//! let lock = unioma_io::FolderLock::acquire(dir.path()).unwrap();
//! // A second writer (here: the same process again) is refused, naming the holder.
//! let e = unioma_io::FolderLock::acquire(dir.path()).unwrap_err();
//! assert!(e.to_string().contains(&format!("pid {}", std::process::id())), "{e}");
//! drop(lock);
//! assert!(unioma_io::FolderLock::acquire(dir.path()).is_ok());
//! ```

use std::fmt;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::error::{IoError, Result};

/// The lock file's name inside a locked folder.
pub const LOCK_FILE: &str = ".unioma.lock";

/// Who holds (or last held without releasing) a lock.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Holder {
    /// Process id.
    pub pid: u32,
    /// Host name.
    pub host: String,
    /// When the lock was taken, seconds since the Unix epoch.
    pub started: u64,
    /// The holder's command line.
    pub command: String,
}

impl Holder {
    fn this_process() -> Self {
        Holder {
            pid: std::process::id(),
            host: host_name(),
            started: now(),
            command: std::env::args().collect::<Vec<_>>().join(" "),
        }
    }

    fn to_text(&self) -> String {
        format!(
            "pid={}\nhost={}\nstarted={}\ncommand={}\n",
            self.pid,
            self.host,
            self.started,
            self.command.replace('\n', " ")
        )
    }

    fn parse(text: &str) -> Option<Self> {
        let field = |k: &str| {
            text.lines()
                .find_map(|l| l.strip_prefix(k)?.strip_prefix('='))
                .map(str::to_string)
        };
        Some(Holder {
            pid: field("pid")?.parse().ok()?,
            host: field("host")?,
            started: field("started")?.parse().ok()?,
            command: field("command").unwrap_or_default(),
        })
    }
}

impl fmt::Display for Holder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let age = now().saturating_sub(self.started);
        write!(
            f,
            "pid {} on host {}, started {} ago (Unix time {})",
            self.pid,
            self.host,
            human_age(age),
            self.started
        )?;
        if !self.command.is_empty() {
            write!(f, ": `{}`", self.command)?;
        }
        Ok(())
    }
}

/// An exclusive lock on a folder, released when dropped (and by the operating system when the
/// process ends).
#[derive(Debug)]
pub struct FolderLock {
    file: File,
    path: PathBuf,
    stale: Option<Holder>,
}

impl FolderLock {
    /// Creates `dir` if needed and locks it (`dir/.unioma.lock`). Another live holder is an
    /// [`IoError::Locked`] naming it; never waits.
    pub fn acquire(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| IoError::io(dir, "create", e))?;
        Self::acquire_file(&dir.join(LOCK_FILE))
    }

    /// Locks the lock file `path` itself (for a lock kept beside what it guards: an experiment
    /// cell's folder is cleared under its lock). Its folder must exist.
    pub fn acquire_file(path: &Path) -> Result<Self> {
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .map_err(|e| IoError::io(path, "open the lock file", e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut text = Vec::new();
                let _ = file.read_to_end(&mut text);
                return Err(IoError::Locked {
                    path: path.to_path_buf(),
                    holder: Holder::parse(&String::from_utf8_lossy(&text)),
                });
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(IoError::io(path, "lock", e));
            }
        }
        let mut text = Vec::new();
        file.read_to_end(&mut text)
            .map_err(|e| IoError::io(path, "read the lock file", e))?;
        let stale = Holder::parse(&String::from_utf8_lossy(&text));
        let me = Holder::this_process();
        file.set_len(0)
            .and_then(|()| file.seek(SeekFrom::Start(0)).map(drop))
            .and_then(|()| file.write_all(me.to_text().as_bytes()))
            .and_then(|()| file.sync_data())
            .map_err(|e| IoError::io(path, "write the lock file", e))?;
        Ok(FolderLock {
            file,
            path: path.to_path_buf(),
            stale,
        })
    }

    /// The holder recorded in the lock file when this lock was taken: a process that ended
    /// without releasing it (killed, crashed). Its lock was taken over.
    pub fn stale(&self) -> Option<&Holder> {
        self.stale.as_ref()
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        // Emptied while still held: a clean release leaves no holder behind.
        let _ = self.file.set_len(0);
        let _ = self.file.unlock();
    }
}

fn now() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "unknown".into())
}

fn human_age(s: u64) -> String {
    match s {
        0..=119 => format!("{s} s"),
        120..=7199 => format!("{} min", s / 60),
        7200..=172_799 => format!("{} h", s / 3600),
        _ => format!("{} days", s / 86_400),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_writer_is_refused_with_the_holder_named() {
        let dir = tempfile::tempdir().unwrap();
        let _held = FolderLock::acquire(dir.path()).unwrap();
        let e = FolderLock::acquire(dir.path()).unwrap_err();
        let IoError::Locked { holder, path } = &e else {
            panic!("{e}")
        };
        assert_eq!(path, &dir.path().join(LOCK_FILE));
        let h = holder.as_ref().expect("holder recorded");
        assert_eq!(h.pid, std::process::id());
        assert_eq!(h.host, host_name());
        assert!(now() - h.started < 60);
        assert!(
            e.to_string().contains("in use by another unioma process"),
            "{e}"
        );
    }

    #[test]
    fn a_clean_release_leaves_no_holder_and_a_crash_leaves_a_stale_one() {
        let dir = tempfile::tempdir().unwrap();
        let lock = FolderLock::acquire(dir.path()).unwrap();
        assert!(lock.stale().is_none());
        drop(lock);
        let again = FolderLock::acquire(dir.path()).unwrap();
        assert!(again.stale().is_none(), "released cleanly");
        drop(again);
        // What a killed process leaves: its record in an unlocked file.
        let dead = Holder {
            pid: 999_999,
            host: "elsewhere".into(),
            started: 1,
            command: "unioma train".into(),
        };
        std::fs::write(dir.path().join(LOCK_FILE), dead.to_text()).unwrap();
        let taken = FolderLock::acquire(dir.path()).unwrap();
        assert_eq!(taken.stale(), Some(&dead));
        let text = std::fs::read_to_string(dir.path().join(LOCK_FILE)).unwrap();
        assert_eq!(Holder::parse(&text).unwrap().pid, std::process::id());
    }

    #[test]
    fn a_garbled_lock_file_is_taken_over() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(LOCK_FILE), b"\xff\x00garbage").unwrap();
        let lock = FolderLock::acquire(dir.path()).unwrap();
        assert!(lock.stale().is_none());
    }

    #[test]
    fn holders_round_trip() {
        let h = Holder {
            pid: 7,
            host: "h".into(),
            started: 42,
            command: "a\nb".into(),
        };
        let back = Holder::parse(&h.to_text()).unwrap();
        assert_eq!(back.command, "a b");
        assert_eq!(back.pid, 7);
        assert!(h.to_string().contains("pid 7 on host h"));
    }
}
