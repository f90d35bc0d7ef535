//! Reader `bridge_raw`: BridgeData V2 raw trajectories as the robot's `RawSaver` writes them.
//!
//! Layout (`docs/formats.md#bridge-raw`): `<task>/<YYYY-MM-DD_HH-MM-SS>/raw/traj_group<G>/traj<N>/` at any depth
//! below the
//! input (the official converters glob a fixed depth, which breaks on `scripted/` and `bridge_data_v1/`; we look
//! for the `raw/traj_group*/traj*` pattern instead, skipping paths that contain `lmdb`). Each trajectory folder
//! is one unit and becomes one video per `images<k>/` view:
//!
//! - frames: `im_<t>.jpg` sorted by `t` numerically, handed over as the original JPEG bytes (no re-encode);
//! - text: the first line of `lang.txt` that does not contain "confidence" ([`TextSource::LangTxt`]); without a
//!   usable `lang.txt`, the task folder with `_` → ` ` ([`TextSource::FolderName`]) and a warning;
//! - states: `obs_dict.pkl["full_state"]` (T+1 rows of 7, f64 → f32); actions: `policy_out.pkl` (T entries,
//!   dicts with `actions` or bare arrays, as the converters accept).
//!
//! **Latency shift: not applied.** Data whose dated folder is earlier than 2021-07-23 has a one-step camera delay,
//! and both official converters drop the first observation and the last action for it. This reader keeps the raw
//! trajectory raw (T+1 frames, T+1 states, T actions) so nothing is lost, and records the fact in
//! `extra.latency_shift` (`true` when the converters would shift) with `extra.dated_folder`; a consumer that wants
//! the converters' alignment drops frame/state 0 and the last action. The `bridge_numpy` files already have it
//! applied.
//!
//! Bad input: a trajectory without frames is rejected; a view whose frame count differs from the others is kept
//! with a warning; an unreadable or malformed pickle rejects the trajectory with the file named in the reason.

use std::path::{Path, PathBuf};

use avdc_datasets::{Frame, TextSource, VideoRecord};
use avdc_pickle::Value;

use crate::input_files::{
    InputFileError, check_input_file, link_outside, read_input_file, sequence_gap,
};
use crate::source::relative_key;
use crate::source::{Loaded, Reject, SourceReader, Unit, Warning};

/// Deepest folder nesting searched below an input root (guards against symlink loops).
pub const MAX_DEPTH: usize = 32;

/// The first dated folder without the one-step camera delay (`docs/formats.md#bridge-raw`).
pub const LATENCY_FIXED_FROM: &str = "2021-07-23";

/// The `bridge_raw` reader.
#[derive(Debug, Clone, Default)]
pub struct BridgeRawReader;

fn name_of(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// `prefix<digits>`: the number, or `None`.
pub(crate) fn numbered(name: &str, prefix: &str) -> Option<u64> {
    let rest = name.strip_prefix(prefix)?;
    if rest.is_empty() || !rest.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    rest.parse().ok()
}

/// Whether `dir` is `.../raw/traj_group<G>/traj<N>`.
fn is_traj_dir(dir: &Path) -> bool {
    let group = dir.parent();
    let raw = group.and_then(Path::parent);
    numbered(&name_of(dir), "traj").is_some()
        && group.is_some_and(|g| numbered(&name_of(g), "traj_group").is_some())
        && raw.is_some_and(|r| name_of(r) == "raw")
}

/// Depth-first walk over the folders below `root` (sorted, at most [`MAX_DEPTH`] deep, each real folder once,
/// skipping `lmdb` paths).
/// `visit` returns `true` for folders it takes (they are not descended into); unreadable folders, and symbolic
/// links to folders outside `root` (not followed), are rejects.
/// Stops early when `stop_after_first` and something was taken.
pub(crate) fn walk_dirs(
    root: &Path,
    stop_after_first: bool,
    visit: &mut dyn FnMut(&Path) -> bool,
) -> Vec<Reject> {
    let mut rejects = Vec::new();
    // Folders already seen through another path (symlinks): a link cycle is walked once.
    let mut seen = std::collections::HashSet::new();
    let mut stack = vec![(root.to_path_buf(), 0usize)];
    while let Some((dir, depth)) = stack.pop() {
        if !seen.insert(std::fs::canonicalize(&dir).unwrap_or_else(|_| dir.clone())) {
            continue;
        }
        if visit(&dir) {
            if stop_after_first {
                break;
            }
            continue;
        }
        if depth >= MAX_DEPTH {
            continue;
        }
        match std::fs::read_dir(&dir) {
            Ok(rd) => {
                let mut subs: Vec<PathBuf> = Vec::new();
                for p in rd.flatten().map(|e| e.path()) {
                    if !p.is_dir() || relative_key(&p, root).contains("lmdb") {
                        continue;
                    }
                    match link_outside(&p, root) {
                        Some(target) => rejects.push(Reject {
                            path: relative_key(&p, root),
                            reason: InputFileError::Outside(target).to_string(),
                        }),
                        None => subs.push(p),
                    }
                }
                subs.sort();
                stack.extend(subs.into_iter().rev().map(|d| (d, depth + 1)));
            }
            Err(e) => rejects.push(Reject {
                path: relative_key(&dir, root),
                reason: format!("unreadable folder: {e}"),
            }),
        }
    }
    rejects
}

/// Whether `name` is a dated folder `YYYY-MM-DD_HH-MM-SS`.
pub fn is_dated_folder(name: &str) -> bool {
    let b = name.as_bytes();
    b.len() == 19
        && b.iter().enumerate().all(|(i, c)| match i {
            4 | 7 | 13 | 16 => *c == b'-',
            10 => *c == b'_',
            _ => c.is_ascii_digit(),
        })
}

/// The task folder and dated folder of a trajectory folder `<task>/<dated>/raw/traj_group*/traj*`.
/// Without a dated folder (`<task>/raw/...`), the folder above `raw/` is the task.
pub fn task_and_date(traj: &Path) -> (Option<String>, Option<String>) {
    let above_raw = traj.parent().and_then(Path::parent).and_then(Path::parent);
    match above_raw {
        Some(d) if is_dated_folder(&name_of(d)) => (d.parent().map(name_of), Some(name_of(d))),
        Some(d) => (Some(name_of(d)), None),
        None => (None, None),
    }
}

/// The instruction of a `lang.txt`: its first line that does not contain "confidence" (trimmed, non-empty).
pub fn lang_instruction(text: &str) -> Option<String> {
    text.lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.contains("confidence"))
        .map(str::to_string)
}

