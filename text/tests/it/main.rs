//! The integration tests of `avdc-text` as one test binary: each module below was a binary of its own, and
//! one binary links the crate and its dependencies once instead of once per file (the cold test build).

mod cache;
mod common;
mod golden_clip;
mod golden_t5;
mod golden_tokenizer;
mod t5_gated_reference;
