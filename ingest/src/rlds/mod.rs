//! The `rlds` reader: TFDS/RLDS tfrecord shards (rail `bridge_dataset`, OXE layouts) into videos.
//!
//! Why each piece is ours: the tfrecord framing ([`tfrecord`]) and `tf.train.Example` ([`example`]) are small
//! enough to own, which lets every CRC be checked, every failure name the file, record and byte offset, and a
//! hostile length header be refused without allocating; the schema comes from `features.json` ([`features`],
//! [`layout`]) because every RLDS dataset has its own keys. [`writer`] writes datasets byte-exact to the same
//! spec, so tests (and users) can build shards without TensorFlow.
//!
//! Mapping (`docs/formats.md#rlds`):
//! - discovery: every `*.tfrecord*` file whose folder holds a `features.json` or `dataset_info.json`, at any
//!   depth below the root, sorted by relative path; one [`Unit`] per file. Symlinked folders are not followed
//!   (a link cycle cannot hang discovery); a tfrecord file without metadata beside it is a reject.
//! - each folder's `dataset_info.json` is checked against the files (once per folder, by its first shard): a
//!   listed split with none of its files here, or a listed shard that is absent, is a warning (what is here is
//!   ingested); a file that is no listed shard is a warning (its count cannot be checked); a listed shard that
//!   ends cleanly with another record count than `shardLengths` says is a reject naming the shard (its records
//!   that were read are kept: whole records lost at a record boundary show in no CRC); a 0-byte tfrecord file
//!   is a reject naming it;
//! - each record (one Example) is one episode; each per-step image feature is one video, unless it is padding:
//!   `episode_metadata/has_<view> = false`, or every frame decodes to black (all channels at most
//!   [`PADDING_MAX_LEVEL`]; the first non-black pixel stops the check, so a real view costs one decode). Flags
//!   that mark *every* view of an episode as padding are ignored (one warning per shard) and only the black check
//!   applies: the rail `bridge_dataset` 1.0.0 builder writes `has_image_0..3 = false` for every episode whatever
//!   its cameras (see `episode::flags_say_no_view`), so trusting them drops every real view. An episode left
//!   without any video is a warning;
//! - `episode_id` = `<tfrecord path>#<record>` (unique; Bridge's own `episode_metadata/episode_id` restarts at
//!   0 in every source file, so it repeats within one shard and is kept in `extra.rlds_episode_id`);
//!   `video_id` = `source_path` = `<tfrecord path>#<record>/<camera>`;
//! - text: the instruction at step 0 ([`avdc_datasets::TextSource::Instruction`]); when empty, the task folder of
//!   `episode_metadata/file_path` with `_` → ` ` ([`avdc_datasets::TextSource::FolderName`], with a
//!   warning);
//! - states/actions: reshaped to `[T][dim]` with the per-step sizes from features.json;
//! - fps: 5 Hz for Bridge (dataset named `bridge_dataset`, `bridge` or `bridge_orig`; Bridge control runs at
//!   5 Hz, `docs/formats.md#bridge-raw`); unknown (`None`) otherwise, since TFDS metadata carries no frame rate;
//! - frames: passed through as [`avdc_datasets::Frame::Encoded`] (the stored JPEG/PNG bytes, never re-encoded).

pub mod example;
pub mod features;
pub mod layout;
pub mod tfrecord;
pub mod writer;

mod episode;

use std::path::{Path, PathBuf};

use crate::source::{Loaded, Reject, SourceReader, Unit, Warning};
use example::ProtoError;
use features::{DatasetInfo, FeaturesSpec, SpecError};
use layout::EpisodeLayout;
use tfrecord::{TfRecordError, TfRecordReader};

/// Reader name, stored in the `source` column.
pub const READER_NAME: &str = "rlds";
/// Frame rate of BridgeData (5 Hz control).
pub const BRIDGE_FPS: f32 = 5.0;
/// Dataset names that are BridgeData and get [`BRIDGE_FPS`].
pub const BRIDGE_DATASET_NAMES: &[&str] = &["bridge_dataset", "bridge", "bridge_orig"];
/// Largest channel value of a "black" padding pixel. The builder's zero images decode to exact zeros; the
/// margin absorbs IDCT rounding of other encoders while staying far below any real camera frame.
pub const PADDING_MAX_LEVEL: u8 = 2;

