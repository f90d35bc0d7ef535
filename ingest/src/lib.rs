//! `avdc-ingest`: turn demonstration data into verified avdc shards.
//!
//! Each source format is a [`source::SourceReader`]; the pipeline discovers units, loads them in parallel and
//! hands the videos, in a deterministic order, to the shard writer of `avdc-datasets`.
#![deny(missing_docs)]

pub mod avdc_layout;
pub mod bench;
pub mod bridge_numpy;
pub mod bridge_raw;
pub mod captions;
pub mod frames;
pub mod input_files;
pub mod ithor;
pub mod lerobot;
pub mod metaworld;
pub mod pipeline;
pub mod registry;
pub mod rlds;
pub mod source;
pub mod video;
pub mod videos;
