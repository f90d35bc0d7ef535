//! The checkpoint store: `RUN/checkpoints/<step>/` folders written atomically, verified on load, pruned by a
//! retention policy.
//!
//! Layout of one checkpoint (the folder name is the step, zero-padded to 10 digits so names sort by step):
//!
//! ```text
//! RUN/checkpoints/0000001000/
//!     model.safetensors  ema.safetensors  optimizer.safetensors   (whatever files the trainer passes)
//!     state.json         {"format", "step", "files": {name: {sha256, bytes}}, "state": {...trainer state...}}
//! RUN/checkpoints/latest                                           the folder name of the newest checkpoint
//! ```
//!
//! A save writes everything into `.tmp-<step>-<pid>/`, fsyncs every file and the folder, renames the folder to
//! its final name, then replaces `latest` atomically. A crash at any point leaves either no new folder (only a
//! `.tmp-*` that [`CheckpointStore::clean_stale`] removes) or a complete one. `state.json` is serialised with
//! sorted keys, so the same state produces byte-identical files.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::atomic::{sync_dir, write_atomic, write_synced};

/// Format tag written into every `state.json`.
pub const FORMAT: &str = "avdc-checkpoint-1";

/// Errors of the checkpoint store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// An I/O operation on `path` failed (disk full, permissions, ...). Existing checkpoints are untouched.
    #[error("checkpoint I/O failed on {path}: {source}")]
    Io {
        /// The file or folder concerned.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A checkpoint folder is damaged (missing file, checksum mismatch, unreadable state.json).
    #[error("checkpoint {path} is damaged: {reason}")]
    Damaged {
        /// The checkpoint folder.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A file name given to [`CheckpointStore::save`] is not a plain file name.
    #[error("invalid checkpoint file name {0:?}: must be a plain file name other than state.json")]
    BadName(String),
}

/// Which checkpoints [`CheckpointStore::retain`] keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Retention {
    /// Keep the newest `keep_last` checkpoints (at least 1 is always kept).
    pub keep_last: usize,
    /// Also keep every checkpoint whose step is a multiple of this (0 = none).
    pub keep_every: u64,
}

impl Default for Retention {
    fn default() -> Self {
        Retention {
            keep_last: 3,
            keep_every: 0,
        }
    }
}

/// A checkpoint folder on disk.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckpointInfo {
    /// Training step the checkpoint was taken at.
    pub step: u64,
    /// Its folder.
    pub path: PathBuf,
}

/// A verified checkpoint, read back.
#[derive(Debug, Clone)]
pub struct LoadedCheckpoint {
    /// Step and folder.
    pub info: CheckpointInfo,
    /// File name → bytes, checksums verified.
    pub files: BTreeMap<String, Vec<u8>>,
    /// The trainer state saved with it.
    pub state: serde_json::Value,
    /// Newer checkpoints that were found damaged and skipped, with the reason (to be reported to the user).
    pub skipped: Vec<(PathBuf, String)>,
}

#[derive(Debug, Serialize, Deserialize)]
struct FileEntry {
    sha256: String,
    bytes: u64,
}

#[derive(Debug, Serialize, Deserialize)]
struct StateFile {
    format: String,
    step: u64,
    files: BTreeMap<String, FileEntry>,
    state: serde_json::Value,
}

/// The `checkpoints/` folder of a run.
#[derive(Debug, Clone)]
pub struct CheckpointStore {
    dir: PathBuf,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// Folder name of a step.
pub fn step_dir_name(step: u64) -> String {
    format!("{step:010}")
}

impl CheckpointStore {
    /// The store of run folder `run_dir` (`run_dir/checkpoints`); creates the folder.
    pub fn open(run_dir: &Path) -> Result<CheckpointStore, StoreError> {
        let dir = run_dir.join("checkpoints");
        fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        Ok(CheckpointStore { dir })
    }

    /// The `checkpoints/` folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Removes temporary folders left by interrupted saves. Call it only while holding the run lock.
    pub fn clean_stale(&self) -> Result<Vec<PathBuf>, StoreError> {
        let mut removed = Vec::new();
        for entry in fs::read_dir(&self.dir).map_err(io_err(&self.dir))? {
            let entry = entry.map_err(io_err(&self.dir))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with(".tmp-") || name.starts_with(".latest.tmp-") {
                let p = entry.path();
                if p.is_dir() {
                    fs::remove_dir_all(&p).map_err(io_err(&p))?;
                } else {
                    fs::remove_file(&p).map_err(io_err(&p))?;
                }
                removed.push(p);
            }
        }
        Ok(removed)
    }

