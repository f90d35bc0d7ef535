//! Export an avdc dataset to LeRobot v3.0, so our datasets go back to LeRobot's tools.
//!
//! Why this layout: it is what lerobot ≥ 0.4 reads (`docs/formats.md#lerobot-v30`). Episodes are our `episode_id`s in
//! dataset order; each camera of an episode is one of our videos (`camera` → feature
//! `observation.images.<camera>`, kept as is when it already starts with `observation.images.`). Written:
//! - `videos/{key}/chunk-XXX/file-YYY.mp4`: one mp4 per camera holding consecutive episodes, rolled over at
//!   `video_files_size_in_mb`; encoder from [`crate::video::encode::Encoder`] (AV1/libsvtav1 GOP 2 crf 30 where
//!   SVT-AV1 can encode the size, else H.264/libx264 crf 18);
//! - `data/chunk-XXX/file-YYY.parquet` (snappy, `huggingface` metadata): one row per frame with the global
//!   `index`, `timestamp = frame_index / fps`, `observation.state` / `action` when every episode has them
//!   with one vector per frame, rolled over at `data_files_size_in_mb`;
//! - `meta/tasks.parquet` (`task_index`, `task`), `meta/episodes/chunk-000/file-000.parquet` (index, tasks,
//!   length, data and per-camera video locations with `from_timestamp`/`to_timestamp`), `meta/stats.json`
//!   (vectors exact, images from 8-bit histograms) and, last, `meta/info.json`.
//!
//! Everything is written into a sibling folder `<out>.partial` that is renamed to `<out>` at the end, so a
//! crash never leaves something that looks like a finished dataset. Per-episode stats columns are not written.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use arrow_array::RecordBatch;
use avdc_datasets::shard::Dataset;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use serde_json::{Value, json};

use super::export_tables::{DataOut, Vectors, VideoLoc, write_data, write_episodes, write_tasks};
use super::stats::{ImageHistogram, vector_stats};
use crate::video::VideoError;
use crate::video::encode::{Encoder, EncoderSettings, FrameSink};

/// Default frame rate for datasets whose videos do not record one (AVDC's Meta-World/iTHOR frames).
pub const DEFAULT_FPS: f32 = 10.0;

/// Options of [`export_lerobot_with`].
#[derive(Debug, Clone, PartialEq)]
pub struct ExportOptions {
    /// Video encoder.
    pub encoder: Encoder,
    /// Frame rate to write; default: the videos' own (all must agree), else [`DEFAULT_FPS`].
    pub fps: Option<f32>,
    /// Files per chunk folder.
    pub chunks_size: u64,
    /// Data parquet size cap (MB).
    pub data_files_size_in_mb: u64,
    /// mp4 size cap (MB).
    pub video_files_size_in_mb: u64,
    /// `robot_type` in info.json.
    pub robot_type: Option<String>,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            encoder: Encoder::Auto,
            fps: None,
            chunks_size: 1000,
            data_files_size_in_mb: 100,
            video_files_size_in_mb: 200,
            robot_type: None,
        }
    }
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportReport {
    /// Episodes written.
    pub episodes: usize,
    /// Frames (data rows) written.
    pub frames: u64,
    /// Video feature keys.
    pub cameras: Vec<String>,
    /// Distinct tasks.
    pub tasks: usize,
    /// Features left out and why.
    pub warnings: Vec<String>,
}

