//! The run's data: the training loader (held-out videos excluded) and the fixed evaluation clips.
//!
//! Held-out split: with `data.holdout_every = k > 0`, video `i` (in the dataset's global order, which is the
//! sorted order ingest writes) is held out when `i % k == k − 1`. The split depends only on the dataset and `k`,
//! so every tool (trainer milestones, `avdc-eval`, `avdc-ablate`) sees the same one.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use avdc_datasets::integrity::CheckReport;
use avdc_datasets::loader::{Batch, BatchBuilder, Cursor, LastBatch, Loader, LoaderConfig};
use avdc_datasets::{Dataset, Manifest, ShardError};

use super::TrainError;
use super::config::RunConfig;

/// The file in a run folder that caches each shard's checksum result by size and modification time.
pub const DATASET_CHECKS_FILE: &str = "dataset-checks.json";

/// Threads that hash a run's shards: the loader's own count (`data.threads`), at least 2.
pub fn hash_threads(cfg: &RunConfig) -> usize {
    cfg.data.threads.max(2)
}

/// Opens the dataset at `path` for training or evaluation, trusting nothing in it: every shard's size and
/// sha256 are checked against the manifest first ([`avdc_datasets::integrity::check_shards`], on `threads`
/// threads, cached in `cache` by size and modification time so a resume re-hashes only what changed), and a
/// damaged dataset is refused naming every damaged shard and pointing at `avdc-data verify`.
pub fn open_dataset(
    path: &Path,
    cache: Option<&Path>,
    threads: usize,
) -> Result<(Dataset, CheckReport), TrainError> {
    let data_err = |source: ShardError| TrainError::Data {
        path: path.to_path_buf(),
        source: Box::new(source),
    };
    let manifest = Manifest::read(path).map_err(|e| data_err(e.into()))?;
    let report = avdc_datasets::integrity::check_shards(path, &manifest, cache, threads);
    if !report.damaged.is_empty() {
        return Err(TrainError::DamagedData {
            path: path.to_path_buf(),
            problems: report.damaged.iter().map(|d| d.to_string()).collect(),
        });
    }
    let ds = Dataset::open(path).map_err(|e| match e {
        ShardError::Manifest(_) => data_err(e),
        other => TrainError::DamagedData {
            path: path.to_path_buf(),
            problems: vec![other.to_string()],
        },
    })?;
    Ok((ds, report))
}

/// The check in words, for the run's log: `dataset checked: 3 shards hashed, 2 from the checksum cache`.
pub fn describe_check(r: &CheckReport) -> String {
    format!(
        "dataset checked against its manifest: {} shards hashed, {} from the checksum cache",
        r.hashed, r.cached
    )
}

/// The run folder a checkpoint path belongs to: `RUN` for `RUN` and for `RUN/checkpoints/<step>`.
pub fn run_folder_of(checkpoint: &Path) -> PathBuf {
    match checkpoint.parent() {
        Some(parent) if parent.file_name().is_some_and(|n| n == "checkpoints") => parent
            .parent()
            .map_or_else(|| checkpoint.to_path_buf(), Path::to_path_buf),
        _ => checkpoint.to_path_buf(),
    }
}

/// Indices of the held-out videos of a dataset of `n` videos.
pub fn holdout_videos(n: usize, every: usize) -> Vec<usize> {
    if every == 0 {
        return Vec::new();
    }
    (0..n).filter(|i| i % every == every - 1).collect()
}

/// Indices of the training videos.
pub fn train_videos(n: usize, every: usize) -> Vec<usize> {
    if every == 0 {
        return (0..n).collect();
    }
    (0..n).filter(|i| i % every != every - 1).collect()
}

/// The loader config of a run (`train.batch_size`, `train.seed`, the data section).
pub fn loader_config(cfg: &RunConfig) -> Result<LoaderConfig, TrainError> {
    let mut l = LoaderConfig::new(cfg.sampler()?, cfg.preprocess(), cfg.train.batch_size);
    l.seed = cfg.train.seed;
    l.last_batch = cfg.data.last_batch;
    l.threads = cfg.data.threads.max(1);
    l.prefetch = cfg.data.prefetch.max(1);
    l.cache_bytes = cfg.data.cache_mb << 20;
    Ok(l)
}

/// The training loader from `cursor`, over the training videos only.
pub fn train_loader(
    dataset: Arc<Dataset>,
    cfg: &RunConfig,
    cursor: Cursor,
) -> Result<Loader, TrainError> {
    let mut l = loader_config(cfg)?;
    l.videos = Some(train_videos(dataset.len(), cfg.data.holdout_every));
    Ok(Loader::new(dataset, &l, cursor)?)
}

/// Evaluation clips of `videos`, in batches of at most `batch`, until `n` samples: epoch after epoch in a fixed
/// order (no shuffle). With `random_draws` the sampler's start frame and the crop are drawn from
/// `(seed, epoch, item)` (so repeated passes give new clips, reproducibly); without, every clip starts at frame 0
/// with the centred crop (milestone strips).
pub fn eval_batches(
    dataset: Arc<Dataset>,
    cfg: &RunConfig,
    videos: Vec<usize>,
    n: usize,
    batch: usize,
    random_draws: bool,
    seed: u64,
) -> Result<Vec<Batch>, TrainError> {
    if videos.is_empty() || n == 0 {
        return Ok(Vec::new());
    }
    let mut l = loader_config(cfg)?;
    l.videos = Some(videos);
    l.shuffle = false;
    l.random_draws = random_draws;
    l.seed = seed;
    l.batch_size = batch.max(1);
    // Evaluation clips do not follow `data.last_batch`: passes end at each epoch's end as they always did, so a
    // report's clips are the same for every training setting.
    l.last_batch = LastBatch::Short;
    let mut b = BatchBuilder::new(dataset, &l)?;
    let mut out: Vec<Batch> = Vec::new();
    let mut cursor = Cursor::default();
    let mut have = 0;
    while have < n {
        let Some(mut next) = b.batch(cursor)? else {
            break;
        };
        cursor = next.next;
        let keep = (n - have).min(next.len());
        if keep < next.len() {
            next = next.truncate(keep);
        }
        have += next.len();
        out.push(next);
    }
    Ok(out)
}