/// Errors of the RLDS reader that concern a whole shard or one episode.
#[derive(Debug, thiserror::Error)]
pub enum RldsError {
    /// The tfrecord's folder has no features.json.
    #[error(
        "{dir}: features.json missing: the RLDS reader needs it to know which keys are images, text and tensors"
    )]
    MissingFeatures {
        /// The folder of the tfrecord file.
        dir: PathBuf,
    },
    /// The tfrecord file is empty (0 bytes hold no record: most likely a failed copy or download), which would
    /// otherwise read as a shard without episodes.
    #[error("{path}: empty tfrecord file (0 bytes, no records){}", listed.as_deref().unwrap_or(""))]
    EmptyFile {
        /// The tfrecord file.
        path: PathBuf,
        /// What dataset_info.json says it holds, in words, when it lists it.
        listed: Option<String>,
    },
    /// features.json or dataset_info.json is unreadable or malformed.
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// The tfrecord framing is corrupt.
    #[error(transparent)]
    Record(#[from] TfRecordError),
    /// features.json describes no image view.
    #[error("{path}: no per-step Image feature (no view to make a video of)")]
    NoViews {
        /// The features.json.
        path: PathBuf,
    },
    /// A record's payload is not a valid `tf.train.Example`.
    #[error("{path}: record {record}: malformed tf.train.Example: {source}")]
    Example {
        /// The tfrecord file.
        path: PathBuf,
        /// Record index.
        record: u64,
        /// The protobuf error.
        source: ProtoError,
    },
    /// A feature of an episode does not match features.json (missing, wrong list kind or length).
    #[error("{path}: record {record}: feature {key}: {reason}")]
    Feature {
        /// The tfrecord file.
        path: PathBuf,
        /// Record index.
        record: u64,
        /// Flattened feature key.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// An episode cannot be turned into videos for another reason.
    #[error("{path}: record {record}: {reason}")]
    Episode {
        /// The tfrecord file.
        path: PathBuf,
        /// Record index.
        record: u64,
        /// What is wrong.
        reason: String,
    },
}

/// The `rlds` [`SourceReader`].
#[derive(Debug, Clone)]
pub struct RldsReader {
    max_record_bytes: u64,
}

impl Default for RldsReader {
    fn default() -> Self {
        RldsReader {
            max_record_bytes: tfrecord::DEFAULT_MAX_RECORD_BYTES,
        }
    }
}

impl RldsReader {
    /// A reader with the default record cap ([`tfrecord::DEFAULT_MAX_RECORD_BYTES`]).
    pub fn new() -> Self {
        Self::default()
    }

    /// Sets the largest accepted record payload, in bytes.
    pub fn with_max_record_bytes(mut self, max: u64) -> Self {
        self.max_record_bytes = max;
        self
    }
}

/// Whether a file name is a tfrecord shard (`*.tfrecord*`, not hidden: the writer's temporaries are hidden).
pub fn is_tfrecord_name(name: &str) -> bool {
    name.contains(".tfrecord") && !name.starts_with('.')
}

fn has_metadata(dir: &Path) -> bool {
    dir.join("features.json").is_file() || dir.join("dataset_info.json").is_file()
}

/// Sorted entries of a folder: (subfolders not reached through a symlink, tfrecord files).
fn list_dir(dir: &Path) -> std::io::Result<(Vec<PathBuf>, Vec<PathBuf>)> {
    let mut dirs = Vec::new();
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let ty = entry.file_type()?;
        let path = entry.path();
        if ty.is_dir() {
            dirs.push(path);
        } else if entry.file_name().to_str().is_some_and(is_tfrecord_name) && path.is_file() {
            files.push(path);
        }
    }
    dirs.sort();
    files.sort();
    Ok((dirs, files))
}

fn relative(path: &Path, root: &Path) -> String {
    let rel = path.strip_prefix(root).unwrap_or(path);
    let parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    parts.join("/")
}

