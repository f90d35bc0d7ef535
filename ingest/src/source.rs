//! The reader interface: how a source format is discovered and loaded.
//!
//! Ingest is two-phase so that it can run in parallel, resume and split across a job array deterministically:
//! [`SourceReader::discover`] lists cheap [`Unit`]s (a trajectory folder, an `out.npy`, a tfrecord shard, a video
//! file) in a stable order; [`SourceReader::load`] turns one unit into its videos. A unit may hold many videos
//! (an `out.npy` holds trajectories × views) and some of them may be rejected while the rest are kept.
//!
//! A loaded video also says where its frame bytes come from ([`FrameOrigin`]): bytes read from the input must be
//! decoded once by the pipeline to prove they are valid, while frames a video reader has just encoded from pixels
//! it decoded itself are valid by construction and are only checked against the CRC-32C recorded when they were
//! encoded (a full re-decode of every frame cost more than the whole video decode).

use std::path::{Path, PathBuf};

use avdc_datasets::VideoRecord;

/// One independently loadable piece of input.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Unit {
    /// Sort key: units are processed and written in this order (normally the path relative to the root).
    pub key: String,
    /// The file or folder to load.
    pub path: PathBuf,
    /// The input root the unit was found under (ids and `source_path` are made relative to it).
    pub root: PathBuf,
}

/// `path` relative to `root`, with `/` separators (the path itself when it is not below `root`): the usual
/// [`Unit::key`].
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

/// Rejects and warnings are the manifest's own types, so that what a reader reports is what the manifest lists.
pub use avdc_datasets::manifest::{Reject, Warning};

/// Where the frame bytes of a loaded video come from; decides how the pipeline verifies them.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum FrameOrigin {
    /// Bytes taken from the input (image files, tfrecord features, numpy arrays): the pipeline decodes every
    /// frame once to prove it is valid.
    #[default]
    Source,
    /// Encoded by this crate from pixels it decoded itself (the video readers): valid by construction, so the
    /// pipeline checks each frame's header and its CRC-32C against the one recorded at encode time instead of
    /// decoding it again.
    Encoded {
        /// CRC-32C (Castagnoli) of each frame's stored bytes, in frame order.
        crc32c: Vec<u32>,
    },
}

/// What loading one unit produced.
#[derive(Debug, Default)]
pub struct Loaded {
    /// The videos, in a stable order within the unit.
    pub videos: Vec<VideoRecord>,
    /// `origins[i]` is the origin of `videos[i]`; videos past its end (readers that push to `videos` directly)
    /// are [`FrameOrigin::Source`]. Use [`Loaded::push_encoded`] and [`Loaded::origin`] rather than indexing.
    pub origins: Vec<FrameOrigin>,
    /// Videos (or the whole unit) that were rejected.
    pub rejects: Vec<Reject>,
    /// Non-fatal notes.
    pub warnings: Vec<Warning>,
}

/// A source format.
pub trait SourceReader: Send + Sync {
    /// Reader name, stored in the `source` column (`metaworld`, `bridge_raw`, ...).
    fn name(&self) -> &'static str;
    /// Whether `root` looks like this format (used for auto-detection).
    fn detect(&self, root: &Path) -> bool;
    /// Lists the units under `root`, sorted by key. Unreadable folders are reported as rejects.
    fn discover(&self, root: &Path) -> (Vec<Unit>, Vec<Reject>);
    /// Loads one unit.
    fn load(&self, unit: &Unit) -> Loaded;
}

impl Loaded {
    /// Adds a video whose frames this crate encoded from decoded pixels, with the CRC-32C of each frame.
    pub fn push_encoded(&mut self, video: VideoRecord, crc32c: Vec<u32>) {
        self.origins.resize(self.videos.len(), FrameOrigin::Source);
        self.origins.push(FrameOrigin::Encoded { crc32c });
        self.videos.push(video);
    }

    /// The origin of `videos[i]`.
    pub fn origin(&self, i: usize) -> &FrameOrigin {
        const SOURCE: FrameOrigin = FrameOrigin::Source;
        self.origins.get(i).unwrap_or(&SOURCE)
    }
}
