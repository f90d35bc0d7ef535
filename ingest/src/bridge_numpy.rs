//! Reader `bridge_numpy`: the `out.npy` files of BridgeData's `bridgedata_raw_to_numpy.py` converter.
//!
//! Layout (`docs/formats.md#bridge-numpy`): `<task>/{train,val}/out.npy`, each an object `.npy` (`descr '|O'`) whose
//! payload is a
//! protocol-3 pickle of a list of trajectory dicts `{observations, next_observations, actions, terminals,
//! language}`. Both train and val are read, as AVDC's `SequentialDatasetNp` does. One file is one unit; each
//! trajectory gives one video per `images<k>` key of its observations:
//!
//! - frames: `observations[t]['images<k>']`, uint8 (H, W, 3) arrays → [`Frame::Rgb8`];
//! - text: the first non-empty `language` entry ([`TextSource::Instruction`]), else the task folder (the path
//!   component before `train/`/`val/`) with `_` → ` ` ([`TextSource::FolderName`]) and a warning;
//! - states: `observations[t]['state']`; actions: `actions[t]` (f64 → f32).
//!
//! `next_observations` is not read: its frames are the same objects as `observations[t+1]` (the pickle refers
//! back through its memo), so the pickle VM shares their payloads and nothing is decoded twice. The converter
//! already applied the latency shift for data dated before 2021-07-23 (8 instead of 9 steps in the sample).

use std::path::Path;

use avdc_datasets::{Frame, TextSource, VideoRecord};
use avdc_pickle::{DtypeKind, Value};

use crate::bridge_raw::{numbered, walk_dirs};
use crate::source::relative_key;
use crate::source::{Loaded, Reject, SourceReader, Unit, Warning};

/// The `bridge_numpy` reader.
#[derive(Debug, Clone, Default)]
pub struct BridgeNumpyReader;

/// An entry named `out.npy` that is not a folder. FIFOs, device links and empty files are included, so that
/// loading rejects them by name ([`crate::input_files::check_input_file`]) instead of skipping them.
fn is_out_npy(p: &Path) -> bool {
    p.file_name().is_some_and(|n| n == "out.npy")
        && std::fs::symlink_metadata(p).is_ok()
        && !p.is_dir()
}

/// `out.npy` files directly inside `dir`.
fn npy_in(dir: &Path) -> Option<std::path::PathBuf> {
    let p = dir.join("out.npy");
    is_out_npy(&p).then_some(p)
}

/// The value itself (an `actions` entry is the vector).
fn itself(v: &Value) -> Option<&Value> {
    Some(v)
}

/// One frame from an observation's image array.
fn frame_of(v: &Value) -> Result<Frame, String> {
    let a = v
        .as_ndarray()
        .ok_or_else(|| format!("is a {}, not an ndarray", v.type_name()))?;
    if a.dtype.kind != DtypeKind::UInt
        || a.dtype.itemsize != 1
        || a.shape.len() != 3
        || a.shape[2] != 3
    {
        return Err(format!(
            "is a {} array of shape {:?}, expected uint8 (H, W, 3)",
            a.dtype.typestr(),
            a.shape
        ));
    }
    let (h, w) = (a.shape[0], a.shape[1]);
    let (Ok(height), Ok(width)) = (u32::try_from(h), u32::try_from(w)) else {
        return Err(format!("has an absurd size {w}x{h}"));
    };
    let data = a.as_u8().map_err(|e| e.to_string())?.to_vec();
    Ok(Frame::Rgb8 {
        width,
        height,
        data,
    })
}

fn vectors(
    items: &[Value],
    file: &Path,
    what: &str,
    pick: impl Fn(&Value) -> Option<&Value>,
) -> Result<Vec<Vec<f32>>, String> {
    items
        .iter()
        .enumerate()
        .map(|(t, x)| {
            let v = pick(x).ok_or_else(|| format!("{what}[{t}] is missing"))?;
            avdc_pickle::vector_f32(v, file, &format!("{what}[{t}]")).map_err(|e| e.to_string())
        })
        .collect()
}