/// One `images<k>/` view: its camera name and numbered `im_<t>.jpg` files in frame order.
struct View {
    camera: String,
    files: Vec<PathBuf>,
    /// A missing or repeated `im_<t>` number: the view is rejected with this reason.
    gap: Option<String>,
}

/// The views of a trajectory folder. A view folder that is a link leading outside the input is not read (a warning
/// names it); frame entries that are not regular files are listed, so that reading them rejects the view by name.
fn views(
    traj: &Path,
    root: &Path,
    key: &str,
    warnings: &mut Vec<Warning>,
) -> std::io::Result<Vec<View>> {
    let mut dirs: Vec<(u64, PathBuf)> = Vec::new();
    for p in std::fs::read_dir(traj)?.flatten().map(|e| e.path()) {
        let Some(k) = numbered(&name_of(&p), "images") else {
            continue;
        };
        if !p.is_dir() {
            continue;
        }
        match link_outside(&p, root) {
            Some(target) => warnings.push(Warning {
                path: format!("{key}/{}", name_of(&p)),
                message: InputFileError::Outside(target).to_string(),
            }),
            None => dirs.push((k, p)),
        }
    }
    dirs.sort();
    let mut out = Vec::new();
    for (_, dir) in dirs {
        let camera = name_of(&dir);
        let mut files: Vec<(u64, PathBuf)> = Vec::new();
        for p in std::fs::read_dir(&dir)?.flatten().map(|e| e.path()) {
            let name = name_of(&p);
            let Some(stem) = name
                .strip_suffix(".jpg")
                .or_else(|| name.strip_suffix(".jpeg"))
            else {
                continue;
            };
            match numbered(stem, "im_") {
                Some(t) => files.push((t, p)),
                _ => warnings.push(Warning {
                    path: format!("{key}/{camera}/{name}"),
                    message: "skipped: not an im_<t>.jpg frame".into(),
                }),
            }
        }
        files.sort();
        let numbers: Vec<u64> = files.iter().map(|(t, _)| *t).collect();
        let gap = sequence_gap(&numbers, &|i| name_of(&files[i].1));
        out.push(View {
            camera,
            files: files.into_iter().map(|(_, p)| p).collect(),
            gap,
        });
    }
    Ok(out)
}

/// Rows of a 2-d numeric array (or a list of vectors) as f32 vectors.
pub(crate) fn rows_f32(v: &Value, file: &Path, what: &str) -> Result<Vec<Vec<f32>>, String> {
    match v {
        Value::NdArray(a) if a.shape.len() == 2 => {
            let flat = a.to_f32_vec().map_err(|e| format!("{what}: {e}"))?;
            let k = a.shape[1];
            Ok(if k == 0 {
                vec![Vec::new(); a.shape[0]]
            } else {
                flat.chunks(k).map(<[f32]>::to_vec).collect()
            })
        }
        Value::NdArray(a) => Err(format!("{what} has shape {:?}, expected (T, k)", a.shape)),
        Value::List(items) | Value::Tuple(items) => items
            .iter()
            .enumerate()
            .map(|(t, x)| {
                avdc_pickle::vector_f32(x, file, &format!("{what}[{t}]")).map_err(|e| e.to_string())
            })
            .collect(),
        other => Err(format!("{what} is a {}, not an array", other.type_name())),
    }
}