impl SourceReader for RldsReader {
    fn name(&self) -> &'static str {
        READER_NAME
    }

    fn detect(&self, root: &Path) -> bool {
        if root.is_file() {
            let named = root
                .file_name()
                .and_then(|n| n.to_str())
                .is_some_and(is_tfrecord_name);
            return named && root.parent().is_some_and(has_metadata);
        }
        let mut stack = vec![root.to_path_buf()];
        while let Some(dir) = stack.pop() {
            let Ok((dirs, files)) = list_dir(&dir) else {
                continue;
            };
            if !files.is_empty() && has_metadata(&dir) {
                return true;
            }
            stack.extend(dirs.into_iter().rev());
        }
        false
    }

    fn discover(&self, root: &Path) -> (Vec<Unit>, Vec<Reject>) {
        let mut units = Vec::new();
        let mut rejects = Vec::new();
        if root.is_file() {
            let base = root.parent().unwrap_or(Path::new("")).to_path_buf();
            units.push(Unit {
                key: relative(root, &base),
                path: root.to_path_buf(),
                root: base,
            });
            return (units, rejects);
        }
        let mut stack = vec![root.to_path_buf()];
        while let Some(dir) = stack.pop() {
            match list_dir(&dir) {
                Err(e) => rejects.push(Reject {
                    path: dir.display().to_string(),
                    reason: format!("cannot list folder: {e}"),
                }),
                Ok((dirs, files)) => {
                    let meta = has_metadata(&dir);
                    for file in files {
                        if meta {
                            units.push(Unit {
                                key: relative(&file, root),
                                path: file,
                                root: root.to_path_buf(),
                            });
                        } else {
                            rejects.push(Reject {
                                path: relative(&file, root),
                                reason: format!(
                                    "tfrecord file without features.json or dataset_info.json in {}",
                                    dir.display()
                                ),
                            });
                        }
                    }
                    stack.extend(dirs.into_iter().rev());
                }
            }
        }
        units.sort();
        (units, rejects)
    }

    fn load(&self, unit: &Unit) -> Loaded {
        let mut out = Loaded::default();
        if let Err(e) = self.load_into(unit, &mut out) {
            out.rejects.push(Reject {
                path: unit.key.clone(),
                reason: e.to_string(),
            });
        }
        out
    }
}

/// What every episode of one shard shares.
pub(crate) struct ShardContext {
    /// The tfrecord file.
    pub path: PathBuf,
    /// Its path relative to the input root (ids and `source_path` use it).
    pub rel: String,
    /// Keys chosen from features.json.
    pub layout: EpisodeLayout,
    /// Dataset name, when known.
    pub dataset: Option<String>,
    /// Frame rate, when known.
    pub fps: Option<f32>,
}

