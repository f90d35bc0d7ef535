//! The ingest pipeline: detect → discover → split → load and process in parallel → write in order → manifest.
//!
//! Why this shape:
//! - **Deterministic bytes.** Units are discovered in sorted order and written strictly in that order, whatever
//!   `--jobs` is: each thread of a rayon pool of `jobs` threads runs one loop that takes units from a shared
//!   counter and parks their results in a reorder buffer, and the results are written strictly by index. The
//!   buffer holds at most `4 × jobs` units, so memory stays bounded however large the input is. A unit's
//!   per-frame work (decode, verify, compress) runs in parallel on the same pool, results kept in frame order
//!   (`work.rs` says why the loops are broadcast jobs and cannot deadlock on the buffer).
//! - **`jobs` CPUs, not more.** No thread of its own writes: with one job the calling thread loads, processes
//!   and writes each unit, so a one-CPU job-array slot is not oversubscribed; with more, the pool thread that
//!   parks the next unit in order writes it (`work.rs` says why; the writer's sha256, copies and writes are
//!   a real share of a core on passthrough ingest: `docs/benchmarks.md#history-ingest`).
//! - **Kill safety.** Shards are written as `*.arrow.tmp` and renamed; `progress.json` is rewritten after each
//!   shard; `manifest.json` is written last. A folder without a manifest is unfinished and every reader refuses it.
//! - **Resume.** `--resume` re-verifies the shards listed in `progress.json` by sha256 and continues after the last
//!   good one; since the writer is deterministic the result is byte-identical to an uninterrupted run.
//! - **Job arrays.** `--shard-of i/n` takes the contiguous block `i` of `n` of the units, so `avdc-data merge`
//!   of the parts in order lists the same videos in the same order as one run.
//! - **Bad input is data, not a crash.** A reader or the frame check rejects a video with a reason naming the file;
//!   rejects go to the manifest and to the exit code; `--strict` stops at the first instead.
//! - **Nothing found is not a success.** A run that writes no video (empty input, wrong `--format`, every input
//!   rejected) fails saying what it looked for and what it found, and leaves no dataset behind; a run that fails
//!   removes its temporary files (a half-written shard on a full disk would keep it full).

pub mod process;
pub mod state;
mod work;
mod write;

use std::collections::{BTreeMap, HashMap};
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize};
use std::sync::{Condvar, Mutex};

use avdc_datasets::manifest::{
    CARD_FILE, MANIFEST_FILE, Manifest, PartInfo, STATS_FILE, is_plain_file_name,
};
use avdc_datasets::shard::{
    DEFAULT_SHARD_BYTES, SHARD_SUFFIX, ShardReader, ShardWriter, ShardWriterOptions, TMP_SUFFIX,
    VideoMeta, file_sha256, stats_of,
};
use avdc_datasets::{ShardEntry, ShardError};
use sha2::{Digest, Sha256};

pub use process::{CodecChoice, FrameOptions, Processed, process_loaded, process_video};
pub use state::{
    PROGRESS_FILE, ResumeRecord, ShardDone, parse_shard_of, part_range, shard_of_from_env,
};

use crate::registry::{self, Format, ReaderOptions};
use crate::source::{Reject, SourceReader, Unit};
use work::{Reorder, Work};

/// Tool version recorded in manifests.
pub const TOOL_VERSION: &str = env!("CARGO_PKG_VERSION");
/// Lock file inside the output folder (held with an OS file lock, released when the process dies).
pub const LOCK_FILE: &str = ".avdc.lock";

/// Everything an ingest run needs.
#[derive(Debug, Clone)]
pub struct IngestConfig {
    /// Input folders or files.
    pub inputs: Vec<PathBuf>,
    /// Output dataset folder.
    pub out: PathBuf,
    /// `--format` (None: auto-detect per input).
    pub format: Option<Format>,
    /// Threads doing the per-unit and per-frame work (1: everything on the calling thread's turn, see the
    /// module docs).
    pub jobs: usize,
    /// `--resume`.
    pub resume: bool,
    /// `--shard-of i/n`.
    pub shard_of: Option<(u32, u32)>,
    /// `--strict`.
    pub strict: bool,
    /// Frame geometry and codec.
    pub frames: FrameOptions,
    /// Target shard size in bytes.
    pub shard_bytes: u64,
    /// Options handed to reader constructors.
    pub reader: ReaderOptions,
    /// No progress output.
    pub quiet: bool,
    /// Test hook (feature `fault-injection` only): stop (as if killed) right after this many shards of this run
    /// are complete. Unset, [`FAULT_STOP_AFTER_SHARDS_ENV`] sets it.
    #[cfg(feature = "fault-injection")]
    pub stop_after_shards: Option<usize>,
}