    /// Complete checkpoint folders (names that parse as a step), ascending by step. Not verified.
    pub fn list(&self) -> Result<Vec<CheckpointInfo>, StoreError> {
        let mut out = Vec::new();
        for entry in fs::read_dir(&self.dir).map_err(io_err(&self.dir))? {
            let entry = entry.map_err(io_err(&self.dir))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.len() == 10
                && name.bytes().all(|b| b.is_ascii_digit())
                && entry.path().is_dir()
                && let Ok(step) = name.parse::<u64>()
            {
                out.push(CheckpointInfo {
                    step,
                    path: entry.path(),
                });
            }
        }
        out.sort_by_key(|c| c.step);
        Ok(out)
    }

    /// Saves a checkpoint atomically and points `latest` at it.
    ///
    /// `files` are (file name, bytes); `state` is the trainer state (step, RNG, loader cursor, config hash, ...).
    /// If a valid checkpoint of the same step already exists (a resumed run saving the step it resumed from), it
    /// is kept as is; a damaged one is moved aside to `.damaged-<step>-<pid>` first.
    pub fn save(
        &self,
        step: u64,
        files: &[(&str, &[u8])],
        state: &serde_json::Value,
    ) -> Result<CheckpointInfo, StoreError> {
        for (name, _) in files {
            if name.is_empty()
                || *name == "state.json"
                || name.contains('/')
                || name.contains('\\')
                || name.starts_with('.')
            {
                return Err(StoreError::BadName((*name).to_string()));
            }
        }
        let final_dir = self.dir.join(step_dir_name(step));
        let info = CheckpointInfo {
            step,
            path: final_dir.clone(),
        };
        if final_dir.exists() {
            if self.verify(&final_dir).is_ok() {
                self.write_latest(step)?;
                return Ok(info);
            }
            let aside = self.dir.join(format!(
                ".damaged-{}-{}",
                step_dir_name(step),
                std::process::id()
            ));
            fs::rename(&final_dir, &aside).map_err(io_err(&final_dir))?;
        }
        let tmp = self.dir.join(format!(
            ".tmp-{}-{}",
            step_dir_name(step),
            std::process::id()
        ));
        let result = self.write_folder(&tmp, step, files, state);
        if let Err(e) = result {
            let _ = fs::remove_dir_all(&tmp);
            return Err(e);
        }
        fs::rename(&tmp, &final_dir).map_err(io_err(&final_dir))?;
        sync_dir(&self.dir).map_err(io_err(&self.dir))?;
        self.write_latest(step)?;
        Ok(info)
    }

    fn write_folder(
        &self,
        tmp: &Path,
        step: u64,
        files: &[(&str, &[u8])],
        state: &serde_json::Value,
    ) -> Result<(), StoreError> {
        if tmp.exists() {
            fs::remove_dir_all(tmp).map_err(io_err(tmp))?;
        }
        fs::create_dir_all(tmp).map_err(io_err(tmp))?;
        let mut entries = BTreeMap::new();
        for (i, (name, bytes)) in files.iter().enumerate() {
            let p = tmp.join(name);
            write_synced(&p, bytes).map_err(io_err(&p))?;
            fault_point(i + 1);
            entries.insert(
                (*name).to_string(),
                FileEntry {
                    sha256: sha256_hex(bytes),
                    bytes: bytes.len() as u64,
                },
            );
        }
        let sf = StateFile {
            format: FORMAT.to_string(),
            step,
            files: entries,
            state: state.clone(),
        };
        let text = serde_json::to_vec_pretty(&sf).map_err(|e| StoreError::Io {
            path: tmp.join("state.json"),
            source: std::io::Error::other(e),
        })?;
        let p = tmp.join("state.json");
        write_synced(&p, &text).map_err(io_err(&p))?;
        sync_dir(tmp).map_err(io_err(tmp))?;
        Ok(())
    }

    fn write_latest(&self, step: u64) -> Result<(), StoreError> {
        let p = self.dir.join("latest");
        write_atomic(&p, format!("{}\n", step_dir_name(step)).as_bytes()).map_err(io_err(&p))
    }

    /// Reads and verifies one checkpoint folder (see [`verify_folder`]).
    pub fn verify(&self, dir: &Path) -> Result<LoadedCheckpoint, StoreError> {
        verify_folder(dir)
    }

    /// The newest valid checkpoint, or `None` when the run has none. Damaged newer ones are listed in
    /// [`LoadedCheckpoint::skipped`]; if every checkpoint is damaged, the newest one's error is returned.
    pub fn load_latest(&self) -> Result<Option<LoadedCheckpoint>, StoreError> {
        let mut candidates = self.list()?;
        candidates.reverse();
        // `latest` normally names the highest step; honour it first if it names an older one.
        if let Ok(text) = fs::read_to_string(self.dir.join("latest"))
            && let Ok(step) = text.trim().parse::<u64>()
            && let Some(pos) = candidates.iter().position(|c| c.step == step)
        {
            let c = candidates.remove(pos);
            candidates.insert(0, c);
        }
        let mut skipped = Vec::new();
        let mut first_err = None;
        for c in candidates {
            match self.verify(&c.path) {
                Ok(mut loaded) => {
                    loaded.skipped = skipped;
                    return Ok(Some(loaded));
                }
                Err(e) => {
                    skipped.push((c.path.clone(), e.to_string()));
                    first_err.get_or_insert(e);
                }
            }
        }
        match first_err {
            Some(e) => Err(e),
            None => Ok(None),
        }
    }