impl BridgeNumpyReader {
    /// Turns trajectory `i` of the file into videos (or rejects).
    fn trajectory(
        &self,
        unit: &Unit,
        i: usize,
        traj: &Value,
        task_folder: &str,
        split: &str,
        loaded: &mut Loaded,
    ) {
        let key = &unit.key;
        let ep = format!("{key}#{i}");
        let reject = |loaded: &mut Loaded, reason: String| {
            loaded.rejects.push(Reject {
                path: ep.clone(),
                reason,
            })
        };
        let Some(obs) = traj.get("observations").and_then(Value::as_seq) else {
            return reject(loaded, "trajectory has no 'observations' list".into());
        };
        let Some(first) = obs.first() else {
            return reject(loaded, "empty trajectory: 'observations' is empty".into());
        };
        let mut views: Vec<(u64, String)> = first
            .as_dict()
            .map(|d| {
                d.iter()
                    .filter_map(|(k, _)| k.as_str())
                    .filter_map(|k| Some((numbered(k, "images")?, k.to_string())))
                    .collect()
            })
            .unwrap_or_default();
        views.sort();
        if views.is_empty() {
            return reject(
                loaded,
                "empty trajectory: observations[0] has no images<k> key".into(),
            );
        }
        let states = match vectors(obs, &unit.path, "observations", |o| o.get("state")) {
            Ok(s) => Some(s),
            Err(e) if obs.iter().all(|o| o.get("state").is_none()) => {
                loaded.warnings.push(Warning {
                    path: ep.clone(),
                    message: format!("no states: {e}"),
                });
                None
            }
            Err(e) => return reject(loaded, e),
        };
        let actions = match traj.get("actions").and_then(Value::as_seq) {
            Some(a) => match vectors(a, &unit.path, "actions", itself) {
                Ok(v) => Some(v),
                Err(e) => return reject(loaded, e),
            },
            None => {
                loaded.warnings.push(Warning {
                    path: ep.clone(),
                    message: "no 'actions' list".into(),
                });
                None
            }
        };
        let language = traj.get("language").and_then(Value::as_seq).and_then(|l| {
            l.iter()
                .filter_map(Value::as_str)
                .map(str::trim)
                .find(|s| !s.is_empty())
                .map(str::to_string)
        });
        let (task, text_source) = match language {
            Some(t) => (t, TextSource::Instruction),
            None => {
                let text = task_folder.replace('_', " ");
                loaded.warnings.push(Warning {
                    path: ep.clone(),
                    message: format!("no 'language' instruction: task text falls back to the folder name {text:?}"),
                });
                (text, TextSource::FolderName)
            }
        };
        for (_, view) in views {
            let mut frames = Vec::with_capacity(obs.len());
            let mut bad = None;
            for (t, o) in obs.iter().enumerate() {
                match o
                    .get(&view)
                    .ok_or_else(|| "is missing".to_string())
                    .and_then(frame_of)
                {
                    Ok(f) => frames.push(f),
                    Err(e) => {
                        bad = Some(format!("observations[{t}]['{view}'] {e}"));
                        break;
                    }
                }
            }
            if let Some(reason) = bad {
                loaded.rejects.push(Reject {
                    path: format!("{ep}/{view}"),
                    reason,
                });
                continue;
            }
            loaded.videos.push(VideoRecord {
                video_id: format!("{ep}/{view}"),
                episode_id: ep.clone(),
                source: "bridge_numpy".into(),
                source_path: key.clone(),
                task: task.clone(),
                text_source,
                camera: view,
                fps: Some(5.0),
                frames,
                actions: actions.clone(),
                states: states.clone(),
                extra: Some(serde_json::json!({ "trajectory_index": i, "split": split })),
            });
        }
    }
}

impl SourceReader for BridgeNumpyReader {
    fn name(&self) -> &'static str {
        "bridge_numpy"
    }

    fn detect(&self, root: &Path) -> bool {
        if is_out_npy(root) {
            return true;
        }
        let mut found = false;
        walk_dirs(root, true, &mut |d| {
            found = npy_in(d).is_some();
            found
        });
        found
    }

    fn discover(&self, root: &Path) -> (Vec<Unit>, Vec<Reject>) {
        if is_out_npy(root) {
            let key = root
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let parent = root.parent().unwrap_or(root).to_path_buf();
            return (
                vec![Unit {
                    key,
                    path: root.to_path_buf(),
                    root: parent,
                }],
                Vec::new(),
            );
        }
        let mut units = Vec::new();
        // A folder holding out.npy may also hold sub-folders (unusual), so keep descending.
        let rejects = walk_dirs(root, false, &mut |d| {
            if let Some(p) = npy_in(d) {
                units.push(Unit {
                    key: relative_key(&p, root),
                    path: p,
                    root: root.to_path_buf(),
                });
            }
            false
        });
        units.sort();
        (units, rejects)
    }

    fn load(&self, unit: &Unit) -> Loaded {
        let mut loaded = Loaded::default();
        if let Err(e) = crate::input_files::check_input_file(&unit.path, &unit.root) {
            loaded.rejects.push(Reject {
                path: unit.key.clone(),
                reason: e.to_string(),
            });
            return loaded;
        }
        let value = match avdc_pickle::load_npy_file(&unit.path) {
            Ok(v) => v,
            Err(e) => {
                loaded.rejects.push(Reject {
                    path: unit.key.clone(),
                    reason: e.to_string(),
                });
                return loaded;
            }
        };
        let trajs = match value.as_ndarray().and_then(|a| a.objects()) {
            Some(t) => t,
            None => {
                loaded.rejects.push(Reject {
                    path: unit.key.clone(),
                    reason: format!(
                        "{}: not an object array of trajectory dicts",
                        unit.path.display()
                    ),
                });
                return loaded;
            }
        };
        if trajs.is_empty() {
            loaded.rejects.push(Reject {
                path: unit.key.clone(),
                reason: "empty: the file holds no trajectories".into(),
            });
            return loaded;
        }
        // <task>/<split>/out.npy: AVDC's `split('/')[-3]`.
        let split_dir = unit.path.parent();
        let split = split_dir
            .and_then(Path::file_name)
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let task_folder = split_dir
            .and_then(Path::parent)
            .and_then(Path::file_name)
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        for (i, t) in trajs.iter().enumerate() {
            self.trajectory(unit, i, t, &task_folder, &split, &mut loaded);
        }
        loaded
    }
}
