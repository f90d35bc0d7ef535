//! The resume record (`progress.json`), `--shard-of` splitting, and the progress display.
//!
//! Why [`ResumeRecord`] and not "progress": it is what an unfinished run leaves for `--resume` (a file on disk, not
//! a display); the display is [`Reporter`]. The file keeps its name `progress.json` so that a folder left by an
//! older version still resumes.
//!
//! Why a resume record per shard: `--resume` must continue exactly where a killed run stopped and produce the
//! same bytes as an uninterrupted run. After each shard is renamed into place, the record is rewritten
//! atomically with that shard's manifest entry and the input cursor after it (unit index, videos of that unit
//! already written), plus the rejects and warnings so far. A resumed run checks the configuration digest,
//! re-verifies every listed shard by sha256, keeps the longest verified prefix and restarts from its cursor.

use std::io::IsTerminal;
use std::path::Path;
use std::time::{Duration, Instant};

use avdc_datasets::ShardEntry;
use avdc_datasets::manifest::write_atomic;
use serde::{Deserialize, Serialize};

use crate::source::{Reject, Warning};

/// File name of the resume record inside the output folder (removed once the manifest is written).
pub const PROGRESS_FILE: &str = "progress.json";

/// One completed shard and the state after it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardDone {
    /// The shard's manifest entry.
    pub entry: ShardEntry,
    /// Index (within this part's units) of the first unit not fully written.
    pub next_unit: usize,
    /// Videos of `next_unit` already written.
    pub next_video: usize,
    /// Number of rejects recorded when the shard completed.
    pub rejects: usize,
    /// Number of warnings recorded when the shard completed.
    pub warnings: usize,
}

/// The resume record of an unfinished ingest run: what it has written so far, and with what, so `--resume`
/// continues it to the bytes of an uninterrupted run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResumeRecord {
    /// Digest of the resolved configuration; a resume with another configuration is refused.
    pub config_digest: String,
    /// Digest of the unit keys of this part; a resume over changed inputs is refused.
    pub units_digest: String,
    /// Completed shards in order.
    pub shards: Vec<ShardDone>,
    /// Rejects so far.
    pub rejects: Vec<Reject>,
    /// Warnings so far.
    pub warnings: Vec<Warning>,
}

impl ResumeRecord {
    /// Reads the record, `None` when there is none.
    pub fn read(dir: &Path) -> Result<Option<ResumeRecord>, String> {
        let path = dir.join(PROGRESS_FILE);
        match std::fs::read_to_string(&path) {
            Ok(text) => serde_json::from_str(&text)
                .map(Some)
                .map_err(|e| format!("{}: {e}", path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(format!("{}: {e}", path.display())),
        }
    }

    /// Writes the record atomically.
    pub fn write(&self, dir: &Path) -> Result<(), avdc_datasets::manifest::ManifestError> {
        let text = serde_json::to_vec_pretty(self).unwrap_or_default();
        write_atomic(&dir.join(PROGRESS_FILE), &text)
    }
}

/// Parses `i/n` (0 ≤ i < n).
pub fn parse_shard_of(s: &str) -> Result<(u32, u32), String> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| format!("`{s}` is not of the form i/n"))?;
    let i: u32 = i
        .trim()
        .parse()
        .map_err(|_| format!("`{i}` in `{s}` is not a part index"))?;
    let n: u32 = n
        .trim()
        .parse()
        .map_err(|_| format!("`{n}` in `{s}` is not a part count"))?;
    if n == 0 || i >= n {
        return Err(format!("--shard-of {i}/{n}: need 0 <= i < n"));
    }
    Ok((i, n))
}

