//! Reader `videos`: video files (mp4, mov, mkv, webm; H.264, H.265, VP9, AV1) of human-hand demonstrations.
//!
//! Why: the paper fine-tunes on ~20 ordinary camera recordings of people moving objects; users bring phone
//! videos or Something-Something webms. Each video file is one [`Unit`]; it yields one video per caption row
//! (several clips per file when a captions file gives windows), or one video captioned with its parent folder
//! name (`_` → ` `, as AVDC names its real-world videos) when there is no captions file. With a captions file,
//! videos it does not list are rejected (named in the manifest) rather than silently given a folder name.
//!
//! Frames are decoded by `ffmpeg` ([`crate::video`]) after auto-rotation, resampled / cropped / scaled as
//! configured, and stored compressed as they stream (PNG by default), so a row costs its encoded size in memory.
//! `extra` records the source codec, coded size, rotation, fps, frame count and the clip window.
//!
//! Memory: a shard row holds every frame of its video, so a clip costs its *encoded* size (PNG of a 1080p
//! camera frame is ~1–3 MB; a 10-minute 1080p clip at full size would be tens of GB). Decoding itself is
//! bounded (a few raw frames in flight); for long or large videos pass `--resize` / `--center-crop` (applied
//! inside ffmpeg, before compression), `--fps`, or `--codec jpeg`, or cut clips with a captions file.
//!
//! The AVDC human-video workflow (20 recordings of hands moving fruit):
//! ```text
//! human/put_apple_in_bowl/001.mp4 ...          # or any layout plus captions.jsonl:
//! {"path": "001.mp4", "caption": "put the apple in the bowl", "start": 1.5, "end": 6.0}
//! avdc-ingest human/ --format videos --captions captions.jsonl --fps 8 --resize 128x128 --out human-ds
//! ```

use std::path::{Path, PathBuf};

use avdc_datasets::{TextSource, VideoRecord};
use serde_json::Value;

use crate::captions::{CaptionError, Captions};
use crate::source::{Loaded, Reject, SourceReader, Unit, Warning};
use crate::video::decode::{FrameEncoding, Window, decode_video};
use crate::video::geometry::Transform;
use crate::video::{VideoError, check_programs, is_video_file, probe::probe};

/// Default cap on frames per clip (a 10-minute 60 fps video has 36 000).
pub const DEFAULT_MAX_FRAMES: usize = 200_000;

/// Options of the `videos` (and LeRobot) readers.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoReaderConfig {
    /// `--fps`, `--max-side`, `--resize`, `--center-crop`.
    pub transform: Transform,
    /// How decoded frames are stored in the records (PNG by default).
    pub encoding: FrameEncoding,
    /// `--captions FILE`.
    pub captions: Option<PathBuf>,
    /// Frames per clip beyond which a clip is rejected.
    pub max_frames: usize,
}

impl Default for VideoReaderConfig {
    fn default() -> Self {
        VideoReaderConfig {
            transform: Transform::default(),
            encoding: FrameEncoding::Png,
            captions: None,
            max_frames: DEFAULT_MAX_FRAMES,
        }
    }
}

