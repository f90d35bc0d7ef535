//! Run folders and the checkpoint store for avdc training runs.
//!
//! Why a crate of its own: the original AVDC trainer overwrites `model-N.pt` in place, has no lock and resumes
//! without RNG or data position, so a preempted or doubly-started run can corrupt itself. Everything that touches
//! a run folder on disk lives here and follows three rules:
//!
//! 1. **Nothing is ever half-written under its final name**: files go to a temporary name, are fsynced and renamed
//!    ([`atomic`]); a checkpoint is a folder written under a temporary name and renamed whole, then `latest` is
//!    replaced atomically ([`store`]).
//! 2. **One writer per run**: an advisory lock on `DIR/lock` ([`lock`]) held for the whole life of a training
//!    process; the kernel drops it when the process dies, so a stale lock from a killed run is taken over.
//! 3. **Verify on load**: every checkpoint lists the sha256 of its files in `state.json`; a damaged newest
//!    checkpoint is reported and the previous valid one is used.
//!
//! Tensor payloads are safetensors files written by [`tensors`] with a deterministic layout, so the same state
//! always produces byte-identical files.
#![deny(missing_docs)]

pub mod atomic;
pub mod lock;
pub mod store;
pub mod tensors;

pub use lock::{LockError, LockHolder, RunLock};
pub use store::{CheckpointInfo, CheckpointStore, LoadedCheckpoint, Retention, StoreError};
pub use tensors::{FileTensor, TensorError, TensorFile};
