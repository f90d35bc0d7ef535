//! `manifest.json`, `stats.json` and the `README.md` dataset card, plus the atomic-write helper they share.
//!
//! Why a manifest written last: a dataset folder is complete exactly when `manifest.json` exists. Shards are
//! written under `*.arrow.tmp` and renamed, the manifest is renamed into place after every shard is durable, so a
//! run killed at any moment leaves a folder that [`crate::shard::Dataset::open`] refuses as unfinished instead of
//! reading half of it. Every shard is listed with its row count, byte size and sha256, so `avdc-data verify` and
//! `avdc-ingest --resume` can check a shard without trusting its name.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::schema::Codec;

/// File name of the manifest inside a dataset folder.
pub const MANIFEST_FILE: &str = "manifest.json";
/// File name of the statistics inside a dataset folder.
pub const STATS_FILE: &str = "stats.json";
/// File name of the dataset card inside a dataset folder.
pub const CARD_FILE: &str = "README.md";
/// Value of [`Manifest::format`].
pub const MANIFEST_FORMAT: &str = "avdc-dataset";

/// Errors reading or writing the manifest and its companions.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The manifest is not valid JSON of the expected shape.
    #[error("{path}: not an avdc manifest: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// A video (or a whole input unit) that could not be ingested.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Reject {
    /// The file, folder or `file#episode/view` that failed.
    pub path: String,
    /// Why, in words that name the key, record or frame at fault.
    pub reason: String,
}

/// A note that did not stop a video (e.g. a missing `lang.txt` that fell back to the folder name).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Warning {
    /// The file or folder concerned.
    pub path: String,
    /// What happened.
    pub message: String,
}

/// One shard as listed in the manifest.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardEntry {
    /// File name inside the dataset folder (no directory part).
    pub file: String,
    /// Number of rows (videos).
    pub rows: u64,
    /// File size in bytes.
    pub bytes: u64,
    /// Lower-case hex sha256 of the whole file.
    pub sha256: String,
    /// Global index of the shard's first row.
    pub first_global_index: u64,
    /// Number of frames in the shard.
    pub frames: u64,
    /// Codec of every frame in the shard.
    pub codec: Codec,
}

/// Which part of a job array produced a dataset (`--shard-of i/n`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct PartInfo {
    /// Zero-based part index.
    pub index: u32,
    /// Number of parts.
    pub count: u32,
}

/// The contents of `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always [`MANIFEST_FORMAT`].
    pub format: String,
    /// [`crate::schema::SCHEMA_VERSION`] of the shards.
    pub schema_version: u32,
    /// [`crate::schema::schema_fingerprint`] of the shards.
    pub schema_fingerprint: String,
    /// Name of the tool that wrote the dataset (`avdc-ingest`, `avdc-data merge`).
    pub tool: String,
    /// Version of that tool.
    pub tool_version: String,
    /// The resolved ingest configuration (inputs, formats, options), as the tool chose to record it.
    pub config: serde_json::Value,
    /// Set when the dataset is one part of a job array.
    pub part: Option<PartInfo>,
    /// Total rows.
    pub videos: u64,
    /// Total frames.
    pub frames: u64,
    /// The shards in global order.
    pub shards: Vec<ShardEntry>,
    /// Rejected inputs.
    pub rejects: Vec<Reject>,
    /// Warnings.
    pub warnings: Vec<Warning>,
}

impl Manifest {
    /// The manifest of a dataset made of `shards` by `tool`: the current format and schema, the video and
    /// frame counts summed from the shards, no part, rejects or warnings (tools that have those set the
    /// fields on the returned value).
    pub fn new(
        tool: &str,
        tool_version: &str,
        config: serde_json::Value,
        shards: Vec<ShardEntry>,
    ) -> Manifest {
        Manifest {
            format: MANIFEST_FORMAT.into(),
            schema_version: crate::schema::SCHEMA_VERSION,
            schema_fingerprint: crate::schema::expected_fingerprint(),
            tool: tool.into(),
            tool_version: tool_version.into(),
            config,
            part: None,
            videos: shards.iter().map(|s| s.rows).sum(),
            frames: shards.iter().map(|s| s.frames).sum(),
            shards,
            rejects: Vec::new(),
            warnings: Vec::new(),
        }
    }