/// Test hook (feature `fault-injection` only): the environment variable that makes a run stop as if killed once
/// this many shards of it are complete, for the end-to-end resume tests of the `avdc-ingest` binary. A plain
/// build has neither the variable nor [`IngestConfig::stop_after_shards`]; the tests get the feature through
/// dev-dependencies (this crate's and the workspace root's).
#[cfg(feature = "fault-injection")]
pub const FAULT_STOP_AFTER_SHARDS_ENV: &str = "AVDC_FAULT_STOP_AFTER_SHARDS";

/// The shard count after which this run stops (the `fault-injection` test hook), `None` to run to the end.
#[cfg(feature = "fault-injection")]
fn stop_after_shards(cfg: &IngestConfig) -> Result<Option<usize>, IngestError> {
    if cfg.stop_after_shards.is_some() {
        return Ok(cfg.stop_after_shards);
    }
    std::env::var(FAULT_STOP_AFTER_SHARDS_ENV)
        .ok()
        .map(|v| {
            v.trim().parse::<usize>().map_err(|_| {
                IngestError::Usage(format!(
                    "{FAULT_STOP_AFTER_SHARDS_ENV}={v} is not a shard count"
                ))
            })
        })
        .transpose()
}

impl IngestConfig {
    /// A configuration with defaults for everything but inputs and output.
    pub fn new(inputs: Vec<PathBuf>, out: PathBuf) -> IngestConfig {
        IngestConfig {
            inputs,
            out,
            format: None,
            jobs: 1,
            resume: false,
            shard_of: None,
            strict: false,
            frames: FrameOptions::default(),
            shard_bytes: DEFAULT_SHARD_BYTES,
            reader: ReaderOptions::default(),
            quiet: true,
            #[cfg(feature = "fault-injection")]
            stop_after_shards: None,
        }
    }
}

