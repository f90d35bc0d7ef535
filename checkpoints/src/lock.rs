//! One training process per run folder.
//!
//! The lock is an advisory `flock` on `DIR/lock` (via [`std::fs::File::try_lock`]), held for the lifetime of the
//! [`RunLock`]. The kernel releases it when the holder dies, however it dies, so a lock left by a `kill -9` is
//! simply taken over by the next start; the file's content only says who holds it, for the error message.
//! Network file systems without `flock` support are not supported for run folders.
//!
//! A lock file is created only inside a folder the tool owns ([`owns_folder`]): one that does not exist yet (it
//! is created), an empty one, or one that already holds a run's files. Why: `--run ~/data` by mistake must not
//! leave a `lock` (and `checkpoints/`) in a folder that belongs to something else.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Who holds (or last held) a run lock.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LockHolder {
    /// Process id.
    pub pid: u32,
    /// Host name, when known.
    pub host: String,
    /// When the lock was taken, seconds since the Unix epoch.
    pub since_unix: u64,
    /// Free-form description (the command line).
    pub command: String,
}

impl std::fmt::Display for LockHolder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "pid {} on {} since unix time {} ({})",
            self.pid, self.host, self.since_unix, self.command
        )
    }
}

/// Why a run lock could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another live process holds the lock.
    #[error("run {path} is locked by another process: {holder}")]
    Held {
        /// The lock file.
        path: PathBuf,
        /// What the lock file says about its holder (best effort).
        holder: String,
    },
    /// The folder exists and is not one the tool owns (see [`owns_folder`]); nothing was created in it.
    #[error(
        "{path} exists and is not a run folder (it is not empty and holds none of {markers}): choose a new folder, or the run folder you meant"
    )]
    NotOwned {
        /// The folder.
        path: PathBuf,
        /// The files that would mark it as the tool's own, for the message.
        markers: String,
    },
    /// The lock file could not be opened or written.
    #[error("cannot use lock file {path}: {source}")]
    Io {
        /// The lock file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
}

/// A held run lock; dropping it releases the lock.
#[derive(Debug)]
pub struct RunLock {
    file: File,
    path: PathBuf,
}

fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .or_else(|_| std::env::var("HOSTNAME"))
        .unwrap_or_else(|_| "unknown-host".to_string())
}

/// Names whose presence marks a folder as a run folder (or an ablation's output folder) of ours.
pub const RUN_MARKERS: &[&str] = &["lock", "config.toml", "checkpoints"];

/// Whether the tool owns `dir`: it does not exist, is an empty folder, or holds one of `markers`.
pub fn owns_folder(dir: &Path, markers: &[&str]) -> bool {
    match std::fs::read_dir(dir) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => true,
        Err(_) => false,
        Ok(mut entries) => entries.next().is_none() || markers.iter().any(|m| dir.join(m).exists()),
    }
}

impl RunLock {
    /// Takes the lock `run_dir/lock`, creating `run_dir` if needed. Fails at once (no waiting) with
    /// [`LockError::Held`] if another live process holds it, and with [`LockError::NotOwned`] (creating nothing)
    /// if `run_dir` is a non-empty folder that holds none of [`RUN_MARKERS`].
    pub fn acquire(run_dir: &Path, command: &str) -> Result<RunLock, LockError> {
        let path = run_dir.join("lock");
        if !owns_folder(run_dir, RUN_MARKERS) {
            return Err(LockError::NotOwned {
                path: run_dir.to_path_buf(),
                markers: RUN_MARKERS.join(", "),
            });
        }
        let io = |source| LockError::Io {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(run_dir).map_err(io)?;
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                let holder = serde_json::from_str::<LockHolder>(&text)
                    .map(|h| h.to_string())
                    .unwrap_or_else(|_| "unknown holder".to_string());
                return Err(LockError::Held { path, holder });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io(e)),
        }
        let holder = LockHolder {
            pid: std::process::id(),
            host: host_name(),
            since_unix: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
            command: command.to_string(),
        };
        let text = serde_json::to_string(&holder).unwrap_or_default();
        file.set_len(0).map_err(io)?;
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        file.write_all(text.as_bytes()).map_err(io)?;
        file.sync_all().map_err(io)?;
        Ok(RunLock { file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let _ = self.file.unlock();
    }
}
