//! The avdc command-line tools. Each binary in `src/bin/` only parses its arguments and calls a module here
//! whose `run` returns the exit code, so the binaries stay thin and the logic is testable.
//!
//! Exit codes are shared by every tool ([`exit`]): 0 done, 1 error, 2 usage, 3 locked by another run,
//! 4 finished but something was rejected (ingest) or found wrong (verify).
#![deny(missing_docs)]

pub mod ablate_cmd;
pub mod bench;
pub mod cli;
pub mod data_cmd;
pub mod demo;
pub mod eval_cmd;
pub mod exit;
pub mod finetune_cmd;
pub mod ingest_cmd;
pub mod sample_cmd;
pub mod train_cmd;
