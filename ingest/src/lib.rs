//! `avdc-ingest`: turn demonstration data into verified avdc shards.
//!
//! Each source format is a [`source::SourceReader`]; the pipeline discovers units, loads them in parallel and
//! hands the videos, in a deterministic order, to the shard writer of `avdc-datasets`.
#![deny(missing_docs)]

pub mod source;