/// Errors that stop an ingest run.
#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    /// Bad options (exit code 2).
    #[error("{0}")]
    Usage(String),
    /// Another run holds the output folder (exit code 3).
    #[error("{}: locked by another avdc-ingest run", .0.display())]
    Locked(PathBuf),
    /// A file operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// No reader recognises an input.
    #[error("{}: no reader recognises this input (formats: {}); pass --format", .0.display(), registry::names().join(", "))]
    Undetected(PathBuf),
    /// An input holds a layout's marker file that cannot be parsed (e.g. a broken LeRobot `meta/info.json`).
    #[error("{}: looks like a `{reader}` dataset, but {reason}", input.display())]
    BrokenMarker {
        /// The input.
        input: PathBuf,
        /// The reader whose marker it is.
        reader: String,
        /// The file and what is wrong with it.
        reason: String,
    },
    /// An input needs ffmpeg (videos, LeRobot) and ffmpeg cannot be run.
    #[error("{}: ffmpeg is needed for this input (apt-get install ffmpeg): reader `{reader}`: {reason}", input.display())]
    NeedsFfmpeg {
        /// The input.
        input: PathBuf,
        /// The reader that would read it.
        reader: String,
        /// Why ffmpeg cannot be run.
        reason: String,
    },
    /// The run found nothing to write: an empty folder, the wrong `--format`, or every input rejected. No dataset is
    /// written (an empty "complete" one would block reusing the folder and look like a success).
    #[error("no videos were written: {looked}; found {found}")]
    Nothing {
        /// What was looked for, and where.
        looked: String,
        /// What was found.
        found: String,
        /// The rejects, each naming its input (the exit code is 4 when there are any).
        rejects: Vec<Reject>,
        /// The notes gathered on the way.
        warnings: Vec<crate::source::Warning>,
    },
    /// A reader could not be constructed.
    #[error("reader `{name}`: {reason}")]
    Reader {
        /// Reader name.
        name: String,
        /// Why.
        reason: String,
    },
    /// The output folder is in a state this run must not touch.
    #[error("{}: {reason}", path.display())]
    Output {
        /// The folder.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// `--strict` and an input was rejected.
    #[error("--strict: stopped at the first rejected input: {}: {}", .0.path, .0.reason)]
    Strict(Reject),
    /// The shard writer failed.
    #[error(transparent)]
    Shard(#[from] ShardError),
    /// Writing the manifest or its companions failed.
    #[error(transparent)]
    Manifest(#[from] avdc_datasets::manifest::ManifestError),
    /// The run stopped on request (the `fault-injection` test hook `stop_after_shards`), leaving an unfinished
    /// folder.
    #[cfg(feature = "fault-injection")]
    #[error("stopped after {0} shards (unfinished; continue with --resume)")]
    Stopped(usize),
    /// A bug of ours, not of the input (the folder is left unfinished; `--resume` continues it).
    #[error("internal error: {0} (the output is unfinished; --resume continues it)")]
    Internal(String),
}

/// What a finished run did.
#[derive(Debug, Clone)]
pub struct IngestReport {
    /// The manifest written.
    pub manifest: Manifest,
    /// Shards kept from a previous run by `--resume`.
    pub resumed_shards: usize,
    /// Readers used, per input.
    pub formats: Vec<(PathBuf, Vec<String>)>,
    /// `--resume` found the dataset already complete and did nothing.
    pub already_complete: bool,
}

impl IngestReport {
    /// Whether anything was rejected.
    pub fn has_rejects(&self) -> bool {
        !self.manifest.rejects.is_empty()
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> IngestError + '_ {
    move |source| IngestError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Checks options that do not depend on the input.
pub fn validate(cfg: &IngestConfig) -> Result<(), IngestError> {
    let usage = |m: String| Err(IngestError::Usage(m));
    if cfg.inputs.is_empty() {
        return usage("no INPUT given".into());
    }
    if cfg.jobs == 0 {
        return usage("--jobs must be at least 1".into());
    }
    for (flag, v) in [
        ("--resize", cfg.frames.resize),
        ("--center-crop", cfg.frames.center_crop),
    ] {
        if let Some((w, h)) = v {
            avdc_datasets::codec::check_size(w, h)
                .map_err(|e| IngestError::Usage(format!("{flag} {w}x{h}: {e}")))?;
        }
    }
    if !(1..=100).contains(&cfg.frames.jpeg_quality) {
        return usage(format!(
            "--jpeg-quality {} is not in 1..=100",
            cfg.frames.jpeg_quality
        ));
    }
    if cfg.shard_bytes < 1024 {
        return usage(format!(
            "--shard-size {} is below 1024 bytes",
            cfg.shard_bytes
        ));
    }
    Ok(())
}

/// Parses `WxH` (e.g. `128x128`).
pub fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("`{s}` is not WxH"))?;
    let p = |v: &str| {
        v.trim()
            .parse::<u32>()
            .map_err(|_| format!("`{v}` in `{s}` is not a pixel count"))
    };
    Ok((p(w)?, p(h)?))
}

type Readers = Vec<(usize, Box<dyn SourceReader>)>;

/// Resolves the readers of every input: `--format`, or every matching specific reader, or the first generic one.
fn resolve_readers(cfg: &IngestConfig) -> Result<Vec<Readers>, IngestError> {
    let mut out = Vec::with_capacity(cfg.inputs.len());
    for input in &cfg.inputs {
        if !input.exists() {
            return Err(IngestError::Usage(format!(
                "{}: input does not exist",
                input.display()
            )));
        }
        let construct = |i: usize| -> Result<Box<dyn SourceReader>, IngestError> {
            let e = &registry::READERS[i];
            (e.construct)(&cfg.reader).map_err(|reason| construct_error(input, e, reason))
        };
        let claims = |e: &registry::ReaderEntry| -> Result<Option<bool>, IngestError> {
            e.claims
                .map(|claims| claims(input))
                .transpose()
                .map_err(|reason| IngestError::BrokenMarker {
                    input: input.clone(),
                    reader: e.name().into(),
                    reason,
                })
        };
        let mut readers: Readers = Vec::new();
        if let Some(f) = cfg.format {
            let i = registry::READERS
                .iter()
                .position(|e| e.format == f)
                .ok_or_else(|| IngestError::Internal(format!("--format {f}: not in READERS")))?;
            claims(&registry::READERS[i])?;
            readers.push((i, construct(i)?));
        } else {
            for generic in [false, true] {
                for (i, e) in registry::READERS
                    .iter()
                    .enumerate()
                    .filter(|(_, e)| e.generic == generic)
                {
                    let claimed = claims(e)?;
                    if claimed == Some(false) {
                        continue;
                    }
                    match (e.construct)(&cfg.reader) {
                        Ok(r) if r.detect(input) => {
                            readers.push((i, r));
                            if generic {
                                break;
                            }
                        }
                        Ok(_) => {}
                        // The input has the reader's layout, but the reader cannot run (e.g. ffmpeg missing):
                        // saying so beats "no reader recognises this input".
                        Err(reason) if claimed == Some(true) => {
                            return Err(construct_error(input, e, reason));
                        }
                        Err(_) => {}
                    }
                }
                if !readers.is_empty() {
                    break;
                }
            }
        }
        if readers.is_empty() {
            let empty = fs::read_dir(input).is_ok_and(|mut d| {
                d.all(|e| e.is_ok_and(|e| e.file_name().as_encoded_bytes().starts_with(b".")))
            });
            if empty {
                return Err(IngestError::Nothing {
                    looked: format!(
                        "looked for any of the formats ({}) in {}",
                        registry::names().join(", "),
                        input.display()
                    ),
                    found: "an empty folder".into(),
                    rejects: vec![],
                    warnings: vec![],
                });
            }
            return Err(IngestError::Undetected(input.clone()));
        }
        out.push(readers);
    }
    Ok(out)
}

/// The error of a reader that cannot be constructed for `input`: [`IngestError::NeedsFfmpeg`] when it is a video
/// reader and ffmpeg cannot be run, else [`IngestError::Reader`].
fn construct_error(input: &Path, e: &registry::ReaderEntry, reason: String) -> IngestError {
    if e.needs_ffmpeg
        && let Err(why) = crate::video::check_programs()
    {
        return IngestError::NeedsFfmpeg {
            input: input.to_path_buf(),
            reader: e.name().into(),
            reason: why.to_string(),
        };
    }
    IngestError::Reader {
        name: e.name().into(),
        reason,
    }
}

/// The configuration as recorded in the manifest (and digested for resume): everything that shapes the output.
fn recorded_config(cfg: &IngestConfig, formats: &[(PathBuf, Vec<String>)]) -> serde_json::Value {
    serde_json::json!({
        "inputs": formats.iter().map(|(p, f)| serde_json::json!({"path": p.display().to_string(), "formats": f})).collect::<Vec<_>>(),
        "frames": cfg.frames,
        "shard_bytes": cfg.shard_bytes,
        "shard_of": cfg.shard_of.map(|(i, n)| format!("{i}/{n}")),
        "fps": cfg.reader.fps,
        "captions": cfg.reader.captions.as_ref().map(|p| p.display().to_string()),
        "max_side": cfg.reader.max_side,
    })
}

fn digest(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// What [`prepare_out`] found in the output folder.
enum OutState {
    /// Empty (or a fresh start).
    Fresh,
    /// An unfinished ingest to continue.
    Resume(ResumeRecord),
    /// `--resume` on a finished dataset: there is nothing to do.
    Complete,
}

/// Prepares the output folder: lock, refuse foreign states, and say what is there.
fn prepare_out(cfg: &IngestConfig) -> Result<(File, OutState, bool), IngestError> {
    let out = &cfg.out;
    let created = !out.exists();
    // A folder holding anything avdc-ingest does not write is not ours: refuse it before creating a lock there.
    if !created {
        let written_by_us = |n: &str| {
            n.ends_with(SHARD_SUFFIX)
                || n.ends_with(".tmp")
                || [
                    LOCK_FILE,
                    PROGRESS_FILE,
                    MANIFEST_FILE,
                    STATS_FILE,
                    CARD_FILE,
                ]
                .contains(&n)
        };
        let entries = fs::read_dir(out).map_err(io_err(out))?;
        if let Some(n) = entries
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .find(|n| !written_by_us(n))
        {
            return Err(IngestError::Output {
                path: out.clone(),
                reason: format!(
                    "holds `{n}`, which avdc-ingest did not write; use an empty or new folder for --out"
                ),
            });
        }
    }
    fs::create_dir_all(out).map_err(io_err(out))?;
    let lock_path = out.join(LOCK_FILE);
    let lock = File::options()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .map_err(io_err(&lock_path))?;
    match lock.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => return Err(IngestError::Locked(out.clone())),
        Err(std::fs::TryLockError::Error(e)) => {
            return Err(IngestError::Io {
                path: lock_path,
                source: e,
            });
        }
    }
    if out.join(MANIFEST_FILE).exists() {
        if cfg.resume {
            return Ok((lock, OutState::Complete, created));
        }
        return Err(IngestError::Output {
            path: out.clone(),
            reason: "already holds a complete dataset (manifest.json); choose another --out or remove it".into(),
        });
    }
    let names: Vec<String> = fs::read_dir(out)
        .map_err(io_err(out))?
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    // The finishing step writes `stats.json` and the card before `manifest.json`, the completion mark: a run
    // killed between them left those two, which the resumed run's finish writes again.
    let ours = |n: &str| {
        n.ends_with(SHARD_SUFFIX)
            || n.ends_with(TMP_SUFFIX)
            || [PROGRESS_FILE, STATS_FILE, CARD_FILE].contains(&n)
            || n.ends_with(".tmp")
    };
    let leftovers: Vec<&String> = names.iter().filter(|n| n.as_str() != LOCK_FILE).collect();
    if !cfg.resume {
        if let Some(n) = leftovers.first() {
            return Err(IngestError::Output {
                path: out.clone(),
                reason: format!(
                    "is not empty (holds `{n}`); pass --resume to continue an unfinished ingest, or use an empty folder"
                ),
            });
        }
        return Ok((lock, OutState::Fresh, created));
    }
    if let Some(n) = leftovers.iter().find(|n| !ours(n)) {
        return Err(IngestError::Output {
            path: out.clone(),
            reason: format!("holds `{n}`, which avdc-ingest did not write"),
        });
    }
    // Temporary files of a killed run are never complete: remove them.
    for n in names.iter().filter(|n| n.ends_with(".tmp")) {
        let p = out.join(n);
        fs::remove_file(&p).map_err(io_err(&p))?;
    }
    let record = ResumeRecord::read(out).map_err(|reason| IngestError::Output {
        path: out.clone(),
        reason,
    })?;
    Ok((
        lock,
        record.map_or(OutState::Fresh, OutState::Resume),
        created,
    ))
}

/// Removes the temporary files of this run after it failed: a half-written shard must not keep the disk full
/// (the run that failed on a full disk would otherwise leave its megabytes behind), and it is never complete.
fn remove_temporaries(out: &Path) {
    let Ok(entries) = fs::read_dir(out) else {
        return;
    };
    for e in entries.flatten() {
        if e.file_name().as_encoded_bytes().ends_with(b".tmp") {
            let _ = fs::remove_file(e.path());
        }
    }
}

/// Units whose path below the input is not valid UTF-8 become rejects naming them: ids and paths in a dataset
/// are UTF-8, and the lossy spelling (U+FFFD for each bad byte) could make two distinct folders one `video_id`.
fn refuse_non_utf8(units: &mut Vec<(&dyn SourceReader, Unit)>, rejects: &mut Vec<Reject>) {
    units.retain(|(_, u)| {
        let rel = u.path.strip_prefix(&u.root).unwrap_or(&u.path);
        if rel.to_str().is_some() {
            return true;
        }
        rejects.push(Reject {
            path: u.key.clone(),
            reason: format!(
                "name is not valid UTF-8 ({:?}); dataset ids are UTF-8 and a lossy spelling could collide with \
                 another folder's, so it is not ingested: rename it",
                rel.as_os_str()
            ),
        });
        false
    });
}

/// Keeps the longest prefix of `record.shards` whose files verify by size and sha256; removes other shard files.
fn verified_prefix(out: &Path, record: &mut ResumeRecord) -> Result<(), IngestError> {
    let mut keep = 0;
    for done in &record.shards {
        let path = out.join(&done.entry.file);
        let ok = is_plain_file_name(&done.entry.file)
            && matches!(file_sha256(&path), Ok((sha, bytes)) if sha == done.entry.sha256 && bytes == done.entry.bytes);
        if !ok {
            break;
        }
        keep += 1;
    }
    record.shards.truncate(keep);
    let kept: Vec<&str> = record
        .shards
        .iter()
        .map(|d| d.entry.file.as_str())
        .collect();
    for e in fs::read_dir(out).map_err(io_err(out))?.flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        if n.ends_with(SHARD_SUFFIX) && !kept.contains(&n.as_str()) {
            fs::remove_file(e.path()).map_err(io_err(&e.path()))?;
        }
    }
    let (r, w) = record
        .shards
        .last()
        .map_or((0, 0), |d| (d.rejects, d.warnings));
    record.rejects.truncate(r);
    record.warnings.truncate(w);
    Ok(())
}

/// Runs an ingest. Rejected inputs do not make it fail: they are in the report's manifest.
pub fn ingest(cfg: &IngestConfig) -> Result<IngestReport, IngestError> {
    validate(cfg)?;
    #[cfg(feature = "fault-injection")]
    let stop_after = stop_after_shards(cfg)?;
    let readers = resolve_readers(cfg)?;
    let formats: Vec<(PathBuf, Vec<String>)> = cfg
        .inputs
        .iter()
        .zip(&readers)
        .map(|(p, rs)| {
            (
                p.clone(),
                rs.iter()
                    .map(|(i, _)| registry::READERS[*i].name().to_string())
                    .collect(),
            )
        })
        .collect();

    // Discovery, in input order then reader order then key order.
    let mut units: Vec<(&dyn SourceReader, Unit)> = Vec::new();
    let mut discovery_rejects = Vec::new();
    for (input, rs) in cfg.inputs.iter().zip(&readers) {
        for (_, r) in rs {
            let (us, rej) = r.discover(input);
            discovery_rejects.extend(rej);
            units.extend(us.into_iter().map(|u| (r.as_ref(), u)));
        }
    }
    refuse_non_utf8(&mut units, &mut discovery_rejects);
    let found_units = units.len();
    let range = part_range(units.len(), cfg.shard_of);
    let units = &units[range];
    if cfg.strict
        && let Some(r) = discovery_rejects.first()
    {
        return Err(IngestError::Strict(r.clone()));
    }

    let config = recorded_config(cfg, &formats);
    let config_digest = digest(config.to_string().as_bytes());
    let keys: Vec<&str> = units.iter().map(|(_, u)| u.key.as_str()).collect();
    let units_digest = digest(keys.join("\n").as_bytes());

    let (lock, state, created_out) = prepare_out(cfg)?;
    if let OutState::Complete = state {
        let manifest = Manifest::read(&cfg.out)?;
        if manifest.config != config {
            return Err(IngestError::Output {
                path: cfg.out.clone(),
                reason: "--resume: this complete dataset was made from other inputs or options"
                    .into(),
            });
        }
        return Ok(IngestReport {
            manifest,
            resumed_shards: 0,
            formats,
            already_complete: true,
        });
    }
    let previous = match state {
        OutState::Resume(p) => Some(p),
        _ => None,
    };
    let run = Run {
        units,
        found_units,
        discovery_rejects,
        formats,
        config,
        config_digest,
        units_digest,
        #[cfg(feature = "fault-injection")]
        stop_after,
    };
    let result = write_dataset(cfg, run, previous);
    if result.is_err() {
        remove_temporaries(&cfg.out);
    }
    if let Err(IngestError::Nothing { .. }) = &result {
        // Nothing was written, so nothing is left to resume: take back the lock, and the folder when this run
        // made it, so the disk is as the run found it (a lock in a folder the user made is no help to anyone).
        drop(lock);
        let _ = fs::remove_file(cfg.out.join(LOCK_FILE));
        if created_out {
            let _ = fs::remove_dir(&cfg.out);
        }
    }
    result
}

/// What discovery produced, handed to [`write_dataset`].
struct Run<'a> {
    units: &'a [(&'a dyn SourceReader, Unit)],
    found_units: usize,
    discovery_rejects: Vec<Reject>,
    formats: Vec<(PathBuf, Vec<String>)>,
    config: serde_json::Value,
    config_digest: String,
    units_digest: String,
    /// Stop after this many new shards (the `fault-injection` test hook).
    #[cfg(feature = "fault-injection")]
    stop_after: Option<usize>,
}

