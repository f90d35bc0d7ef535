//! The integration tests of `avdc-datasets` as one test binary: each module below was a binary of its own, and
//! one binary links the crate and its dependencies once instead of once per file (the cold test build).

mod loader;
mod loader_inspect;
mod loader_last_batch;
mod loader_real;
mod loader_resume;
mod loader_split;
mod loader_support;
mod sampler;
mod shard_format;
mod transform;
mod verify_decodes;