    /// Deletes checkpoints outside the retention policy. The newest *valid* checkpoint is never deleted, even if
    /// newer damaged ones exist. Returns the deleted folders.
    pub fn retain(&self, policy: Retention) -> Result<Vec<PathBuf>, StoreError> {
        let all = self.list()?;
        let newest_valid = all
            .iter()
            .rev()
            .find(|c| self.verify(&c.path).is_ok())
            .map(|c| c.step);
        let keep_last = policy.keep_last.max(1);
        let n = all.len();
        let mut deleted = Vec::new();
        for (i, c) in all.iter().enumerate() {
            let recent = i + keep_last >= n;
            let milestone = policy.keep_every > 0 && c.step % policy.keep_every == 0;
            if recent || milestone || Some(c.step) == newest_valid {
                continue;
            }
            fs::remove_dir_all(&c.path).map_err(io_err(&c.path))?;
            deleted.push(c.path.clone());
        }
        if !deleted.is_empty() {
            sync_dir(&self.dir).map_err(io_err(&self.dir))?;
        }
        Ok(deleted)
    }
}

/// Test hook for crash-safety tests, compiled only with the `fault-injection` feature (the crate's own tests and
/// the workspace's end-to-end tests turn it on through dev-dependencies; a plain build has no hook): when the
/// environment variable `AVDC_FAULT_CHECKPOINT_AFTER_FILES=N` is set, the process aborts (like `kill -9`: no
/// destructors, no flush) right after writing the N-th file of a checkpoint.
#[cfg(feature = "fault-injection")]
fn fault_point(files_written: usize) {
    if let Ok(v) = std::env::var("AVDC_FAULT_CHECKPOINT_AFTER_FILES")
        && v.trim().parse::<usize>().ok() == Some(files_written)
    {
        std::process::abort();
    }
}

/// Without the `fault-injection` feature there is no hook.
#[cfg(not(feature = "fault-injection"))]
fn fault_point(_files_written: usize) {}

/// Reads and verifies one checkpoint folder anywhere on disk: `state.json` parses, every file it lists has
/// the recorded size and sha256, and every `*.safetensors` file is structurally sound (see [`check_safetensors`]).
///
/// Why the structure too: a checksum only says the bytes are the ones that were written. A file written broken
/// (a bug, a bad RAM bit before hashing, a hand-edited `state.json`) matches its checksum and would stop every
/// resume; treated as damage, the store falls back to the previous checkpoint and says so.
pub fn verify_folder(dir: &Path) -> Result<LoadedCheckpoint, StoreError> {
    let damaged = |reason: String| StoreError::Damaged {
        path: dir.to_path_buf(),
        reason,
    };
    let sp = dir.join("state.json");
    let text = fs::read(&sp).map_err(|e| damaged(format!("cannot read state.json: {e}")))?;
    let sf: StateFile = serde_json::from_slice(&text)
        .map_err(|e| damaged(format!("state.json does not parse: {e}")))?;
    if sf.format != FORMAT {
        return Err(damaged(format!(
            "state.json format is {:?}, expected {FORMAT:?}",
            sf.format
        )));
    }
    let mut files = BTreeMap::new();
    for (name, entry) in &sf.files {
        let p = dir.join(name);
        let bytes = fs::read(&p).map_err(|e| damaged(format!("cannot read {name}: {e}")))?;
        if bytes.len() as u64 != entry.bytes {
            return Err(damaged(format!(
                "{name} has {} bytes, state.json says {}",
                bytes.len(),
                entry.bytes
            )));
        }
        let sum = sha256_hex(&bytes);
        if sum != entry.sha256 {
            return Err(damaged(format!(
                "{name} sha256 {sum} does not match state.json's {}",
                entry.sha256
            )));
        }
        if name.ends_with(".safetensors") {
            check_safetensors(&bytes).map_err(|reason| damaged(format!("{name}: {reason}")))?;
        }
        files.insert(name.clone(), bytes);
    }
    Ok(LoadedCheckpoint {
        info: CheckpointInfo {
            step: sf.step,
            path: dir.to_path_buf(),
        },
        files,
        state: sf.state,
        skipped: Vec::new(),
    })
}

/// Checks that `bytes` is a structurally sound safetensors file: an 8-byte header length that fits the file, a
/// JSON header of tensors whose dtype, shape and data offsets fit the data section (the `safetensors` crate's own
/// validation; it borrows the bytes, nothing is copied). Returns what is wrong.
pub fn check_safetensors(bytes: &[u8]) -> Result<(), String> {
    safetensors::SafeTensors::deserialize(bytes)
        .map(|_| ())
        .map_err(|e| format!("not a valid safetensors file: {e}"))
}
