//! LeRobot datasets: reader `lerobot` (import of v2.1 and v3.0) and [`export::export_lerobot`] (v3.0).
//!
//! Why: LeRobot is the community format for robot demonstrations (BridgeData V2 is published in it), so users
//! arrive with it and want to take our datasets back to its tools. Import follows `docs/formats.md#lerobot`: paths
//! always
//! from the info.json templates; each camera of each episode becomes one video (decoded by ffmpeg, for v3.0
//! between the episode's `from_timestamp`/`to_timestamp` in the shared mp4); `observation.state` / `action`
//! become states / actions; the task text comes from the episode's `tasks` (else the rows' `task_index` in the
//! tasks table). Episodes listed in the metadata whose data file or every video file is absent are rejects.

pub mod export;
mod export_tables;
pub mod meta;
pub mod stats;
pub mod table;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use avdc_datasets::{TextSource, VideoRecord};
use serde_json::Value;

use crate::source::{Loaded, Reject, SourceReader, Unit, Warning};
use crate::video::decode::decode_video;
use crate::video::probe::probe;
use crate::video::{VideoError, check_programs};
use crate::videos::VideoReaderConfig;
use meta::{EpisodeMeta, Meta};
use table::{TableError, column, ints, read_columns, vectors};

/// Errors reading LeRobot metadata.
#[derive(Debug, thiserror::Error)]
pub enum LerobotError {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A metadata file is malformed.
    #[error("{path}: {reason}")]
    Meta {
        /// The file.
        path: PathBuf,
        /// What is wrong (names the key or column).
        reason: String,
    },
    /// A Parquet table could not be read.
    #[error(transparent)]
    Table(#[from] TableError),
    /// ffmpeg is missing or failed.
    #[error(transparent)]
    Video(#[from] VideoError),
}

impl LerobotError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        LerobotError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    pub(crate) fn meta(path: &Path, reason: String) -> Self {
        LerobotError::Meta {
            path: path.to_path_buf(),
            reason,
        }
    }
}

/// Unit key of episode `index`.
pub fn episode_key(index: i64) -> String {
    format!("episode_{index:06}")
}

/// The `lerobot` reader.
#[derive(Debug)]
pub struct LerobotReader {
    config: VideoReaderConfig,
    cache: Mutex<HashMap<PathBuf, Arc<Meta>>>,
}

impl LerobotReader {
    /// Whether `root` has a LerobotDataset `meta/info.json` (with `codebase_version` and `data_path`).
    ///
    /// `Err` when `meta/info.json` is there but is not such a file (unreadable, not JSON, not an object with
    /// those keys): the folder is then a LeRobot dataset with broken metadata, and auto-detection must say so
    /// rather than fall back to reading its mp4 files as plain videos.
    pub fn looks_like(root: &Path) -> Result<bool, String> {
        let info = root.join("meta/info.json");
        if std::fs::symlink_metadata(&info).is_err() {
            return Ok(false);
        }
        let bytes = crate::input_files::read_input_file(&info, root)
            .map_err(|e| format!("{}: {e}", info.display()))?;
        let v: Value = serde_json::from_slice(&bytes)
            .map_err(|e| format!("{}: not valid JSON: {e}", info.display()))?;
        for key in ["codebase_version", "data_path"] {
            if v.get(key).is_none() {
                return Err(format!(
                    "{}: not LeRobot metadata: no `{key}` key",
                    info.display()
                ));
            }
        }
        Ok(true)
    }

    /// Checks that ffmpeg/ffprobe run and validates the video options (captions are not used).
    pub fn new(config: VideoReaderConfig) -> Result<Self, LerobotError> {
        check_programs()?;
        config.transform.validate()?;
        Ok(LerobotReader {
            config,
            cache: Mutex::new(HashMap::new()),
        })
    }