/// The writing half of [`ingest`], in the locked output folder.
fn write_dataset(
    cfg: &IngestConfig,
    run: Run<'_>,
    previous: Option<ResumeRecord>,
) -> Result<IngestReport, IngestError> {
    let Run {
        units,
        found_units,
        discovery_rejects,
        formats,
        config,
        config_digest,
        units_digest,
        #[cfg(feature = "fault-injection")]
        stop_after,
    } = run;
    let mut record = match previous {
        Some(mut p) => {
            if p.config_digest != config_digest || p.units_digest != units_digest {
                return Err(IngestError::Output {
                    path: cfg.out.clone(),
                    reason: "--resume: the unfinished ingest here used other inputs or options; use the same command".into(),
                });
            }
            verified_prefix(&cfg.out, &mut p)?;
            if p.shards.is_empty() {
                p.rejects = discovery_rejects.clone();
                p.warnings.clear();
            }
            p
        }
        None => {
            // Shard files without a resume record cannot be trusted: start over.
            verified_prefix(
                &cfg.out,
                &mut ResumeRecord {
                    config_digest: String::new(),
                    units_digest: String::new(),
                    shards: vec![],
                    rejects: vec![],
                    warnings: vec![],
                },
            )?;
            ResumeRecord {
                config_digest,
                units_digest,
                shards: vec![],
                rejects: discovery_rejects,
                warnings: vec![],
            }
        }
    };
    let resumed_shards = record.shards.len();
    let (start_unit, skip_videos) = record
        .shards
        .last()
        .map_or((0, 0), |d| (d.next_unit, d.next_video));

    // Metadata of what is already written (for stats and duplicate ids).
    let mut metas: Vec<VideoMeta> = Vec::new();
    for d in &record.shards {
        metas.extend(ShardReader::open(&cfg.out.join(&d.entry.file))?.all_meta()?);
    }
    let mut seen: HashMap<String, usize> = metas
        .iter()
        .enumerate()
        .map(|(i, m)| (m.video_id.clone(), i))
        .collect();

    let last = record.shards.last().map(|d| &d.entry);
    let mut writer = ShardWriter::new(
        &cfg.out,
        ShardWriterOptions {
            target_bytes: cfg.shard_bytes,
            prefix: "shard".into(),
            first_shard: record.shards.len(),
            first_global_index: last.map_or(0, |e| e.first_global_index + e.rows),
        },
    );

    let total = units.len();
    let work = Work {
        units,
        frames: &cfg.frames,
        next: AtomicUsize::new(start_unit),
        window: 4 * cfg.jobs,
        reorder: Reorder {
            slots: Mutex::new(BTreeMap::new()),
            taken: Mutex::new(start_unit),
            room: Condvar::new(),
            abort: AtomicBool::new(false),
            failed: Mutex::new(None),
        },
        pool: rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.jobs)
            .thread_name(|i| format!("avdc-ingest-pool-{i}"))
            .build()
            .map_err(|e| IngestError::Usage(format!("--jobs {}: {e}", cfg.jobs)))?,
        started: std::sync::Barrier::new(cfg.jobs),
    };
    let mut reporter = state::Reporter::new(total as u64, cfg.quiet);
    let frames_total = metas.iter().map(|m| m.num_frames as u64).sum();
    let mut sink = write::Sink {
        cfg,
        start_unit,
        skip_videos,
        writer: &mut writer,
        resume: &mut record,
        metas: &mut metas,
        seen: &mut seen,
        reporter: &mut reporter,
        #[cfg(feature = "fault-injection")]
        new_shards: 0,
        #[cfg(feature = "fault-injection")]
        stop_after,
        frames_total,
    };

    let result: Result<(), IngestError> = if cfg.jobs == 1 {
        // One job: no worker threads, this thread runs and writes each unit itself (module docs).
        work.run_inline(start_unit, &mut sink)
    } else {
        let sink = Mutex::new(sink);
        work.pool.broadcast(|_| work.worker(&sink));
        let failed = work::lock(&work.reorder.failed).take();
        let written = *work::lock(&work.reorder.taken);
        match failed {
            Some(e) => Err(e),
            None if written < total => Err(IngestError::Internal(format!(
                "the workers stopped after {written} of {total} units"
            ))),
            None => Ok(()),
        }
    };
    reporter.finish();
    result?;

    // No resume record for the last shard: the manifest, written next, is the record of a finished run. If
    // the run dies in between, `--resume` finds the last shard unrecorded, deletes it and writes it again.
    if let Some(entry) = writer.finish()? {
        record.shards.push(ShardDone {
            entry,
            next_unit: total,
            next_video: 0,
            rejects: record.rejects.len(),
            warnings: record.warnings.len(),
        });
    }
    if metas.is_empty() {
        // Nothing to write a dataset of: no manifest, no shard, no resume record, so the folder can be reused.
        for d in &record.shards {
            let p = cfg.out.join(&d.entry.file);
            fs::remove_file(&p).map_err(io_err(&p))?;
        }
        let progress_path = cfg.out.join(PROGRESS_FILE);
        if progress_path.exists() {
            fs::remove_file(&progress_path).map_err(io_err(&progress_path))?;
        }
        return Err(nothing(cfg, &formats, found_units, units.len(), &record));
    }
    let shards: Vec<ShardEntry> = record.shards.iter().map(|d| d.entry.clone()).collect();
    let manifest = Manifest {
        part: cfg.shard_of.map(|(index, count)| PartInfo { index, count }),
        rejects: record.rejects.clone(),
        warnings: record.warnings.clone(),
        ..Manifest::new("avdc-ingest", TOOL_VERSION, config, shards)
    };
    let stats = stats_of(&metas, &manifest);
    stats.write(&cfg.out)?;
    stats.write_card(&manifest, &cfg.out)?;
    manifest.write(&cfg.out)?;
    let progress_path = cfg.out.join(PROGRESS_FILE);
    if progress_path.exists() {
        fs::remove_file(&progress_path).map_err(io_err(&progress_path))?;
    }
    Ok(IngestReport {
        manifest,
        resumed_shards,
        formats,
        already_complete: false,
    })
}

