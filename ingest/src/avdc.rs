//! Readers `metaworld` and `ithor`: AVDC's own frame-folder layouts.
//!
//! - `metaworld`: `**/metaworld_dataset/<task>/<camera>/<seq>/<n>.png`, as AVDC's `SequentialDatasetv2` globs it;
//!   text = task folder with `-` → ` `, camera = camera folder, actions from `action.pkl` beside the frames (list 0
//!   of the pickled list of episodes, which is this video's in AVDC's sample and the only one in the generated sets).
//! - `ithor`: `**/thor_dataset/<Object>/<seq>/frames/<n>.png` (`SequentialNavDataset`); text = object folder
//!   verbatim, one view (camera `default`).
//!
//! Why frames are sorted by `int(stem)`: AVDC names frames `%02d.png`, so `100.png` sorts before `11.png` by name;
//! AVDC sorts numerically, and so do we. Files that are not `.png` are skipped (`action.pkl` sits among the
//! frames); a `.png` whose stem is not an integer would make AVDC's `int(stem)` fail, so it is skipped with a
//! warning. Frames are handed over as their original bytes; the pipeline verifies that each decodes. Each record
//! lists its frame file names in `extra.frame_files` so the pipeline can name the file of a frame that fails.

use std::path::{Path, PathBuf};

use avdc_datasets::{Frame, TextSource, VideoRecord};

use crate::input_files::{
    InputFileError, check_input_file, link_outside, read_input_file, sequence_gap,
};
use crate::source::{Loaded, Reject, SourceReader, Unit, Warning};

/// Deepest folder nesting searched below an input root (guards against symlink loops).
const MAX_DEPTH: usize = 32;

/// `path` relative to `root`, with `/` separators (the path itself when it is not below `root`).
pub fn relative_key(path: &Path, root: &Path) -> String {
    let rel = path.strip_prefix(root).unwrap_or(path);
    let parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if parts.is_empty() {
        ".".to_string()
    } else {
        parts.join("/")
    }
}

/// A sub-folder entry that is not followed, and the reject that says why.
type Refused = (PathBuf, String);

/// The sub-folders of `dir` (below the input `root`), sorted by name, and the entries that look like folders but
/// are not followed, each with the reason: symbolic links whose target cannot be read (dangling, a loop, no
/// permission) — where the layout says every entry is a folder, such a link is a folder that cannot be read, not
/// something to pass over in silence — and symbolic links that lead outside the input folder (an ingest of
/// `data/` reads nothing outside `data/`).
///
/// Hidden entries (`.name`) are neither: AVDC finds its folders with Python's `glob`, whose `*` does not match
/// them, so `.ipynb_checkpoints`, `.git` or an editor's `.#lock` link are not part of the dataset.
fn subdirs_and_broken(
    dir: &Path,
    root: &Path,
) -> Result<(Vec<PathBuf>, Vec<Refused>), std::io::Error> {
    let (mut out, mut refused) = (Vec::new(), Vec::new());
    for e in std::fs::read_dir(dir)?.flatten() {
        if e.file_name().as_encoded_bytes().starts_with(b".") {
            continue;
        }
        let p = e.path();
        match std::fs::metadata(&p) {
            Ok(m) if m.is_dir() => match link_outside(&p, root) {
                Some(target) => {
                    let reason = InputFileError::Outside(target).to_string();
                    refused.push((p, reason));
                }
                None => out.push(p),
            },
            Ok(_) => {}
            Err(err) if e.file_type().is_ok_and(|t| t.is_symlink()) => refused.push((
                p,
                format!("unreadable folder (a symbolic link whose target cannot be read): {err}"),
            )),
            Err(_) => {}
        }
    }
    out.sort();
    refused.sort_by(|a, b| a.0.cmp(&b.0));
    Ok((out, refused))
}

/// Every folder named `name` at or below `root` (sorted), with unreadable folders as rejects.
pub fn find_named_dirs(root: &Path, name: &str) -> (Vec<PathBuf>, Vec<Reject>) {
    let (mut found, mut rejects) = (Vec::new(), Vec::new());
    let mut stack = vec![(root.to_path_buf(), 0usize)];
    while let Some((dir, depth)) = stack.pop() {
        if dir.file_name().is_some_and(|n| n == name) {
            found.push(dir);
            continue;
        }
        if depth >= MAX_DEPTH {
            continue;
        }
        match subdirs_and_broken(&dir, root) {
            Ok((subs, refused)) => {
                stack.extend(subs.into_iter().rev().map(|d| (d, depth + 1)));
                // Only links that lead outside: a dangling link above the layout is not a dataset folder.
                rejects.extend(
                    refused
                        .into_iter()
                        .filter(|(p, _)| link_outside(p, root).is_some())
                        .map(|(p, reason)| Reject {
                            path: relative_key(&p, root),
                            reason,
                        }),
                );
            }
            Err(e) => rejects.push(Reject {
                path: relative_key(&dir, root),
                reason: format!("unreadable folder: {e}"),
            }),
        }
    }
    found.sort();
    (found, rejects)
}