    /// Reads `dir/manifest.json`.
    pub fn read(dir: &Path) -> Result<Manifest, ManifestError> {
        let path = dir.join(MANIFEST_FILE);
        let text = fs::read_to_string(&path).map_err(|source| ManifestError::Io {
            path: path.clone(),
            source,
        })?;
        let m: Manifest = serde_json::from_str(&text).map_err(|e| ManifestError::Invalid {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        if m.format != MANIFEST_FORMAT {
            return Err(ManifestError::Invalid {
                path,
                reason: format!("format is `{}`", m.format),
            });
        }
        let mut next = 0u64;
        for s in &m.shards {
            if !is_plain_file_name(&s.file) {
                return Err(ManifestError::Invalid {
                    path,
                    reason: format!("shard name `{}` is not a plain file name", s.file),
                });
            }
            if s.first_global_index != next {
                return Err(ManifestError::Invalid {
                    path,
                    reason: format!(
                        "shard `{}` starts at {} but the rows before it end at {next}",
                        s.file, s.first_global_index
                    ),
                });
            }
            next += s.rows;
        }
        if next != m.videos {
            return Err(ManifestError::Invalid {
                path,
                reason: format!("shards hold {next} rows, manifest says {}", m.videos),
            });
        }
        Ok(m)
    }

    /// Writes `dir/manifest.json` atomically.
    pub fn write(&self, dir: &Path) -> Result<(), ManifestError> {
        let mut text = serde_json::to_string_pretty(self).map_err(|e| ManifestError::Invalid {
            path: dir.join(MANIFEST_FILE),
            reason: e.to_string(),
        })?;
        text.push('\n');
        write_atomic(&dir.join(MANIFEST_FILE), text.as_bytes())
    }
}

/// Whether `name` is a single path component without separators, `..` or a leading dot.
pub fn is_plain_file_name(name: &str) -> bool {
    !name.is_empty()
        && !name.starts_with('.')
        && !name.contains(['/', '\\', '\0'])
        && Path::new(name).components().count() == 1
}

/// Writes `path` atomically: `path.tmp` in the same folder, fsync, rename, fsync the folder.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ManifestError> {
    let io = |source| ManifestError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    {
        let mut f = File::create(&tmp).map_err(io)?;
        f.write_all(bytes).map_err(io)?;
        f.sync_all().map_err(io)?;
    }
    fs::rename(&tmp, path).map_err(io)?;
    sync_dir(path.parent().unwrap_or(Path::new("."))).map_err(io)
}

/// fsyncs a directory so that a rename inside it is durable.
pub fn sync_dir(dir: &Path) -> std::io::Result<()> {
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    File::open(dir)?.sync_all()
}

/// Counts of a dataset, as written to `stats.json` and printed by `avdc-data stats`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Rows.
    pub videos: u64,
    /// Distinct `episode_id`s.
    pub episodes: u64,
    /// Frames over all videos.
    pub frames: u64,
    /// Videos per task text.
    pub tasks: BTreeMap<String, u64>,
    /// Videos per reader.
    pub sources: BTreeMap<String, u64>,
    /// Videos per camera.
    pub cameras: BTreeMap<String, u64>,
    /// Videos per `WxH` resolution.
    pub resolutions: BTreeMap<String, u64>,
    /// Frames per codec name.
    pub codecs: BTreeMap<String, u64>,
    /// Shortest video, in frames.
    pub min_frames: u64,
    /// Longest video, in frames.
    pub max_frames: u64,
    /// Videos that carry actions.
    pub with_actions: u64,
    /// Videos that carry states.
    pub with_states: u64,
    /// Rejected inputs in the manifest.
    pub rejects: u64,
    /// Bytes of all shards.
    pub bytes: u64,
}

impl Stats {
    /// Writes `dir/stats.json` atomically.
    pub fn write(&self, dir: &Path) -> Result<(), ManifestError> {
        let path = dir.join(STATS_FILE);
        let mut text = serde_json::to_string_pretty(self).map_err(|e| ManifestError::Invalid {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        text.push('\n');
        write_atomic(&path, text.as_bytes())
    }

    /// The `README.md` dataset card.
    pub fn card(&self, manifest: &Manifest) -> String {
        let mut s = String::new();
        s.push_str("# avdc dataset\n\n");
        s.push_str(&format!(
            "Written by {} {} (shard schema v{}, fingerprint `{}`).\n\n",
            manifest.tool,
            manifest.tool_version,
            manifest.schema_version,
            manifest.schema_fingerprint
        ));
        s.push_str(&format!(
            "- videos: {}\n- episodes: {}\n- frames: {} (per video {}..{})\n- shards: {} ({} bytes)\n- rejected inputs: {}\n- videos with actions: {}, with states: {}\n",
            self.videos,
            self.episodes,
            self.frames,
            self.min_frames,
            self.max_frames,
            manifest.shards.len(),
            self.bytes,
            self.rejects,
            self.with_actions,
            self.with_states
        ));
        let table = |title: &str, map: &BTreeMap<String, u64>, unit: &str| {
            let mut t = format!("\n## {title}\n\n| {title} | {unit} |\n|---|---:|\n");
            for (k, v) in map {
                t.push_str(&format!("| {} | {v} |\n", k.replace('|', "\\|")));
            }
            t
        };
        s.push_str(&table("tasks", &self.tasks, "videos"));
        s.push_str(&table("sources", &self.sources, "videos"));
        s.push_str(&table("cameras", &self.cameras, "videos"));
        s.push_str(&table("resolutions", &self.resolutions, "videos"));
        s.push_str(&table("codecs", &self.codecs, "frames"));
        if !manifest.rejects.is_empty() {
            s.push_str("\n## rejected inputs\n\n");
            for r in &manifest.rejects {
                s.push_str(&format!("- `{}`: {}\n", r.path, r.reason));
            }
        }
        s
    }

    /// Writes `dir/README.md` atomically.
    pub fn write_card(&self, manifest: &Manifest, dir: &Path) -> Result<(), ManifestError> {
        write_atomic(&dir.join(CARD_FILE), self.card(manifest).as_bytes())
    }
}
