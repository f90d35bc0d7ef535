//! Reader `ithor`: AVDC's iTHOR frame folders.
//!
//! `**/thor_dataset/<Object>/<seq>/frames/<n>.png` (`SequentialNavDataset`); text = object folder verbatim, one
//! view (camera `default`), no actions.
//!
//! Why a module per reader, like every other format: the iTHOR and Meta-World layouts are read by separate readers
//! with their own meaning of the folder names; what they share, AVDC's folder walk and numbered-PNG frames, is in
//! `avdc_layout.rs`.

use std::path::Path;

use avdc_datasets::{TextSource, VideoRecord};

use crate::avdc_layout::{dirs_at_depth, find_named_dirs, has_named_dir, name_of, read_frames};
use crate::source::{Loaded, Reject, SourceReader, Unit, relative_key};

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
