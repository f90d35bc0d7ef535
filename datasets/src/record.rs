//! One video as it travels from a reader to the shard writer.
//!
//! Every reader in `avdc-ingest` (Meta-World, iTHOR, Bridge raw/numpy, RLDS, video files, LeRobot) produces
//! [`VideoRecord`]s; the writer in [`crate::shard`] turns them into rows of the one shard schema
//! ([`crate::schema`]). Keeping this type here, beside the schema, means a new column is added in one place.

use serde::{Deserialize, Serialize};

/// How a frame arrives from its source.
///
/// Readers hand over encoded bytes untouched when the source stores PNG/JPEG, so that the default ingest keeps
/// the source's pixels byte for byte (no re-encode); decoded pixels (numpy arrays, video decoders) arrive as RGB8.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Frame {
    /// An encoded image file as read from disk or from a record (PNG or JPEG bytes).
    Encoded(Vec<u8>),
    /// Decoded pixels, row-major RGB8, `data.len() == width * height * 3`.
    Rgb8 {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// `height * width * 3` bytes, row-major, channel last.
        data: Vec<u8>,
    },
}

/// Where a video's task text came from (stored in the `text_source` column).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TextSource {
    /// An instruction stored with the data (RLDS `language_instruction`, Bridge numpy `language`).
    Instruction,
    /// The first non-"confidence" line of a Bridge raw `lang.txt`.
    LangTxt,
    /// A folder name, as AVDC derives it (`-`/`_` replaced by spaces, or verbatim for iTHOR).
    FolderName,
    /// A caption from a captions file (human videos).
    Caption,
    /// The task table of a LeRobot dataset.
    Tasks,
}

impl TextSource {
    /// The string stored in the shard.
    pub fn as_str(self) -> &'static str {
        match self {
            TextSource::Instruction => "instruction",
            TextSource::LangTxt => "lang.txt",
            TextSource::FolderName => "folder_name",
            TextSource::Caption => "caption",
            TextSource::Tasks => "tasks",
        }
    }

    /// Parses the stored string back.
    pub fn parse(s: &str) -> Option<TextSource> {
        Some(match s {
            "instruction" => TextSource::Instruction,
            "lang.txt" => TextSource::LangTxt,
            "folder_name" => TextSource::FolderName,
            "caption" => TextSource::Caption,
            "tasks" => TextSource::Tasks,
            _ => return None,
        })
    }
}

/// One camera view of one episode: the unit of a shard row.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoRecord {
    /// Stable identifier, unique in a dataset and the same on every re-ingest of the same input
    /// (derived from the source path relative to the input root and the camera).
    pub video_id: String,
    /// Identifier of the episode this view belongs to (views of one episode share it).
    pub episode_id: String,
    /// Reader name (`metaworld`, `ithor`, `bridge_raw`, `bridge_numpy`, `rlds`, `videos`, `frames`, `lerobot`).
    pub source: String,
    /// The folder or file the frames came from (relative to the input root when possible).
    pub source_path: String,
    /// Task text used for conditioning.
    pub task: String,
    /// Where `task` came from.
    pub text_source: TextSource,
    /// Camera / view name (`corner`, `images0`, `image_0`, `observation.images.cam_high`, ...).
    pub camera: String,
    /// Frames per second, when the source knows it.
    pub fps: Option<f32>,
    /// The frames in temporal order.
    pub frames: Vec<Frame>,
    /// Per-step action vectors, when the source has them.
    pub actions: Option<Vec<Vec<f32>>>,
    /// Per-step state vectors, when the source has them.
    pub states: Option<Vec<Vec<f32>>>,
    /// Source-specific extras kept as JSON (original codec and size of a video file, clip window, ...).
    pub extra: Option<serde_json::Value>,
}
