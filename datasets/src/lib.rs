//! The avdc dataset format and everything that reads it.
//!
//! A dataset is a folder of Arrow IPC **file** shards (memory-mappable, O(1) random access through the footer),
//! one row per video, plus `manifest.json`, `stats.json` and a `README.md` dataset card. The schema is defined
//! once, in [`schema`], and both the writer (driven by `avdc-ingest`) and every reader use it.
#![deny(missing_docs)]

pub mod record;

pub use record::{Frame, TextSource, VideoRecord};
