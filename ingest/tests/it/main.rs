//! The integration tests of `avdc-ingest` as one test binary: each module below was a binary of its own, and
//! one binary links the crate and its dependencies once instead of once per file (the cold test build).

mod avdc_pipeline;
mod bridge_common;
mod bridge_numpy;
mod bridge_pipeline;
mod bridge_raw;
mod frame_origin;
mod lerobot;
mod rlds_bad_input;
mod rlds_common;
mod rlds_legacy;
mod rlds_pipeline;
mod rlds_roundtrip;
mod videos;
mod videos_pipeline;
mod videos_support;
mod videos_verify;