    fn meta(&self, root: &Path) -> Result<Arc<Meta>, LerobotError> {
        if let Some(m) = self.cache.lock().ok().and_then(|c| c.get(root).cloned()) {
            return Ok(m);
        }
        let m = Arc::new(Meta::load(root)?);
        if let Ok(mut c) = self.cache.lock() {
            c.insert(root.to_path_buf(), m.clone());
        }
        Ok(m)
    }
}

fn reject_path(root: &Path, ep: i64, camera: Option<&str>) -> String {
    match camera {
        Some(c) => format!("{}#{}/{c}", root.display(), episode_key(ep)),
        None => format!("{}#{}", root.display(), episode_key(ep)),
    }
}

/// Rows of one episode from its data parquet.
struct Rows {
    states: Option<Vec<Vec<f32>>>,
    actions: Option<Vec<Vec<f32>>>,
    task_index: Option<i64>,
}

fn read_rows(meta: &Meta, ep: &EpisodeMeta) -> Result<Rows, String> {
    let path = meta.root.join(&ep.data_file);
    let wanted = |n: &str| {
        matches!(
            n,
            "observation.state" | "action" | "task_index" | "index" | "episode_index"
        )
    };
    let rows = ep.rows.map(|(off, len, _)| (off, len));
    let b = read_columns(&path, &wanted, rows).map_err(|e| e.to_string())?;
    let at = |m: String| format!("{}: {m}", ep.data_file.display());
    let mut episode_rows: Option<Vec<bool>> = None;
    if let Some(c) = column(&b, "episode_index") {
        let e = ints(&c, "episode_index").map_err(at)?;
        if ep.rows.is_some() && e.iter().any(|&x| x != ep.index) {
            return Err(at(format!(
                "rows {:?} are not all of episode {} (episode_index column)",
                ep.rows, ep.index
            )));
        }
        episode_rows = Some(e.iter().map(|&x| x == ep.index).collect());
    }
    if let (Some((_, _, from)), Some(c)) = (ep.rows, column(&b, "index")) {
        let idx = ints(&c, "index").map_err(at)?;
        if idx.first().is_some_and(|&i| i != from) {
            return Err(at(format!(
                "first row has index {:?}, expected dataset_from_index {from}",
                idx.first()
            )));
        }
    }
    let keep = |v: Vec<Vec<f32>>| -> Vec<Vec<f32>> {
        match &episode_rows {
            Some(m) => v
                .into_iter()
                .zip(m)
                .filter(|(_, k)| **k)
                .map(|(v, _)| v)
                .collect(),
            None => v,
        }
    };
    let states = column(&b, "observation.state")
        .map(|c| vectors(&c, "observation.state").map(keep))
        .transpose()
        .map_err(at)?;
    let actions = column(&b, "action")
        .map(|c| vectors(&c, "action").map(keep))
        .transpose()
        .map_err(at)?;
    let task_index = column(&b, "task_index")
        .map(|c| ints(&c, "task_index"))
        .transpose()
        .map_err(at)?
        .and_then(|v| v.first().copied());
    Ok(Rows {
        states,
        actions,
        task_index,
    })
}

impl SourceReader for LerobotReader {
    fn name(&self) -> &'static str {
        "lerobot"
    }

    fn detect(&self, root: &Path) -> bool {
        Self::looks_like(root).unwrap_or(false)
    }

    fn discover(&self, root: &Path) -> (Vec<Unit>, Vec<Reject>) {
        let meta = match self.meta(root) {
            Ok(m) => m,
            Err(e) => {
                return (
                    Vec::new(),
                    vec![Reject {
                        path: root.display().to_string(),
                        reason: e.to_string(),
                    }],
                );
            }
        };
        let (mut units, mut rejects) = (Vec::new(), Vec::new());
        for ep in &meta.episodes {
            // Files that are there but must not be read: a FIFO would block ffmpeg, a link may lead outside
            // the dataset folder, a zero-byte file is no footage.
            let refused: Vec<String> = std::iter::once(&ep.data_file)
                .chain(ep.cameras.iter().map(|c| &c.file))
                .filter_map(|f| {
                    let p = meta.root.join(f);
                    std::fs::symlink_metadata(&p).ok()?;
                    let e = crate::input_files::check_input_file(&p, &meta.root).err()?;
                    Some(format!("{}: {e}", f.display()))
                })
                .collect();
            if !refused.is_empty() {
                rejects.push(Reject {
                    path: reject_path(root, ep.index, None),
                    reason: format!("episode {}: {}", ep.index, refused.join("; ")),
                });
                continue;
            }
            let mut missing = Vec::new();
            if !meta.root.join(&ep.data_file).is_file() {
                missing.push(ep.data_file.display().to_string());
            }
            let videos_missing: Vec<String> = ep
                .cameras
                .iter()
                .filter(|c| !meta.root.join(&c.file).is_file())
                .map(|c| c.file.display().to_string())
                .collect();
            let no_footage = !ep.cameras.is_empty() && videos_missing.len() == ep.cameras.len();
            if !missing.is_empty()
                || no_footage
                || (ep.cameras.is_empty() && ep.bad_cameras.is_empty())
            {
                missing.extend(videos_missing);
                let reason = if missing.is_empty() {
                    format!("episode {} has no video footage", ep.index)
                } else {
                    format!(
                        "episode {} is listed in the metadata but its files are absent: {}",
                        ep.index,
                        missing.join(", ")
                    )
                };
                rejects.push(Reject {
                    path: reject_path(root, ep.index, None),
                    reason,
                });
                continue;
            }
            units.push(Unit {
                key: episode_key(ep.index),
                path: root.to_path_buf(),
                root: root.to_path_buf(),
            });
        }
        units.sort();
        (units, rejects)
    }