/// The error of a run that wrote no video: what was looked for (readers and inputs) and what was found.
fn nothing(
    cfg: &IngestConfig,
    formats: &[(PathBuf, Vec<String>)],
    found_units: usize,
    part_units: usize,
    record: &ResumeRecord,
) -> IngestError {
    let looked: Vec<String> = formats
        .iter()
        .map(|(input, names)| {
            let what: Vec<String> = names
                .iter()
                .map(|n| match registry::find(n) {
                    Some(e) => format!("{} (`{n}`)", e.looks_for),
                    None => format!("`{n}`"),
                })
                .collect();
            format!("looked for {} in {}", what.join(" and "), input.display())
        })
        .collect();
    let mut found = format!(
        "{found_units} units to load{}",
        match cfg.shard_of {
            Some((i, n)) => format!(" ({part_units} in part {i}/{n})"),
            None => String::new(),
        }
    );
    let rejects = record.rejects.len();
    if rejects > 0 {
        found.push_str(&format!(
            ", and {rejects} rejected inputs (listed above); every input was rejected"
        ));
    } else if found_units == 0 {
        found.push_str(
            ": the input holds nothing in this layout (pass --format for another, or check the path)",
        );
    }
    IngestError::Nothing {
        looked: looked.join("; "),
        found,
        rejects: record.rejects.clone(),
        warnings: record.warnings.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every option that shapes the output is in the recorded config, so `--resume` with another value is
    /// refused (its digest differs) and the manifest says how the dataset was made.
    #[test]
    fn the_recorded_config_holds_every_output_shaping_option() {
        let base = IngestConfig::new(vec!["in".into()], "out".into());
        let formats = vec![(PathBuf::from("in"), vec!["videos".to_string()])];
        let rec = |c: &IngestConfig| recorded_config(c, &formats);
        let variants: Vec<IngestConfig> = vec![
            IngestConfig {
                reader: ReaderOptions {
                    max_side: Some(256),
                    ..ReaderOptions::default()
                },
                ..base.clone()
            },
            IngestConfig {
                reader: ReaderOptions {
                    fps: Some(5.0),
                    ..ReaderOptions::default()
                },
                ..base.clone()
            },
            IngestConfig {
                frames: FrameOptions {
                    resize: Some((64, 48)),
                    ..FrameOptions::default()
                },
                ..base.clone()
            },
            IngestConfig {
                shard_bytes: 1 << 20,
                ..base.clone()
            },
            IngestConfig {
                shard_of: Some((0, 2)),
                ..base.clone()
            },
        ];
        for v in &variants {
            assert_ne!(rec(v), rec(&base), "{v:?}");
        }
        assert_eq!(rec(&variants[0])["max_side"], 256);
    }
}
