//! The integration tests of `avdc-pickle` as one test binary: each module below was a binary of its own, and
//! one binary links the crate and its dependencies once instead of once per file (the cold test build).

mod action_pkl;
mod bridge_pickles;
mod common;
mod hostile;
mod npy;
mod torch_checkpoint;