    fn load(&self, unit: &Unit) -> Loaded {
        let mut loaded = Loaded::default();
        let meta = match self.meta(&unit.root) {
            Ok(m) => m,
            Err(e) => {
                loaded.rejects.push(Reject {
                    path: unit.key.clone(),
                    reason: e.to_string(),
                });
                return loaded;
            }
        };
        let Some(ep) = meta
            .episodes
            .iter()
            .find(|e| episode_key(e.index) == unit.key)
        else {
            loaded.rejects.push(Reject {
                path: unit.key.clone(),
                reason: "episode no longer in the metadata".into(),
            });
            return loaded;
        };
        for (cam, reason) in &ep.bad_cameras {
            loaded.rejects.push(Reject {
                path: reject_path(&unit.root, ep.index, Some(cam)),
                reason: reason.clone(),
            });
        }
        let rows = match read_rows(&meta, ep) {
            Ok(r) => r,
            Err(reason) => {
                loaded.rejects.push(Reject {
                    path: reject_path(&unit.root, ep.index, None),
                    reason,
                });
                return loaded;
            }
        };
        let task = ep
            .tasks
            .first()
            .cloned()
            .or_else(|| rows.task_index.and_then(|i| meta.tasks.get(&i).cloned()));
        let Some(task) = task.filter(|t| !t.trim().is_empty()) else {
            loaded.rejects.push(Reject {
                path: reject_path(&unit.root, ep.index, None),
                reason: format!(
                    "no task text (episode tasks empty, task_index {:?} not in the tasks table)",
                    rows.task_index
                ),
            });
            return loaded;
        };
        if self.config.transform.fps.is_some() && (rows.states.is_some() || rows.actions.is_some())
        {
            loaded.warnings.push(Warning {
                path: reject_path(&unit.root, ep.index, None),
                message: "--fps resamples the frames; states/actions keep the dataset's rate"
                    .into(),
            });
        }
        for cam in &ep.cameras {
            let rpath = reject_path(&unit.root, ep.index, Some(&cam.key));
            let file = meta.root.join(&cam.file);
            if !file.is_file() {
                loaded.rejects.push(Reject {
                    path: rpath,
                    reason: format!("video file {} is absent", cam.file.display()),
                });
                continue;
            }
            let decoded = probe(&file).and_then(|info| {
                let t = &self.config.transform;
                decode_video(
                    &file,
                    &info,
                    cam.window,
                    t,
                    self.config.encoding,
                    self.config.max_frames,
                )
                .map(|d| (info, d))
            });
            let (info, d) = match decoded {
                Ok(x) => x,
                Err(e) => {
                    loaded.rejects.push(Reject {
                        path: rpath,
                        reason: e.to_string(),
                    });
                    continue;
                }
            };
            if self.config.transform.fps.is_none()
                && let Some(len) = ep.length
                && len != d.frames.len() as u64
            {
                loaded.warnings.push(Warning {
                    path: rpath.clone(),
                    message: format!(
                        "decoded {} frames, the metadata says length {len}",
                        d.frames.len()
                    ),
                });
            }
            let mut extra = info.to_extra();
            extra.insert("lerobot_version".into(), Value::from(meta.version.clone()));
            extra.insert("episode_index".into(), Value::from(ep.index));
            extra.insert(
                "data_file".into(),
                Value::from(ep.data_file.display().to_string()),
            );
            extra.insert(
                "from_timestamp".into(),
                cam.window
                    .map(|w| Value::from(w.start))
                    .unwrap_or(Value::Null),
            );
            extra.insert(
                "to_timestamp".into(),
                cam.window
                    .and_then(|w| w.end)
                    .map(Value::from)
                    .unwrap_or(Value::Null),
            );
            if let Some(r) = meta.info.get("robot_type") {
                extra.insert("robot_type".into(), r.clone());
            }
            let fps = self
                .config
                .transform
                .fps
                .or(meta.fps)
                .or(info.fps)
                .map(|f| f as f32);
            loaded.push_encoded(
                VideoRecord {
                    video_id: format!("{}/{}", episode_key(ep.index), cam.key),
                    episode_id: episode_key(ep.index),
                    source: "lerobot".into(),
                    source_path: cam.file.to_string_lossy().replace('\\', "/"),
                    task: task.clone(),
                    text_source: TextSource::Tasks,
                    camera: cam.key.clone(),
                    fps,
                    frames: d.frames,
                    actions: rows.actions.clone(),
                    states: rows.states.clone(),
                    extra: Some(Value::Object(extra)),
                },
                d.crc32c,
            );
        }
        loaded
    }
}
