//! The avdc dataset format and everything that reads it.
//!
//! A dataset is a folder of Arrow IPC **file** shards (memory-mappable, O(1) random access through the footer),
//! one row per video, plus `manifest.json`, `stats.json` and a `README.md` dataset card. The schema is defined
//! once, in [`schema`], and both the writer (driven by `avdc-ingest`) and every reader use it; [`shard`] holds the
//! writer, the single-file reader and the [`Dataset`] view the dataloader builds on; [`codec`] holds the one
//! decoder and encoder every tool uses for frames.
#![deny(missing_docs)]

pub mod codec;
pub mod dataset;
pub mod integrity;
pub mod loader;
pub mod manifest;
pub mod record;
pub mod sampler;
pub mod schema;
pub mod shard;
pub mod transform;

pub use codec::CodecError;
pub use manifest::{Manifest, Reject, ShardEntry, Stats, Warning};
pub use record::{Frame, TextSource, VideoRecord};
pub use schema::{Codec, SchemaError};
pub use shard::{
    Dataset, FrameBytes, RowView, ShardError, ShardReader, ShardWriter, ShardWriterOptions,
    VideoMeta,
};
