//! Reader `frames`: folders of frame images, `<task_name>/<seq>/*.png|jpg`, as videos.
//!
//! Why: AVDC's own real-world data and many human-video datasets (Ego4D crops, dlimp exports) are folders of
//! numbered JPEG/PNG frames rather than video files. Every folder that directly holds image files is one video;
//! frames are ordered by the number in their name (`2.png` before `10.png`; names without a number sort after,
//! by name), the task is the parent folder's name with `_` → ` `. Frames are handed over as their original bytes
//! (no re-encode); each is checked to decode its header and to share the first frame's size.

use std::path::{Path, PathBuf};

use avdc_datasets::{Frame, TextSource, VideoRecord};

use crate::input_files::{read_input_file, sequence_gap};
use crate::source::{Loaded, Reject, SourceReader, Unit, Warning};
use crate::videos::{find_files, folder_caption, rel_key};

/// Frame file extensions (lower case).
pub const FRAME_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// Largest accepted frame side (a header claiming more is treated as corrupt).
pub const MAX_SIDE: u32 = 16384;

fn is_frame_file(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| FRAME_EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x)))
}

/// Options of the `frames` reader.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FramesReaderConfig {
    /// Frame rate to record for the folders (unknown by default).
    pub fps: Option<f32>,
}

/// The `frames` reader.
#[derive(Debug, Clone, Default)]
pub struct FramesReader {
    config: FramesReaderConfig,
}

impl FramesReader {
    /// A reader with these options.
    pub fn new(config: FramesReaderConfig) -> Self {
        FramesReader { config }
    }
}

/// Sort key of a frame file: the last run of digits in its stem, then the name.
pub fn frame_order_key(p: &Path) -> (u8, u64, String) {
    let stem = p
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let digits: String = {
        let rev: String = stem
            .chars()
            .rev()
            .skip_while(|c| !c.is_ascii_digit())
            .take_while(char::is_ascii_digit)
            .collect();
        rev.chars().rev().collect()
    };
    match digits.parse::<u64>() {
        Ok(n) => (0, n, stem),
        Err(_) => (1, 0, stem),
    }
}

/// The entries of `dir` named like frames, in frame order. Entries that are not regular files (a FIFO, a link to a
/// device) are kept, so that reading them rejects the video by name instead of dropping a frame.
fn frame_files(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
        .flatten()
        .map(|e| e.path())
        .filter(|p| is_frame_file(p) && !p.is_dir())
        .collect();
    files.sort_by_cached_key(|p| frame_order_key(p));
    Ok(files)
}

fn frame_dirs(root: &Path) -> (Vec<PathBuf>, Vec<Reject>) {
    let (files, rejects) = find_files(root, &is_frame_file);
    let mut dirs: Vec<PathBuf> = files
        .iter()
        .filter_map(|f| f.parent().map(Path::to_path_buf))
        .collect();
    dirs.dedup();
    dirs.sort();
    dirs.dedup();
    (dirs, rejects)
}

impl SourceReader for FramesReader {
    fn name(&self) -> &'static str {
        "frames"
    }

    fn detect(&self, root: &Path) -> bool {
        root.is_dir() && !frame_dirs(root).0.is_empty()
    }

    fn discover(&self, root: &Path) -> (Vec<Unit>, Vec<Reject>) {
        let (dirs, rejects) = frame_dirs(root);
        let mut units: Vec<Unit> = dirs
            .into_iter()
            .map(|d| Unit {
                key: rel_key(&d, root),
                path: d,
                root: root.to_path_buf(),
            })
            .collect();
        units.sort();
        (units, rejects)
    }

    fn load(&self, unit: &Unit) -> Loaded {
        let mut loaded = Loaded::default();
        let rel = unit.key.clone();
        let reject = |loaded: &mut Loaded, reason: String| {
            loaded.rejects.push(Reject {
                path: rel.clone(),
                reason,
            })
        };
        let files = match frame_files(&unit.path) {
            Ok(f) if !f.is_empty() => f,
            Ok(_) => {
                reject(&mut loaded, "empty trajectory: no png/jpg frames".into());
                return loaded;
            }
            Err(e) => {
                reject(&mut loaded, format!("unreadable folder: {e}"));
                return loaded;
            }
        };
        let Some(task) = unit.path.parent().and_then(folder_caption) else {
            reject(&mut loaded, "no task folder above the frame folder".into());
            return loaded;
        };
        // Frame folders of other tools may number from 1 or by a stride, so a gap is a note, not a reject.
        let keys: Vec<(u8, u64, String)> = files.iter().map(|f| frame_order_key(f)).collect();
        if keys.iter().all(|k| k.0 == 0) {
            let numbers: Vec<u64> = keys.iter().map(|k| k.1).collect();
            if let Some(why) = sequence_gap(&numbers, &|i| rel_key(&files[i], &unit.root)) {
                loaded.warnings.push(Warning {
                    path: rel.clone(),
                    message: why,
                });
            }
        }
        let mut frames = Vec::with_capacity(files.len());
        let mut size: Option<(u32, u32, PathBuf)> = None;
        for f in &files {
            let name = rel_key(f, &unit.root);
            let bytes = match read_input_file(f, &unit.root) {
                Ok(b) => b,
                Err(e) => {
                    reject(&mut loaded, format!("frame {name}: {e}"));
                    return loaded;
                }
            };
            let dims = image::ImageReader::new(std::io::Cursor::new(&bytes))
                .with_guessed_format()
                .map_err(|e| e.to_string())
                .and_then(|r| r.into_dimensions().map_err(|e| e.to_string()));
            let (w, h) = match dims {
                Ok((w, h)) if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE => {
                    reject(&mut loaded, format!("frame {name}: absurd size {w}x{h}"));
                    return loaded;
                }
                Ok(d) => d,
                Err(e) => {
                    reject(&mut loaded, format!("frame {name}: corrupt image: {e}"));
                    return loaded;
                }
            };
            match &size {
                None => size = Some((w, h, f.clone())),
                Some((w0, h0, f0)) if (*w0, *h0) != (w, h) => {
                    reject(
                        &mut loaded,
                        format!(
                            "frame {name} is {w}x{h} but {} is {w0}x{h0}",
                            rel_key(f0, &unit.root)
                        ),
                    );
                    return loaded;
                }
                Some(_) => {}
            }
            frames.push(Frame::Encoded(bytes));
        }
        let (w, h, _) = size.unwrap_or((0, 0, PathBuf::new()));
        loaded.videos.push(VideoRecord {
            video_id: rel.clone(),
            episode_id: rel.clone(),
            source: "frames".into(),
            source_path: rel,
            task,
            text_source: TextSource::FolderName,
            camera: "frames".into(),
            fps: self.config.fps,
            frames,
            actions: None,
            states: None,
            extra: Some(serde_json::json!({"original_width": w, "original_height": h})),
        });
        loaded
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numeric_order() {
        let mut v: Vec<PathBuf> = ["10.png", "2.png", "frame_001.jpg", "a.png"]
            .iter()
            .map(PathBuf::from)
            .collect();
        v.sort_by_cached_key(|p| frame_order_key(p));
        let names: Vec<_> = v.iter().map(|p| p.to_string_lossy().into_owned()).collect();
        assert_eq!(names, ["frame_001.jpg", "2.png", "10.png", "a.png"]);
    }
}