/// Whether a folder named `name` exists at or below `root`.
fn has_named_dir(root: &Path, name: &str) -> bool {
    root.is_dir() && !find_named_dirs(root, name).0.is_empty()
}

/// Collects the folders exactly `levels` below `base` (e.g. task/camera/seq = 3), reporting unreadable ones.
fn dirs_at_depth(
    base: &Path,
    levels: usize,
    root: &Path,
    rejects: &mut Vec<Reject>,
) -> Vec<PathBuf> {
    let mut current = vec![base.to_path_buf()];
    for _ in 0..levels {
        let mut next = Vec::new();
        for d in &current {
            match subdirs_and_broken(d, root) {
                Ok((s, refused)) => {
                    next.extend(s);
                    rejects.extend(refused.into_iter().map(|(p, reason)| Reject {
                        path: relative_key(&p, root),
                        reason,
                    }));
                }
                Err(e) => rejects.push(Reject {
                    path: relative_key(d, root),
                    reason: format!("unreadable folder: {e}"),
                }),
            }
        }
        current = next;
    }
    current
}

/// The `.png` entries of a frame folder sorted by `int(stem)`; non-PNG files are skipped, PNGs without an integer
/// stem are skipped with a warning. Entries named like frames that are not regular files (a FIFO, a folder, a link
/// to a device) are listed too, so that reading them rejects the video by name instead of skipping a frame.
pub fn numbered_pngs(
    dir: &Path,
    key: &str,
    warnings: &mut Vec<Warning>,
) -> std::io::Result<Vec<(u64, PathBuf)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        let is_png = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("png"));
        if !is_png {
            continue;
        }
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        match stem.parse::<u64>() {
            Ok(n) => out.push((n, path)),
            Err(_) => warnings.push(Warning {
                path: format!(
                    "{key}/{}",
                    path.file_name()
                        .map(|n| n.to_string_lossy())
                        .unwrap_or_default()
                ),
                message: "skipped: PNG name is not an integer frame number".into(),
            }),
        }
    }
    out.sort();
    Ok(out)
}

/// Reads a numbered-PNG frame folder into frames and their file names; rejects an unreadable or empty folder.
fn read_frames(unit: &Unit, loaded: &mut Loaded) -> Option<(Vec<Frame>, Vec<String>)> {
    let files = match numbered_pngs(&unit.path, &unit.key, &mut loaded.warnings) {
        Ok(f) => f,
        Err(e) => {
            loaded.rejects.push(Reject {
                path: unit.key.clone(),
                reason: format!("unreadable folder: {e}"),
            });
            return None;
        }
    };
    if files.is_empty() {
        loaded.rejects.push(Reject {
            path: unit.key.clone(),
            reason: "empty trajectory: no numbered .png frames".into(),
        });
        return None;
    }
    // AVDC's frames are `%02d.png` from 0 on: a missing number is a lost frame, and the video would jump.
    let numbers: Vec<u64> = files.iter().map(|(n, _)| *n).collect();
    if let Some(why) = sequence_gap(&numbers, &|i| name_of(&files[i].1)) {
        loaded.rejects.push(Reject {
            path: unit.key.clone(),
            reason: why,
        });
        return None;
    }
    let mut frames = Vec::with_capacity(files.len());
    let mut names = Vec::with_capacity(files.len());
    for (_, path) in &files {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        match read_input_file(path, &unit.root) {
            Ok(bytes) => frames.push(Frame::Encoded(bytes)),
            Err(e) => {
                loaded.rejects.push(Reject {
                    path: format!("{}/{name}", unit.key),
                    reason: format!("unreadable frame: {e}"),
                });
                return None;
            }
        }
        names.push(name);
    }
    Some((frames, names))
}