impl RldsReader {
    fn load_into(&self, unit: &Unit, out: &mut Loaded) -> Result<(), RldsError> {
        let dir = unit.path.parent().unwrap_or(Path::new(".")).to_path_buf();
        let features_path = dir.join("features.json");
        if !features_path.is_file() {
            return Err(RldsError::MissingFeatures { dir });
        }
        let spec = FeaturesSpec::read(&features_path)?;
        let info_path = dir.join("dataset_info.json");
        let info = if info_path.is_file() {
            match DatasetInfo::read(&info_path) {
                Ok(info) => Some(info),
                Err(e) => {
                    out.warnings.push(Warning {
                        path: unit.key.clone(),
                        message: format!("ignoring {e}"),
                    });
                    None
                }
            }
        } else {
            None
        };
        let layout = EpisodeLayout::from_spec(&spec);
        if layout.views.is_empty() {
            return Err(RldsError::NoViews {
                path: features_path,
            });
        }
        for note in &layout.notes {
            out.warnings.push(Warning {
                path: features_path.display().to_string(),
                message: note.clone(),
            });
        }
        let file_name = unit
            .path
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("")
            .to_owned();
        let dataset = info.as_ref().and_then(|i| i.name.clone()).or_else(|| {
            file_name
                .split_once(".tfrecord")
                .and_then(|(p, _)| p.rsplit_once('-'))
                .map(|(d, _)| d.to_owned())
        });
        let fps = dataset
            .as_deref()
            .filter(|d| BRIDGE_DATASET_NAMES.contains(d))
            .map(|_| BRIDGE_FPS);
        let ctx = ShardContext {
            path: unit.path.clone(),
            rel: unit.key.clone(),
            layout,
            dataset,
            fps,
        };

        if let Some(info) = &info {
            folder_notes(unit, &dir, info, out);
        }
        let listed = info.as_ref().and_then(|i| i.shard_of(&file_name));
        if let (Some(info), None) = (&info, &listed) {
            out.warnings.push(Warning {
                path: ctx.rel.clone(),
                message: format!(
                    "{file_name} is not a shard that dataset_info.json lists ({}): its record count is not checked",
                    describe_splits(info)
                ),
            });
        }
        let size = std::fs::metadata(&unit.path)
            .map_err(|source| TfRecordError::Io {
                path: unit.path.clone(),
                record: 0,
                offset: 0,
                source,
            })?
            .len();
        if size == 0 {
            return Err(RldsError::EmptyFile {
                path: unit.path.clone(),
                listed: listed.map(|(split, shard, n)| {
                    format!(
                        " (dataset_info.json lists {n} episodes for shard {shard} of split {})",
                        split.name
                    )
                }),
            });
        }

        let mut reader = TfRecordReader::open(&unit.path, self.max_record_bytes)?;
        let mut records = 0u64;
        let mut clean_end = true;
        let mut flags_ignored = 0u64;
        while let Some(next) = reader.next() {
            match next {
                Ok(data) => {
                    let record = reader.next_index() - 1;
                    records += 1;
                    let notes = episode::load_episode(&ctx, record, data, out);
                    flags_ignored += u64::from(notes.flags_ignored);
                }
                Err(e) => {
                    clean_end &= e.is_recoverable();
                    if e.is_recoverable() {
                        records += 1;
                    }
                    out.rejects.push(Reject {
                        path: format!("{}#{}", ctx.rel, e.record()),
                        reason: e.to_string(),
                    });
                }
            }
        }
        if flags_ignored > 0 {
            let flags: Vec<&str> = ctx
                .layout
                .views
                .iter()
                .filter_map(|v| v.has_flag.as_deref())
                .collect();
            out.warnings.push(Warning {
                path: ctx.rel.clone(),
                message: format!(
                    "{flags_ignored} of {records} episodes flag every view as padding ({} all false, as the rail \
                     bridge_dataset 1.0.0 builder writes for every episode): those flags are ignored and only \
                     all-black views are taken as padding",
                    flags.join(", ")
                ),
            });
        }
        // A shard that ends cleanly with another record count than dataset_info.json lists has lost (or gained)
        // whole records, which no CRC can show: the shard is a reject (its records that were read are kept).
        if let Some((split, shard, expected)) = listed
            && clean_end
            && records != expected
        {
            out.rejects.push(Reject {
                path: ctx.rel.clone(),
                reason: format!(
                    "{}: {records} records, but dataset_info.json lists {expected} for shard {shard} of split {} \
                     (records that were read are kept)",
                    unit.path.display(),
                    split.name
                ),
            });
        }
        Ok(())
    }
}

/// `train: 4 shards, val: 1 shard`.
fn describe_splits(info: &DatasetInfo) -> String {
    let parts: Vec<String> = info
        .splits
        .iter()
        .map(|s| {
            let n = s.shard_lengths.len();
            format!("{}: {n} shard{}", s.name, if n == 1 { "" } else { "s" })
        })
        .collect();
    if parts.is_empty() {
        "no splits".to_owned()
    } else {
        parts.join(", ")
    }
}