/// Errors constructing the reader.
#[derive(Debug, thiserror::Error)]
pub enum VideosReaderError {
    /// ffmpeg/ffprobe missing, or contradictory options.
    #[error(transparent)]
    Video(#[from] VideoError),
    /// The captions file is unreadable or malformed.
    #[error(transparent)]
    Captions(#[from] CaptionError),
}

/// The `videos` reader.
#[derive(Debug, Clone)]
pub struct VideosReader {
    config: VideoReaderConfig,
    captions: Option<Captions>,
}

/// Lists the files under `root` (or `root` itself) that `keep` accepts, sorted, with unreadable folders as
/// rejects. Symbolic links to folders are not followed; an accepted name that is not a regular file inside `root`
/// with some bytes (a FIFO, a link to a device or outside the input, an empty file) is a reject naming it, never
/// handed to a decoder that would block on it or read it forever.
pub fn find_files(root: &Path, keep: &dyn Fn(&Path) -> bool) -> (Vec<PathBuf>, Vec<Reject>) {
    let (mut files, mut rejects) = (Vec::new(), Vec::new());
    if root.is_file() {
        if keep(root) {
            files.push(root.to_path_buf());
        }
        return (files, rejects);
    }
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let entries = match std::fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) => {
                rejects.push(Reject {
                    path: dir.display().to_string(),
                    reason: format!("unreadable folder: {e}"),
                });
                continue;
            }
        };
        for entry in entries.flatten() {
            let p = entry.path();
            let hidden = p
                .file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with('.'));
            if hidden {
                continue;
            }
            match entry.file_type() {
                Ok(t) if t.is_dir() => stack.push(p),
                Ok(_) if keep(&p) && !p.is_dir() => {
                    match crate::input_files::check_input_file(&p, root) {
                        Ok(_) => files.push(p),
                        Err(e) => rejects.push(Reject {
                            path: rel_key(&p, root),
                            reason: e.to_string(),
                        }),
                    }
                }
                _ => {}
            }
        }
    }
    files.sort();
    (files, rejects)
}

/// `root`-relative path with `/` separators (the file name when `path` is `root`).
pub fn rel_key(path: &Path, root: &Path) -> String {
    let rel = path
        .strip_prefix(root)
        .ok()
        .filter(|r| !r.as_os_str().is_empty());
    let rel = rel.unwrap_or_else(|| Path::new(path.file_name().unwrap_or(path.as_os_str())));
    rel.to_string_lossy().replace('\\', "/")
}

/// The caption AVDC derives from a folder: its name with `_` replaced by spaces.
pub fn folder_caption(dir: &Path) -> Option<String> {
    let name = dir.file_name()?.to_string_lossy().replace('_', " ");
    let name = name.trim().to_string();
    (!name.is_empty()).then_some(name)
}

impl VideosReader {
    /// Checks that ffmpeg/ffprobe run, validates the options and reads the captions file.
    pub fn new(config: VideoReaderConfig) -> Result<Self, VideosReaderError> {
        check_programs()?;
        config.transform.validate()?;
        let captions = config.captions.as_deref().map(Captions::load).transpose()?;
        Ok(VideosReader { config, captions })
    }

    /// Whether `root` holds video files (cheap: names and file types, no ffmpeg), for auto-detection.
    pub fn claims(root: &Path) -> Result<bool, String> {
        Ok(!find_files(root, &is_video_file).0.is_empty())
    }

    /// The configuration.
    pub fn config(&self) -> &VideoReaderConfig {
        &self.config
    }
}

/// One clip to cut from a file.
struct Clip {
    caption: String,
    text_source: TextSource,
    window: Option<Window>,
    row: Option<usize>,
}

fn clip_id(rel: &str, w: Option<Window>) -> String {
    match w {
        None => rel.to_string(),
        Some(w) => match w.end {
            Some(e) => format!("{rel}#{:.3}-{:.3}", w.start, e),
            None => format!("{rel}#{:.3}-", w.start),
        },
    }
}