fn name_of(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The `metaworld` reader.
#[derive(Debug, Clone, Default)]
pub struct MetaworldReader;

impl SourceReader for MetaworldReader {
    fn name(&self) -> &'static str {
        "metaworld"
    }

    fn detect(&self, root: &Path) -> bool {
        has_named_dir(root, "metaworld_dataset")
    }

    fn discover(&self, root: &Path) -> (Vec<Unit>, Vec<Reject>) {
        let (bases, mut rejects) = find_named_dirs(root, "metaworld_dataset");
        let mut units = Vec::new();
        for base in bases {
            for seq in dirs_at_depth(&base, 3, root, &mut rejects) {
                units.push(Unit {
                    key: relative_key(&seq, root),
                    path: seq,
                    root: root.to_path_buf(),
                });
            }
        }
        units.sort();
        (units, rejects)
    }

    fn load(&self, unit: &Unit) -> Loaded {
        let mut loaded = Loaded::default();
        let Some((frames, names)) = read_frames(unit, &mut loaded) else {
            return loaded;
        };
        let camera_dir = unit.path.parent();
        let task_dir = camera_dir.and_then(Path::parent);
        let (Some(camera_dir), Some(task_dir)) = (camera_dir, task_dir) else {
            loaded.rejects.push(Reject {
                path: unit.key.clone(),
                reason: "not below <task>/<camera>/".into(),
            });
            return loaded;
        };
        let task_folder = name_of(task_dir);
        let seq = name_of(&unit.path);
        let pkl = unit.path.join("action.pkl");
        // Checked before the pickle reader opens it: a FIFO would block it, a link may lead outside the input.
        let pkl_there = std::fs::symlink_metadata(&pkl).is_ok();
        if pkl_there && let Err(e) = check_input_file(&pkl, &unit.root) {
            loaded.rejects.push(Reject {
                path: format!("{}/action.pkl", unit.key),
                reason: e.to_string(),
            });
            return loaded;
        }
        let actions = if pkl_there {
            match avdc_pickle::load_action_lists(&pkl) {
                Ok(lists) => match lists.into_iter().next() {
                    Some(first) => Some(first),
                    None => {
                        loaded.warnings.push(Warning {
                            path: format!("{}/action.pkl", unit.key),
                            message: "holds no action list; the video has no actions".into(),
                        });
                        None
                    }
                },
                Err(e) => {
                    loaded.rejects.push(Reject {
                        path: format!("{}/action.pkl", unit.key),
                        reason: e.to_string(),
                    });
                    return loaded;
                }
            }
        } else {
            None
        };
        let episode = relative_key(&task_dir.join(&seq), &unit.root);
        loaded.videos.push(VideoRecord {
            video_id: unit.key.clone(),
            episode_id: episode,
            source: "metaworld".into(),
            source_path: unit.key.clone(),
            task: task_folder.replace('-', " "),
            text_source: TextSource::FolderName,
            camera: name_of(camera_dir),
            fps: None,
            frames,
            actions,
            states: None,
            extra: Some(serde_json::json!({ "frame_files": names })),
        });
        loaded
    }
}

/// The `ithor` reader.
#[derive(Debug, Clone, Default)]
pub struct IthorReader;

impl SourceReader for IthorReader {
    fn name(&self) -> &'static str {
        "ithor"
    }

    fn detect(&self, root: &Path) -> bool {
        has_named_dir(root, "thor_dataset")
    }

    fn discover(&self, root: &Path) -> (Vec<Unit>, Vec<Reject>) {
        let (bases, mut rejects) = find_named_dirs(root, "thor_dataset");
        let mut units = Vec::new();
        for base in bases {
            for seq in dirs_at_depth(&base, 2, root, &mut rejects) {
                let frames = seq.join("frames");
                if frames.is_dir() {
                    units.push(Unit {
                        key: relative_key(&frames, root),
                        path: frames,
                        root: root.to_path_buf(),
                    });
                } else {
                    rejects.push(Reject {
                        path: relative_key(&seq, root),
                        reason: "empty trajectory: no frames/ folder".into(),
                    });
                }
            }
        }
        units.sort();
        (units, rejects)
    }

    fn load(&self, unit: &Unit) -> Loaded {
        let mut loaded = Loaded::default();
        let Some((frames, names)) = read_frames(unit, &mut loaded) else {
            return loaded;
        };
        let seq_dir = unit.path.parent();
        let Some(object_dir) = seq_dir.and_then(Path::parent) else {
            loaded.rejects.push(Reject {
                path: unit.key.clone(),
                reason: "not below <Object>/<seq>/".into(),
            });
            return loaded;
        };
        let id = seq_dir
            .map(|s| relative_key(s, &unit.root))
            .unwrap_or_else(|| unit.key.clone());
        loaded.videos.push(VideoRecord {
            video_id: id.clone(),
            episode_id: id,
            source: "ithor".into(),
            source_path: unit.key.clone(),
            task: name_of(object_dir),
            text_source: TextSource::FolderName,
            camera: "default".into(),
            fps: None,
            frames,
            actions: None,
            states: None,
            extra: Some(serde_json::json!({ "frame_files": names })),
        });
        loaded
    }
}
