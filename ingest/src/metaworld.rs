//! Reader `metaworld`: AVDC's Meta-World frame folders.
//!
//! `**/metaworld_dataset/<task>/<camera>/<seq>/<n>.png`, as AVDC's `SequentialDatasetv2` globs it; text = task
//! folder with `-` → ` `, camera = camera folder, actions from `action.pkl` beside the frames (list 0 of the pickled
//! list of episodes, which is this video's in AVDC's sample and the only one in the generated sets).
//!
//! Why a module per reader, like every other format: the Meta-World and iTHOR layouts are read by separate
//! readers with their own meaning of the folder names (and only Meta-World has actions); what they share, AVDC's
//! folder walk and numbered-PNG frames, is in `avdc_layout.rs`.

use std::path::Path;

use avdc_datasets::{TextSource, VideoRecord};

use crate::avdc_layout::{dirs_at_depth, find_named_dirs, has_named_dir, name_of, read_frames};
use crate::input_files::check_input_file;
use crate::source::{Loaded, Reject, SourceReader, Unit, Warning, relative_key};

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