/// `--shard-of` from the environment: SLURM array (`SLURM_ARRAY_TASK_ID` / `SLURM_ARRAY_TASK_COUNT`, the id made
/// relative to `SLURM_ARRAY_TASK_MIN` when set) or a Kubernetes indexed Job (`JOB_COMPLETION_INDEX` with
/// `AVDC_SHARD_COUNT`, since the Job's completion count is not in the pod's environment).
pub fn shard_of_from_env(
    get: &dyn Fn(&str) -> Option<String>,
) -> Result<Option<(u32, u32)>, String> {
    let num = |k: &str| -> Result<Option<u32>, String> {
        get(k)
            .map(|v| {
                v.trim()
                    .parse::<u32>()
                    .map_err(|_| format!("{k}={v} is not a number"))
            })
            .transpose()
    };
    if let (Some(id), Some(count)) = (num("SLURM_ARRAY_TASK_ID")?, num("SLURM_ARRAY_TASK_COUNT")?) {
        let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
        let i = id
            .checked_sub(min)
            .ok_or_else(|| format!("SLURM_ARRAY_TASK_ID={id} < SLURM_ARRAY_TASK_MIN={min}"))?;
        return parse_shard_of(&format!("{i}/{count}")).map(Some);
    }
    if let Some(i) = num("JOB_COMPLETION_INDEX")? {
        let n = num("AVDC_SHARD_COUNT")?.ok_or_else(|| {
            "JOB_COMPLETION_INDEX is set but AVDC_SHARD_COUNT (the number of parts) is not"
                .to_string()
        })?;
        return parse_shard_of(&format!("{i}/{n}")).map(Some);
    }
    Ok(None)
}

/// The contiguous block `[i*N/n, (i+1)*N/n)` of `total` units that part `i` of `n` processes. Contiguous blocks
/// keep the global order, so merging the parts in part order gives the same video order as one run.
pub fn part_range(total: usize, part: Option<(u32, u32)>) -> std::ops::Range<usize> {
    match part {
        None => 0..total,
        Some((i, n)) => {
            let (i, n, t) = (i as u128, n as u128, total as u128);
            ((i * t / n) as usize)..(((i + 1) * t / n) as usize)
        }
    }
}

/// Progress display: an indicatif bar on a terminal, plain log lines (at most every 2 s) otherwise.
pub struct Reporter {
    bar: Option<indicatif::ProgressBar>,
    last: Option<Instant>,
    quiet: bool,
    total: u64,
}

impl Reporter {
    /// A reporter for `total` units; `quiet` prints nothing.
    pub fn new(total: u64, quiet: bool) -> Reporter {
        let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
            let b = indicatif::ProgressBar::new(total);
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} units {msg} (eta {eta})",
            ) {
                b.set_style(style);
            }
            b
        });
        Reporter {
            bar,
            last: None,
            quiet,
            total,
        }
    }

    /// Reports that `done` units are finished.
    pub fn update(&mut self, done: u64, videos: u64, frames: u64, rejects: usize) {
        if self.quiet {
            return;
        }
        let msg = format!("{videos} videos, {frames} frames, {rejects} rejected");
        if let Some(b) = &self.bar {
            b.set_position(done);
            b.set_message(msg);
            return;
        }
        let due = self
            .last
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(2));
        if due || done == self.total {
            eprintln!("avdc-ingest: {done}/{} units, {msg}", self.total);
            self.last = Some(Instant::now());
        }
    }

    /// Ends the display.
    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_cover_every_unit_once_in_order() {
        for total in [0usize, 1, 7, 66, 1000] {
            for n in 1..6u32 {
                let all: Vec<usize> = (0..n)
                    .flat_map(|i| part_range(total, Some((i, n))))
                    .collect();
                assert_eq!(all, (0..total).collect::<Vec<_>>(), "total {total} n {n}");
            }
        }
    }

    #[test]
    fn shard_of_from_env_reads_slurm_and_indexed_jobs() {
        let env = |pairs: &'static [(&'static str, &'static str)]| {
            move |k: &str| {
                pairs
                    .iter()
                    .find(|(a, _)| *a == k)
                    .map(|(_, v)| v.to_string())
            }
        };
        assert_eq!(shard_of_from_env(&env(&[])).unwrap(), None);
        let slurm = env(&[
            ("SLURM_ARRAY_TASK_ID", "3"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
        ]);
        assert_eq!(shard_of_from_env(&slurm).unwrap(), Some((2, 4)));
        let k8s = env(&[("JOB_COMPLETION_INDEX", "1"), ("AVDC_SHARD_COUNT", "2")]);
        assert_eq!(shard_of_from_env(&k8s).unwrap(), Some((1, 2)));
        assert!(shard_of_from_env(&env(&[("JOB_COMPLETION_INDEX", "1")])).is_err());
        assert!(parse_shard_of("2/2").is_err());
        assert!(parse_shard_of("x").is_err());
    }
}