/// A pickle that is there must be a regular file inside the input with some bytes (checked before the pickle
/// reader opens it: a FIFO would block it).
fn checked_pickle(file: &Path, root: &Path, path: &str) -> Result<(), Reject> {
    if std::fs::symlink_metadata(file).is_err() {
        return Ok(());
    }
    check_input_file(file, root).map(drop).map_err(|e| Reject {
        path: path.to_string(),
        reason: e.to_string(),
    })
}

/// `obs_dict.pkl` → `full_state` rows. `Ok(None)` when the file or key is absent (warned).
fn read_states(
    traj: &Path,
    root: &Path,
    key: &str,
    loaded: &mut Loaded,
) -> Result<Option<Vec<Vec<f32>>>, Reject> {
    let file = traj.join("obs_dict.pkl");
    let path = format!("{key}/obs_dict.pkl");
    checked_pickle(&file, root, &path)?;
    if !file.is_file() {
        loaded.warnings.push(Warning {
            path,
            message: "missing: the videos have no states".into(),
        });
        return Ok(None);
    }
    let v = avdc_pickle::load_file(&file).map_err(|e| Reject {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    match v.get("full_state") {
        Some(fs) => rows_f32(fs, &file, "full_state")
            .map(Some)
            .map_err(|reason| Reject { path, reason }),
        None => {
            loaded.warnings.push(Warning {
                path,
                message: "has no 'full_state' key: the videos have no states".into(),
            });
            Ok(None)
        }
    }
}

/// `policy_out.pkl` → one action vector per step. `Ok(None)` when the file is absent (warned).
fn read_actions(
    traj: &Path,
    root: &Path,
    key: &str,
    loaded: &mut Loaded,
) -> Result<Option<Vec<Vec<f32>>>, Reject> {
    let file = traj.join("policy_out.pkl");
    let path = format!("{key}/policy_out.pkl");
    checked_pickle(&file, root, &path)?;
    if !file.is_file() {
        loaded.warnings.push(Warning {
            path,
            message: "missing: the videos have no actions".into(),
        });
        return Ok(None);
    }
    let v = avdc_pickle::load_file(&file).map_err(|e| Reject {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    let reject = |reason: String| Reject {
        path: path.clone(),
        reason,
    };
    let steps = v
        .as_seq()
        .ok_or_else(|| reject(format!("top level is a {}, not a list", v.type_name())))?;
    // The converters' rule: `if isinstance(l[0], dict): l = [x['actions'] for x in l]`.
    let mut out = Vec::with_capacity(steps.len());
    for (t, s) in steps.iter().enumerate() {
        let a = match s {
            Value::Dict(_) => s
                .get("actions")
                .ok_or_else(|| reject(format!("step {t} has no 'actions' key")))?,
            other => other,
        };
        out.push(
            avdc_pickle::vector_f32(a, &file, &format!("step {t} actions"))
                .map_err(|e| reject(e.to_string()))?,
        );
    }
    Ok(Some(out))
}

/// The task text: `lang.txt` instruction, else the task folder with `_` → ` ` (warned).
fn task_text(
    traj: &Path,
    root: &Path,
    key: &str,
    task_folder: Option<&str>,
    loaded: &mut Loaded,
) -> (String, TextSource) {
    let file = traj.join("lang.txt");
    let why = match read_input_file(&file, root) {
        Ok(bytes) => match lang_instruction(&String::from_utf8_lossy(&bytes)) {
            Some(text) => return (text, TextSource::LangTxt),
            None => "lang.txt has no instruction line".to_string(),
        },
        Err(InputFileError::Io(e)) if e.kind() == std::io::ErrorKind::NotFound => {
            "missing lang.txt".to_string()
        }
        Err(e) => format!("unreadable lang.txt ({e})"),
    };
    let folder = task_folder.unwrap_or_default();
    let text = folder.replace('_', " ");
    loaded.warnings.push(Warning {
        path: format!("{key}/lang.txt"),
        message: format!("{why}: task text falls back to the folder name {folder:?} -> {text:?}"),
    });
    (text, TextSource::FolderName)
}

impl SourceReader for BridgeRawReader {
    fn name(&self) -> &'static str {
        "bridge_raw"
    }

    fn detect(&self, root: &Path) -> bool {
        let mut found = false;
        walk_dirs(root, true, &mut |d| {
            found = is_traj_dir(d);
            found
        });
        found
    }

    fn discover(&self, root: &Path) -> (Vec<Unit>, Vec<Reject>) {
        let mut units = Vec::new();
        let rejects = walk_dirs(root, false, &mut |d| {
            let take = is_traj_dir(d);
            if take {
                units.push(Unit {
                    key: relative_key(d, root),
                    path: d.to_path_buf(),
                    root: root.to_path_buf(),
                });
            }
            take
        });
        units.sort();
        (units, rejects)
    }

    fn load(&self, unit: &Unit) -> Loaded {
        let mut loaded = Loaded::default();
        let key = unit.key.clone();
        let views = match views(&unit.path, &unit.root, &key, &mut loaded.warnings) {
            Ok(v) => v,
            Err(e) => {
                loaded.rejects.push(Reject {
                    path: key,
                    reason: format!("unreadable trajectory folder: {e}"),
                });
                return loaded;
            }
        };
        let (views, empty): (Vec<View>, Vec<View>) =
            views.into_iter().partition(|v| !v.files.is_empty());
        if views.is_empty() {
            loaded.rejects.push(Reject {
                path: key,
                reason: "empty trajectory: no images<k>/im_<t>.jpg frames".into(),
            });
            return loaded;
        }
        for v in empty {
            loaded.rejects.push(Reject {
                path: format!("{key}/{}", v.camera),
                reason: "empty view: no frames".into(),
            });
        }
        let states = match read_states(&unit.path, &unit.root, &key, &mut loaded) {
            Ok(s) => s,
            Err(r) => {
                loaded.rejects.push(r);
                return loaded;
            }
        };
        let actions = match read_actions(&unit.path, &unit.root, &key, &mut loaded) {
            Ok(a) => a,
            Err(r) => {
                loaded.rejects.push(r);
                return loaded;
            }
        };
        let (task_folder, dated) = task_and_date(&unit.path);
        let (task, text_source) = task_text(
            &unit.path,
            &unit.root,
            &key,
            task_folder.as_deref(),
            &mut loaded,
        );
        let latency_shift = dated
            .as_deref()
            .is_some_and(|d| &d[..10] < LATENCY_FIXED_FROM);
        let n0 = views[0].files.len();
        if let Some(s) = &states
            && s.len() != n0
        {
            loaded.warnings.push(Warning {
                path: format!("{key}/obs_dict.pkl"),
                message: format!(
                    "full_state has {} rows but {} has {n0} frames",
                    s.len(),
                    views[0].camera
                ),
            });
        }
        if let Some(a) = &actions
            && a.len() + 1 != n0
        {
            loaded.warnings.push(Warning {
                path: format!("{key}/policy_out.pkl"),
                message: format!(
                    "{} actions for {n0} frames of {} (expected frames - 1)",
                    a.len(),
                    views[0].camera
                ),
            });
        }
        for v in &views {
            if v.files.len() != n0 {
                loaded.warnings.push(Warning {
                    path: format!("{key}/{}", v.camera),
                    message: format!("{} frames, but {} has {n0}", v.files.len(), views[0].camera),
                });
            }
            if let Some(why) = &v.gap {
                loaded.rejects.push(Reject {
                    path: format!("{key}/{}", v.camera),
                    reason: why.clone(),
                });
                continue;
            }
            let mut frames = Vec::with_capacity(v.files.len());
            let mut names = Vec::with_capacity(v.files.len());
            let mut failed = None;
            for f in &v.files {
                match read_input_file(f, &unit.root) {
                    Ok(b) => frames.push(Frame::Encoded(b)),
                    Err(e) => {
                        failed = Some(Reject {
                            path: format!("{key}/{}/{}", v.camera, name_of(f)),
                            reason: format!("unreadable frame: {e}"),
                        });
                        break;
                    }
                }
                names.push(name_of(f));
            }
            if let Some(r) = failed {
                loaded.rejects.push(r);
                continue;
            }
            let view_key = format!("{key}/{}", v.camera);
            loaded.videos.push(VideoRecord {
                video_id: view_key.clone(),
                episode_id: key.clone(),
                source: "bridge_raw".into(),
                source_path: view_key,
                task: task.clone(),
                text_source,
                camera: v.camera.clone(),
                // Bridge is recorded at 5 Hz (docs/formats.md#bridge-raw).
                fps: Some(5.0),
                frames,
                actions: actions.clone(),
                states: states.clone(),
                extra: Some(serde_json::json!({
                    "frame_files": names,
                    "dated_folder": dated,
                    "latency_shift": latency_shift,
                })),
            });
        }
        loaded
    }
}
