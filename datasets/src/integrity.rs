//! Checking a dataset's shards against its manifest before trusting them: every shard's size and sha256, hashed
//! on a few threads, with a per-shard cache keyed by size and modification time.
//!
//! Why a cache: sha256 runs at the order of a gigabyte per second per thread on SHA-extension CPUs, so a terabyte
//! dataset would cost minutes at every start. A training run checks its dataset when it opens it and records each
//! shard's result in its run folder; a resume re-hashes only the shards whose size or modification time changed
//! since (a rewrite that keeps both is not caught until `avdc-data verify`, which never uses the cache).

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::UNIX_EPOCH;

use serde::{Deserialize, Serialize};

use crate::manifest::{Manifest, ShardEntry};
use crate::shard::file_sha256;

/// One damaged shard.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShardDamage {
    /// The shard file.
    pub path: PathBuf,
    /// What is wrong (missing, size, checksum).
    pub what: String,
}

impl std::fmt::Display for ShardDamage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.what)
    }
}

/// A shard's hash as recorded in the cache.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
struct CacheEntry {
    bytes: u64,
    mtime_ns: u128,
    sha256: String,
}

/// The cache file: shard path (as opened) → what hashing it found.
#[derive(Debug, Default, Serialize, Deserialize)]
struct CacheFile {
    shards: BTreeMap<String, CacheEntry>,
}

/// What [`check_shards`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CheckReport {
    /// Damaged shards, in manifest order (empty: every shard matches the manifest).
    pub damaged: Vec<ShardDamage>,
    /// Shards hashed now.
    pub hashed: usize,
    /// Shards whose result came from the cache.
    pub cached: usize,
}

/// What checking one shard found: the damage, the cache entry to record, whether it came from the cache.
type ShardResult = (Option<ShardDamage>, Option<CacheEntry>, bool);

fn stamp(path: &Path) -> std::io::Result<(u64, u128)> {
    let md = fs::metadata(path)?;
    let mtime = md
        .modified()?
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    Ok((md.len(), mtime))
}

fn compare(path: &Path, entry: &ShardEntry, sha: &str, bytes: u64) -> Option<ShardDamage> {
    if bytes != entry.bytes {
        return Some(ShardDamage {
            path: path.to_path_buf(),
            what: format!(
                "{bytes} bytes, manifest says {} (truncated or rewritten)",
                entry.bytes
            ),
        });
    }
    (sha != entry.sha256).then(|| ShardDamage {
        path: path.to_path_buf(),
        what: format!(
            "sha256 {sha}, manifest says {} (the file changed after ingest)",
            entry.sha256
        ),
    })
}

/// Checks every shard of the dataset at `dir` against `manifest` (size, then sha256), hashing on up to `threads`
/// threads. With `cache`, a shard whose size and modification time match the cached ones takes the cached
/// sha256 instead of being read, and the cache file is rewritten (atomically, under a name of this process)
/// with what was found; a cache that cannot be read is ignored, one that cannot be written is not an error.
pub fn check_shards(
    dir: &Path,
    manifest: &Manifest,
    cache: Option<&Path>,
    threads: usize,
) -> CheckReport {
    let old: CacheFile = cache
        .and_then(|p| fs::read(p).ok())
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();
    let n = manifest.shards.len();
    let results: Mutex<Vec<Option<ShardResult>>> = Mutex::new(vec![None; n]);
    let next = AtomicUsize::new(0);
    let work = || {
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            let Some(entry) = manifest.shards.get(i) else {
                break;
            };
            let path = dir.join(&entry.file);
            let key = path.display().to_string();
            let unreadable = |e: &dyn std::fmt::Display| ShardDamage {
                path: path.clone(),
                what: format!("cannot be read: {e}"),
            };
            let result = match stamp(&path) {
                Err(e) => (Some(unreadable(&e)), None, false),
                Ok((bytes, _)) if bytes != entry.bytes => {
                    (compare(&path, entry, "", bytes), None, false)
                }
                Ok((bytes, mtime_ns)) => match old.shards.get(&key) {
                    Some(c) if c.bytes == bytes && c.mtime_ns == mtime_ns => (
                        compare(&path, entry, &c.sha256, bytes),
                        Some(c.clone()),
                        true,
                    ),
                    _ => match file_sha256(&path) {
                        Ok((sha, read)) => (
                            compare(&path, entry, &sha, read),
                            Some(CacheEntry {
                                bytes: read,
                                mtime_ns,
                                sha256: sha,
                            }),
                            false,
                        ),
                        Err(e) => (Some(unreadable(&e)), None, false),
                    },
                },
            };
            if let Ok(mut r) = results.lock() {
                r[i] = Some(result);
            }
        }
    };
    std::thread::scope(|s| {
        for _ in 1..threads.clamp(1, n.max(1)) {
            s.spawn(work);
        }
        work();
    });
    let results = results.into_inner().unwrap_or_default();
    let mut report = CheckReport::default();
    // Entries of other datasets (a run evaluated elsewhere) are kept; this dataset's are replaced.
    let mut new = old;
    for (entry, r) in manifest.shards.iter().zip(results) {
        let key = dir.join(&entry.file).display().to_string();
        let Some((damage, cached_entry, from_cache)) = r else {
            continue;
        };
        if from_cache {
            report.cached += 1;
        } else if cached_entry.is_some() {
            report.hashed += 1;
        }
        match cached_entry {
            Some(c) => new.shards.insert(key, c),
            None => new.shards.remove(&key),
        };
        report.damaged.extend(damage);
    }
    if let Some(p) = cache
        && report.hashed > 0
        && let Ok(text) = serde_json::to_vec_pretty(&new)
    {
        let mut tmp = p.as_os_str().to_owned();
        tmp.push(format!(".tmp-{}", std::process::id()));
        let tmp = PathBuf::from(tmp);
        if fs::write(&tmp, &text)
            .and_then(|_| fs::rename(&tmp, p))
            .is_err()
        {
            let _ = fs::remove_file(&tmp);
        }
    }
    report
}
