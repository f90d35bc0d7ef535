//! The reader interface: how a source format is discovered and loaded.
//!
//! Ingest is two-phase so that it can run in parallel, resume and split across a job array deterministically:
//! [`SourceReader::discover`] lists cheap [`Unit`]s (a trajectory folder, an `out.npy`, a tfrecord shard, a video
//! file) in a stable order; [`SourceReader::load`] turns one unit into its videos. A unit may hold many videos
//! (an `out.npy` holds trajectories × views) and some of them may be rejected while the rest are kept.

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

/// Rejects and warnings are the manifest's own types, so that what a reader reports is what the manifest lists.
pub use avdc_datasets::manifest::{Reject, Warning};

/// What loading one unit produced.
#[derive(Debug, Default)]
pub struct Loaded {
    /// The videos, in a stable order within the unit.
    pub videos: Vec<VideoRecord>,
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