impl SourceReader for VideosReader {
    fn name(&self) -> &'static str {
        "videos"
    }

    fn detect(&self, root: &Path) -> bool {
        let (files, _) = find_files(root, &is_video_file);
        !files.is_empty()
    }

    fn discover(&self, root: &Path) -> (Vec<Unit>, Vec<Reject>) {
        let (files, mut rejects) = find_files(root, &is_video_file);
        let mut units = Vec::new();
        for f in &files {
            if let Some(c) = &self.captions
                && c.lookup(f, root).is_none()
            {
                rejects.push(Reject {
                    path: rel_key(f, root),
                    reason: format!("not listed in captions file {}", c.file.display()),
                });
                continue;
            }
            units.push(Unit {
                key: rel_key(f, root),
                path: f.clone(),
                root: root.to_path_buf(),
            });
        }
        if let Some(c) = &self.captions {
            for (key, line) in c.entries() {
                let found = files.iter().any(|f| c.entry_matches(key, f, root));
                let exists = c.file.parent().is_some_and(|d| d.join(key).is_file())
                    || root.join(key).is_file();
                if !found && !exists {
                    rejects.push(Reject {
                        path: key.to_string(),
                        reason: format!(
                            "listed in {} line {line} but no such video under {}",
                            c.file.display(),
                            root.display()
                        ),
                    });
                }
            }
        }
        units.sort();
        (units, rejects)
    }

    fn load(&self, unit: &Unit) -> Loaded {
        let mut loaded = Loaded::default();
        let rel = unit.key.clone();
        let info = match probe(&unit.path) {
            Ok(i) => i,
            Err(e) => {
                loaded.rejects.push(Reject {
                    path: rel,
                    reason: e.to_string(),
                });
                return loaded;
            }
        };
        let clips: Vec<Clip> = match self
            .captions
            .as_ref()
            .and_then(|c| c.lookup(&unit.path, &unit.root))
        {
            Some(rows) => rows
                .iter()
                .map(|r| Clip {
                    caption: r.caption.trim().to_string(),
                    text_source: TextSource::Caption,
                    window: (r.start.is_some() || r.end.is_some()).then(|| Window {
                        start: r.start.unwrap_or(0.0),
                        end: r.end,
                    }),
                    row: Some(r.line),
                })
                .collect(),
            None => {
                let Some(caption) = unit.path.parent().and_then(folder_caption) else {
                    loaded.rejects.push(Reject {
                        path: rel,
                        reason: "no captions file and no parent folder name".into(),
                    });
                    return loaded;
                };
                vec![Clip {
                    caption,
                    text_source: TextSource::FolderName,
                    window: None,
                    row: None,
                }]
            }
        };
        for clip in clips {
            let id = clip_id(&rel, clip.window);
            let t = &self.config.transform;
            match decode_video(
                &unit.path,
                &info,
                clip.window,
                t,
                self.config.encoding,
                self.config.max_frames,
            ) {
                Ok(d) => {
                    let fps = t.fps.or(info.fps).map(|f| f as f32);
                    let mut extra = info.to_extra();
                    extra.insert(
                        "clip_start".into(),
                        clip.window
                            .map(|w| Value::from(w.start))
                            .unwrap_or(Value::Null),
                    );
                    extra.insert(
                        "clip_end".into(),
                        clip.window
                            .and_then(|w| w.end)
                            .map(Value::from)
                            .unwrap_or(Value::Null),
                    );
                    if let (Some(c), Some(row)) = (&self.captions, clip.row) {
                        extra.insert(
                            "captions_file".into(),
                            Value::from(c.file.display().to_string()),
                        );
                        extra.insert("captions_line".into(), Value::from(row));
                    }
                    extra.insert("width".into(), Value::from(d.width));
                    extra.insert("height".into(), Value::from(d.height));
                    if let Some(w) = clip.window
                        && let Some(end) = w.end
                        && info.duration.is_some_and(|dur| end > dur + 0.5)
                    {
                        loaded.warnings.push(Warning {
                            path: id.clone(),
                            message: format!(
                                "clip end {end} s is past the video's duration {:?} s",
                                info.duration
                            ),
                        });
                    }
                    loaded.push_encoded(
                        VideoRecord {
                            video_id: id.clone(),
                            episode_id: id,
                            source: "videos".into(),
                            source_path: rel.clone(),
                            task: clip.caption,
                            text_source: clip.text_source,
                            camera: "video".into(),
                            fps,
                            frames: d.frames,
                            actions: None,
                            states: None,
                            extra: Some(Value::Object(extra)),
                        },
                        d.crc32c,
                    );
                }
                Err(e) => loaded.rejects.push(Reject {
                    path: id,
                    reason: e.to_string(),
                }),
            }
        }
        loaded
    }
}
