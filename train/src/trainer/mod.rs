//! The trainer: the run config, the training loop, its checkpoints, milestones and metrics. What runs on a
//! trained model (evaluation, sampling, ablations, imports, benchmarks) lives beside it in the crate root.
//!
//! `docs/reference.md#trainer` (AVDC's `Trainer`, goal_diffusion.py:696-953) for the constants; the parts the
//! original lacks —
//! exact resume (RNG and data position), atomic checkpoints, a run lock, time budgets, signal handling, a
//! held-out split — are documented where they live.

pub mod config;
pub mod data;
pub mod metrics;
pub mod milestone;
pub mod progress;
pub mod run;
pub mod signals;
pub mod state;
pub mod step;
pub mod text;

use std::path::PathBuf;

pub use config::{RunConfig, RunConfigError};
pub use run::{StopReason, TrainOptions, TrainOutcome, train};
pub use signals::StopFlag;

/// Why training (or evaluation/sampling) failed. Each variant names the run, file, step or key at fault.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Another process holds the run (exit code 3).
    #[error(transparent)]
    Locked(#[from] avdc_checkpoints::LockError),
    /// The run exists and `--resume` was not given.
    #[error("run {0} already exists: pass --resume to continue it, or choose another --run folder")]
    RunExists(PathBuf),
    /// A new run needs a preset.
    #[error("run {0} does not exist yet: pass --config FILE (a preset from configs/) to start it")]
    NoConfig(PathBuf),
    /// The config is invalid.
    #[error(transparent)]
    Config(#[from] RunConfigError),
    /// The model config is invalid.
    #[error(transparent)]
    Model(#[from] crate::model::ConfigError),
    /// The dataset cannot be opened.
    #[error("dataset {path}: {source}")]
    Data {
        /// The dataset folder.
        path: PathBuf,
        /// The reason.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The dataset's shards do not match its manifest (missing, truncated, rewritten, corrupt): nothing is
    /// trained or evaluated on it.
    #[error(
        "dataset {path} is damaged: {}; run `avdc-data verify {}` for the full report",
        problems.join("; "),
        path.display()
    )]
    DamagedData {
        /// The dataset folder.
        path: PathBuf,
        /// One message per damaged shard, naming it.
        problems: Vec<String>,
    },
    /// A command-line value is out of its valid range (exit code 2).
    #[error("{flag}: {reason}")]
    Usage {
        /// The flag, as typed (`--steps`).
        flag: &'static str,
        /// What is wrong and the valid range.
        reason: String,
    },
    /// The loader failed.
    #[error(transparent)]
    Loader(#[from] avdc_datasets::loader::LoaderError),
    /// The loader stopped producing batches (it cycles forever unless configured with epochs).
    #[error("the data loader ended unexpectedly")]
    LoaderEnded,
    /// The text encoder could not be built, or text encoding failed.
    #[error(transparent)]
    Text(#[from] avdc_text::TextError),
    /// Diffusion failed.
    #[error(transparent)]
    Diffusion(#[from] crate::diffusion::DiffusionError),
    /// The optimizer failed.
    #[error(transparent)]
    Optim(#[from] crate::optim::OptimError),
    /// The EMA failed.
    #[error(transparent)]
    Ema(#[from] crate::ema::EmaError),
    /// Saving or restoring state failed.
    #[error(transparent)]
    State(#[from] state::StateError),
    /// The checkpoint store failed (existing checkpoints are untouched).
    #[error(transparent)]
    Store(#[from] avdc_checkpoints::StoreError),
    /// `--resume` would continue on other videos or another text encoder than the checkpoints were trained with.
    #[error("cannot resume run {}: {what}", run.display())]
    ResumeMismatch {
        /// The run folder.
        run: PathBuf,
        /// What differs, and what to do.
        what: String,
    },
    /// A checkpoint's state.json does not fit.
    #[error("checkpoint {path}: {reason}")]
    BadState {
        /// The checkpoint folder.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The loss became NaN or infinite.
    #[error(
        "loss is {value} at step {step}: training stopped; the last good checkpoint is {}",
        last_checkpoint.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "none (no checkpoint was written yet)".into())
    )]
    NonFinite {
        /// The step whose loss was not finite.
        step: u64,
        /// The loss.
        value: f32,
        /// The newest checkpoint, kept as it was.
        last_checkpoint: Option<PathBuf>,
    },
    /// A file could not be written or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The backend could not read a tensor back.
    #[error("backend: {0}")]
    Backend(String),
}

/// Writes `bytes` to `path` atomically (a temporary name, then a rename), the error naming the file.
pub fn write_file(path: &std::path::Path, bytes: &[u8]) -> Result<(), TrainError> {
    avdc_checkpoints::atomic::write_atomic(path, bytes).map_err(|source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// The first 16 hex digits of a digest, for messages and tables.
pub fn short_digest(digest: &str) -> &str {
    &digest[..16.min(digest.len())]
}