/// Folder-level checks against dataset_info.json, made once per folder (by the load of its first tfrecord
/// file, so each note is made once and in a stable place): a listed split none of whose files is here, or a
/// listed shard that is absent, is a warning (real TFDS folders often ship only some splits; what is here is
/// ingested).
fn folder_notes(unit: &Unit, dir: &Path, info: &DatasetInfo, out: &mut Loaded) {
    let Ok((_, files)) = list_dir(dir) else {
        return;
    };
    if files.first().and_then(|f| f.file_name()) != unit.path.file_name() {
        return;
    }
    let rel_dir = unit
        .key
        .rsplit_once('/')
        .map(|(d, _)| format!("{d}/"))
        .unwrap_or_default();
    let path = format!("{rel_dir}dataset_info.json");
    for split in &info.splits {
        let shards = info.shard_names(split);
        let absent: Vec<(usize, &String)> = shards
            .iter()
            .enumerate()
            .filter(|(_, name)| !dir.join(name).is_file())
            .collect();
        if absent.is_empty() {
            continue;
        }
        if absent.len() == shards.len() {
            let episodes: u64 = split.shard_lengths.iter().sum();
            out.warnings.push(Warning {
                path: path.clone(),
                message: format!(
                    "split {} is listed ({} shard{}, {episodes} episodes) but none of its files is here \
                     (e.g. {})",
                    split.name,
                    shards.len(),
                    if shards.len() == 1 { "" } else { "s" },
                    shards[0]
                ),
            });
            continue;
        }
        for (i, name) in absent {
            out.warnings.push(Warning {
                path: path.clone(),
                message: format!(
                    "split {}: shard {i} ({name}, {} episodes) is listed but absent",
                    split.name, split.shard_lengths[i]
                ),
            });
        }
    }
}

/// The task folder named by a Bridge `file_path`, with `_` → ` ` (AVDC's rule), skipping the structural
/// components (`train`/`val`/`test`, `out.npy`, `raw/traj_group*/traj*`, dated folders, numeric variations):
/// `.../toysink2_bww/put_cup_in_sink/val/out.npy` → `put cup in sink`.
pub fn task_from_file_path(file_path: &str) -> Option<String> {
    let mut parts: Vec<&str> = file_path
        .split(['/', '\\'])
        .filter(|p| !p.is_empty())
        .collect();
    if parts.last().is_some_and(|p| p.contains('.')) {
        parts.pop();
    }
    let structural = |p: &str| {
        let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
        matches!(p, "train" | "val" | "test" | "raw")
            || p.strip_prefix("traj_group").is_some_and(digits)
            || p.strip_prefix("traj").is_some_and(digits)
            || digits(p)
            || is_dated_folder(p)
    };
    parts
        .into_iter()
        .rev()
        .find(|p| !structural(p))
        .map(|p| p.replace('_', " "))
}

/// `YYYY-MM-DD_HH-MM-SS`.
fn is_dated_folder(p: &str) -> bool {
    let b = p.as_bytes();
    b.len() == 19
        && b.iter().enumerate().all(|(i, &c)| match i {
            4 | 7 | 13 | 16 => c == b'-',
            10 => c == b'_',
            _ => c.is_ascii_digit(),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn task_folder_from_bridge_paths() {
        // A real file_path of the octo debug shard (bridge-sample/episodes.csv, rlds_file_path).
        let p = "/nfs/kun2/users/homer/datasets/bridge_data_all/numpy_256/bridge_data_v1/berkeley/toysink2_bww/put_cup_from_counter_or_drying_rack_into_sink/val/out.npy";
        assert_eq!(
            task_from_file_path(p).as_deref(),
            Some("put cup from counter or drying rack into sink")
        );
        let raw = "raw/bridge_data_v2/datacol2_toykitchen7/drawer_pnp/01/2022-03-12_14-48-28/raw/traj_group0/traj12";
        assert_eq!(task_from_file_path(raw).as_deref(), Some("drawer pnp"));
        assert_eq!(
            task_from_file_path("turn_lever_vertical_to-front/train/out.npy").as_deref(),
            Some("turn lever vertical to-front")
        );
        assert_eq!(task_from_file_path("/train/out.npy"), None);
        assert_eq!(task_from_file_path(""), None);
    }

    #[test]
    fn tfrecord_names() {
        assert!(is_tfrecord_name(
            "bridge_dataset-train.tfrecord-00000-of-00001"
        ));
        assert!(is_tfrecord_name("out.tfrecord"));
        assert!(!is_tfrecord_name(
            ".bridge_dataset-train.tfrecord-00000-of-00001.tmp"
        ));
        assert!(!is_tfrecord_name("features.json"));
    }
}