/// Errors of the export.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The avdc dataset could not be read.
    #[error("reading {path}: {reason}")]
    Dataset {
        /// The dataset folder.
        path: PathBuf,
        /// The reader's message.
        reason: String,
    },
    /// The dataset cannot be expressed in LeRobot's format.
    #[error("cannot export {path}: {reason}")]
    Unsupported {
        /// The dataset folder.
        path: PathBuf,
        /// Why (names the episode / camera).
        reason: String,
    },
    /// A file could not be written.
    #[error("{path}: {reason}")]
    Write {
        /// The file or folder.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
    /// ffmpeg failed.
    #[error(transparent)]
    Video(#[from] VideoError),
}

pub(super) fn werr(path: &Path, e: impl std::fmt::Display) -> ExportError {
    ExportError::Write {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

/// The LeRobot feature key of a camera name.
pub fn camera_key(camera: &str) -> String {
    let c = camera.replace(['/', '\\'], "_");
    if c.starts_with("observation.images.") {
        c
    } else {
        format!("observation.images.{c}")
    }
}

/// One exported episode: its cameras (feature key, global video index), task and frame count.
pub(super) struct Episode {
    pub(super) cameras: Vec<(String, usize)>,
    pub(super) task: String,
    pub(super) length: usize,
}

/// Exports the avdc dataset at `dataset_dir` to a LeRobot v3.0 dataset at `out_dir` (which must not exist or be
/// empty) with default [`ExportOptions`].
pub fn export_lerobot(dataset_dir: &Path, out_dir: &Path) -> Result<ExportReport, ExportError> {
    export_lerobot_with(dataset_dir, out_dir, &ExportOptions::default())
}

/// Next `(chunk, file)` location.
pub(super) fn next_loc((c, f): (u64, u64), chunks_size: u64) -> (u64, u64) {
    if f + 1 >= chunks_size {
        (c + 1, 0)
    } else {
        (c, f + 1)
    }
}

pub(super) fn sync_file(path: &Path) -> Result<(), ExportError> {
    File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(|e| werr(path, e))
}

fn write_json(path: &Path, v: &Value) -> Result<(), ExportError> {
    let text = serde_json::to_string_pretty(v).map_err(|e| werr(path, e))?;
    std::fs::write(path, text).map_err(|e| werr(path, e))?;
    sync_file(path)
}

pub(super) fn write_parquet(path: &Path, batch: &RecordBatch) -> Result<(), ExportError> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(|e| werr(d, e))?;
    }
    let f = File::create(path).map_err(|e| werr(path, e))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let mut w = ArrowWriter::try_new(f, batch.schema(), Some(props)).map_err(|e| werr(path, e))?;
    w.write(batch).map_err(|e| werr(path, e))?;
    w.close().map_err(|e| werr(path, e))?;
    sync_file(path)
}

/// Exports with explicit options; see the module docs for what is written.
pub fn export_lerobot_with(
    dataset_dir: &Path,
    out_dir: &Path,
    opts: &ExportOptions,
) -> Result<ExportReport, ExportError> {
    let ds = Dataset::open(dataset_dir).map_err(|e| ExportError::Dataset {
        path: dataset_dir.to_path_buf(),
        reason: e.to_string(),
    })?;
    let unsupported = |reason: String| ExportError::Unsupported {
        path: dataset_dir.to_path_buf(),
        reason,
    };
    if ds.is_empty() {
        return Err(unsupported("the dataset has no videos".into()));
    }
    if out_dir.exists()
        && std::fs::read_dir(out_dir)
            .map(|mut d| d.next().is_some())
            .unwrap_or(true)
    {
        return Err(werr(out_dir, "output folder exists and is not empty"));
    }
    // Episodes in dataset order, cameras in order of appearance.
    let mut order: Vec<String> = Vec::new();
    let mut by_ep: BTreeMap<String, Episode> = BTreeMap::new();
    let mut sizes: BTreeMap<String, (u32, u32, String)> = BTreeMap::new();
    let mut fps_seen: Option<(f32, String)> = None;
    for (i, m) in ds.metas().iter().enumerate() {
        let key = camera_key(&m.camera);
        match sizes.get(&key) {
            Some((w, h, v)) if (*w, *h) != (m.width, m.height) => {
                return Err(unsupported(format!(
                    "camera `{key}` has {w}x{h} frames in video `{v}` but {}x{} in `{}`; LeRobot needs one size per camera (re-ingest with --resize)",
                    m.width, m.height, m.video_id
                )));
            }
            Some(_) => {}
            None => {
                sizes.insert(key.clone(), (m.width, m.height, m.video_id.clone()));
            }
        }
        if opts.fps.is_none()
            && let Some(f) = m.fps
        {
            match &fps_seen {
                Some((f0, v)) if (f0 - f).abs() > 1e-3 => {
                    return Err(unsupported(format!(
                        "video `{v}` is {f0} fps but `{}` is {f} fps; pass an explicit fps",
                        m.video_id
                    )));
                }
                Some(_) => {}
                None => fps_seen = Some((f, m.video_id.clone())),
            }
        }
        let ep = by_ep.entry(m.episode_id.clone()).or_insert_with(|| {
            order.push(m.episode_id.clone());
            Episode {
                cameras: Vec::new(),
                task: m.task.clone(),
                length: m.num_frames as usize,
            }
        });
        if ep.cameras.iter().any(|(k, _)| *k == key) {
            return Err(unsupported(format!(
                "episode `{}` has two videos of camera `{key}`",
                m.episode_id
            )));
        }
        if m.num_frames as usize != ep.length {
            return Err(unsupported(format!(
                "episode `{}`: camera `{key}` has {} frames, another camera {} (LeRobot rows are per frame)",
                m.episode_id, m.num_frames, ep.length
            )));
        }
        ep.cameras.push((key, i));
    }
    let fps = opts.fps.or(fps_seen.map(|f| f.0)).unwrap_or(DEFAULT_FPS) as f64;
    if !(fps.is_finite() && fps > 0.0) {
        return Err(unsupported(format!("fps {fps} is not positive")));
    }
    let episodes: Vec<&Episode> = order.iter().filter_map(|e| by_ep.get(e)).collect();
    let mut cameras: Vec<String> = Vec::new();
    for e in &episodes {
        for (k, _) in &e.cameras {
            if !cameras.contains(k) {
                cameras.push(k.clone());
            }
        }
    }
    let mut warnings = Vec::new();
    // Tasks, deduplicated in order of appearance.
    let mut tasks: Vec<String> = Vec::new();
    for e in &episodes {
        if !tasks.contains(&e.task) {
            tasks.push(e.task.clone());
        }
    }
    // States / actions: kept when every episode's first camera has one vector per frame of one length.
    let mut vecs: Vectors = BTreeMap::new();
    for (name, is_state) in [("observation.state", true), ("action", false)] {
        let mut all = Vec::new();
        let mut dim: Option<usize> = None;
        let mut why: Option<String> = None;
        let any_has = ds.metas().iter().any(|m| {
            if is_state {
                m.has_states
            } else {
                m.has_actions
            }
        });
        for (eid, e) in order.iter().zip(&episodes) {
            let row = ds.row(e.cameras[0].1).map_err(|er| ExportError::Dataset {
                path: dataset_dir.to_path_buf(),
                reason: er.to_string(),
            })?;
            let v = if is_state {
                row.states()
            } else {
                row.actions()
            }
            .map_err(|er| ExportError::Dataset {
                path: dataset_dir.to_path_buf(),
                reason: er.to_string(),
            })?;
            match v {
                None => why = Some(format!("episode `{eid}` has none")),
                Some(v) if v.len() != e.length => {
                    why = Some(format!(
                        "episode `{eid}` has {} for {} frames",
                        v.len(),
                        e.length
                    ))
                }
                Some(v) => {
                    let d = v.first().map_or(0, Vec::len);
                    if v.iter().any(|x| x.len() != d) || dim.is_some_and(|d0| d0 != d) || d == 0 {
                        why = Some(format!("episode `{eid}` has vectors of another length"));
                    }
                    dim = Some(d);
                    all.push(v);
                }
            }
            if why.is_some() {
                break;
            }
        }
        match why {
            Some(w) => {
                if any_has {
                    warnings.push(format!("`{name}` not exported: {w}"));
                }
            }
            None => {
                vecs.insert(name, all);
            }
        }
    }

    let partial = out_dir.with_file_name(format!(
        "{}.partial",
        out_dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "lerobot".into())
    ));
    if partial.exists() {
        std::fs::remove_dir_all(&partial).map_err(|e| werr(&partial, e))?;
    }
    std::fs::create_dir_all(partial.join("meta")).map_err(|e| werr(&partial, e))?;

    // Videos: per camera, episodes in order, rolled over at the size cap.
    let video_tpl = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
    let mut video_loc: BTreeMap<(String, usize), VideoLoc> = BTreeMap::new();
    let mut hists: BTreeMap<String, ImageHistogram> = BTreeMap::new();
    let mut settings: BTreeMap<String, EncoderSettings> = BTreeMap::new();
    for key in &cameras {
        let (w, h, _) = sizes[key].clone();
        let s = opts.encoder.settings(w, h)?;
        settings.insert(key.clone(), s.clone());
        let mut loc = (0u64, 0u64);
        let mut sink: Option<(FrameSink, PathBuf)> = None;
        let hist = hists.entry(key.clone()).or_default();
        for (n, e) in episodes.iter().enumerate() {
            let Some(&(_, vi)) = e.cameras.iter().find(|(k, _)| k == key) else {
                continue;
            };
            if sink.is_none() {
                let rel = format!("videos/{key}/chunk-{:03}/file-{:03}.mp4", loc.0, loc.1);
                let path = partial.join(&rel);
                if let Some(d) = path.parent() {
                    std::fs::create_dir_all(d).map_err(|er| werr(d, er))?;
                }
                sink = Some((FrameSink::create(&path, w, h, fps, &s)?, path));
            }
            let Some((sk, _)) = sink.as_mut() else {
                continue;
            };
            let from = sk.frames() as f64 / fps;
            let row = ds.row(vi).map_err(|er| ExportError::Dataset {
                path: dataset_dir.to_path_buf(),
                reason: er.to_string(),
            })?;
            for t in 0..e.length {
                let img = row.decode_frame(t).map_err(|er| ExportError::Dataset {
                    path: dataset_dir.to_path_buf(),
                    reason: format!("video {vi} frame {t}: {er}"),
                })?;
                hist.add(img.as_raw());
                sk.write_frame(img.as_raw())?;
            }
            let to = sk.frames() as f64 / fps;
            video_loc.insert((key.clone(), n), (loc.0, loc.1, from, to));
            if sk.bytes_so_far() >= opts.video_files_size_in_mb * 1_000_000 {
                if let Some((sk, path)) = sink.take() {
                    sk.finish()?;
                    sync_file(&path)?;
                }
                loc = next_loc(loc, opts.chunks_size);
            }
        }
        if let Some((sk, path)) = sink.take() {
            sk.finish()?;
            sync_file(&path)?;
        }
    }

    let n_ep = episodes.len();
    let data_tpl = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
    let DataOut {
        loc: data_loc,
        frames: global,
        stats: scalar_stats,
    } = write_data(&partial, &episodes, &tasks, &vecs, fps, opts)?;
    write_tasks(&partial, &tasks)?;
    write_episodes(&partial, &episodes, &cameras, &data_loc, &video_loc)?;
    // meta/stats.json
    let mut stats = serde_json::Map::new();
    for (k, rows) in &scalar_stats {
        stats.insert((*k).into(), vector_stats(rows));
    }
    for (k, h) in &hists {
        stats.insert(k.clone(), h.stats());
    }
    write_json(&partial.join("meta/stats.json"), &Value::Object(stats))?;

    // LeRobot writes an integer fps; keep it an integer when it is one.
    let fps_json = if fps.fract() == 0.0 {
        json!(fps as i64)
    } else {
        json!(fps)
    };
    // meta/info.json, last.
    let mut features = serde_json::Map::new();
    for key in &cameras {
        let (w, h, _) = sizes[key].clone();
        let s = &settings[key];
        features.insert(key.clone(), json!({
            "dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
            "info": {"video.height": h, "video.width": w, "video.codec": s.codec_name, "video.pix_fmt": s.pix_fmt,
                     "video.is_depth_map": false, "video.fps": fps_json, "video.channels": 3, "has_audio": false}
        }));
    }
    for (name, v) in &vecs {
        let dim = v.first().and_then(|e| e.first()).map_or(0, Vec::len);
        features.insert(
            (*name).into(),
            json!({"dtype": "float32", "shape": [dim], "names": null}),
        );
    }
    features.insert(
        "timestamp".into(),
        json!({"dtype": "float32", "shape": [1], "names": null}),
    );
    for n in ["frame_index", "episode_index", "index", "task_index"] {
        features.insert(
            n.into(),
            json!({"dtype": "int64", "shape": [1], "names": null}),
        );
    }
    let info = json!({
        "codebase_version": "v3.0",
        "robot_type": opts.robot_type,
        "total_episodes": n_ep,
        "total_frames": global,
        "total_tasks": tasks.len(),
        "chunks_size": opts.chunks_size,
        "data_files_size_in_mb": opts.data_files_size_in_mb,
        "video_files_size_in_mb": opts.video_files_size_in_mb,
        "fps": fps_json,
        "splits": {"train": format!("0:{n_ep}")},
        "data_path": data_tpl,
        "video_path": if cameras.is_empty() { Value::Null } else { Value::from(video_tpl) },
        "features": features,
        "tools": {"avdc": env!("CARGO_PKG_VERSION")},
    });
    write_json(&partial.join("meta/info.json"), &info)?;
    if out_dir.exists() {
        std::fs::remove_dir(out_dir).map_err(|e| werr(out_dir, e))?;
    }
    std::fs::rename(&partial, out_dir).map_err(|e| werr(out_dir, e))?;
    Ok(ExportReport {
        episodes: n_ep,
        frames: global as u64,
        cameras,
        tasks: tasks.len(),
        warnings,
    })
}
