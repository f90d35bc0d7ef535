//! The integration tests of `avdc` as one test binary: each module below was a binary of its own, and
//! one binary links the crate and its dependencies once instead of once per file (the cold test build).

mod eval_reports;
mod eval_sample_ablate_demo;
mod import_avdc;
mod ingest_bad_input;
mod ingest_cli;
mod ingest_support;
mod train_disk_full;
mod train_runs;
mod train_support;
