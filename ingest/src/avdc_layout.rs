//! What the `metaworld` and `ithor` readers share: AVDC's frame-folder layouts, found the way AVDC's globs find
//! them, and its numbered-PNG frame folders.
//!
//! Why a module of its own: the two readers (`metaworld.rs`, `ithor.rs`) differ only in the folder levels and in
//! what the folder names mean; the walk (hidden entries skipped as `glob` skips them, links that lead outside the
//! input or cannot be read refused by name) and the frame folder are AVDC's, and must behave the same for both.
//!
//! Why frames are sorted by `int(stem)`: AVDC names frames `%02d.png`, so `100.png` sorts before `11.png` by name;
//! AVDC sorts numerically, and so do we. Files that are not `.png` are skipped (`action.pkl` sits among the
//! frames); a `.png` whose stem is not an integer would make AVDC's `int(stem)` fail, so it is skipped with a
//! warning. Frames are handed over as their original bytes; the pipeline verifies that each decodes. Each record
//! lists its frame file names in `extra.frame_files` so the pipeline can name the file of a frame that fails.

use std::path::{Path, PathBuf};

use avdc_datasets::Frame;

use crate::input_files::{InputFileError, link_outside, read_input_file, sequence_gap};
use crate::source::{Loaded, Reject, Unit, Warning, relative_key};

/// Deepest folder nesting searched below an input root (guards against symlink loops).
const MAX_DEPTH: usize = 32;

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
pub(crate) fn has_named_dir(root: &Path, name: &str) -> bool {
    root.is_dir() && !find_named_dirs(root, name).0.is_empty()
}

/// Collects the folders exactly `levels` below `base` (e.g. task/camera/seq = 3), reporting unreadable ones.
pub(crate) fn dirs_at_depth(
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
pub(crate) fn read_frames(unit: &Unit, loaded: &mut Loaded) -> Option<(Vec<Frame>, Vec<String>)> {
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

pub(crate) fn name_of(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}
