//! The training dataloader: shards in, `(x, x_cond, task)` batches out, deterministic, resumable, rank-split.
//!
//! Why this shape: AVDC's loaders (`docs/reference.md#data`) decode PNGs with PIL inside torch
//! `DataLoader` workers, draw their randomness from a per-worker global RNG and cannot resume. Here
//!
//! - [`plan`] decides *what* every sample is — a pure function of `(seed, epoch, position)` (shuffle, sampler
//!   start, crop), with the rank split and the `(epoch, position)` [`Cursor`];
//! - [`decode`] reads the chosen frames (zero-copy from the memory map for `raw` shards) and runs the one
//!   preprocessing function of [`crate::transform`];
//! - [`BatchBuilder`] assembles a [`Batch`] for one step, decoding its samples in parallel on a rayon pool;
//! - [`Loader`] runs a `BatchBuilder` on a background thread that keeps at most `prefetch` batches in a bounded
//!   channel, so memory is bounded by the queue, not by the dataset (plus, only when every sample is
//!   deterministic and `cache_bytes > 0`, a clip cache of at most `cache_bytes`);
//! - the loader's threads (its `threads` decode threads and the background one) run at the lowest CPU
//!   priority ([`yield_to_compute`]): training uses one compute thread per core, and a decode thread that
//!   took a core in the middle of a parallel kernel would stall every thread of that kernel at its join.
//!   At low priority the loader gets the cores whenever a compute thread waits, and takes almost nothing
//!   from them otherwise, so the two budgets do not oversubscribe the cores;
//! - [`inspect`] plans and renders clips for `avdc-data sample`; [`bench`] times the loader.
//!
//! A batch follows AVDC's tensor contract: `x: [B, 3·(T−1), H, W]` (frame-major, channel `3·f + c`) and
//! `x_cond: [B, 3, H, W]`, both `f32` in `[0, 1]`, plus the task texts. The tensors are plain `Vec<f32>` with a
//! shape, so this crate does not depend on burn; the trainer moves them to its device.

pub mod bench;
pub mod decode;
pub mod inspect;
pub mod plan;

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::codec::CodecError;
use crate::sampler::{Sampler, SamplerError};
use crate::shard::{Dataset, ShardError};
use crate::transform::{CropChoice, Preprocess, Scratch, Size, TransformError};
pub use plan::{Cursor, LastBatch, Plan, PlanError, SampleSpec, Split, Step, VideoShape};

/// Errors of the dataloader; each names the video (global index) and, where it applies, the frame.
#[derive(Debug, thiserror::Error)]
pub enum LoaderError {
    /// The loader configuration is invalid.
    #[error("loader config `{key}`: {reason}")]
    Config {
        /// The offending key.
        key: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The sampler configuration is invalid.
    #[error("loader config `sampler`: {0}")]
    Sampler(#[from] SamplerError),
    /// Planning a sample failed.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// The dataset has no samples for this configuration.
    #[error("dataset {dir} has no samples for this loader ({reason})")]
    Empty {
        /// Dataset folder.
        dir: String,
        /// Why.
        reason: String,
    },
    /// Videos whose preprocessed frames differ in size cannot share a batch.
    #[error(
        "video {video} (`{video_id}`) preprocesses to {size}, video 0 to {first}; add a `resize` to the preset"
    )]
    MixedSizes {
        /// Global video index.
        video: usize,
        /// Its id.
        video_id: String,
        /// Its output size.
        size: Size,
        /// The first video's output size.
        first: Size,
    },
    /// Reading a video's row from its shard failed.
    #[error("video {video}: {source}")]
    Shard {
        /// Global video index.
        video: usize,
        /// The shard error.
        source: ShardError,
    },
    /// A stored frame failed to decode.
    #[error("{at} frame {frame}: {source}")]
    Decode {
        /// Global video index.
        video: usize,
        /// Where the video lies: shard file, row, video index and id ([`crate::Dataset::location`]).
        at: String,
        /// Frame index.
        frame: usize,
        /// The codec error.
        source: CodecError,
    },
    /// Preprocessing a frame failed.
    #[error("video {video} frame {frame}: {source}")]
    Transform {
        /// Global video index.
        video: usize,
        /// Frame index.
        frame: usize,
        /// The transform error.
        source: TransformError,
    },
    /// The decode thread pool could not be built.
    #[error("building a decode pool of {threads} threads: {reason}")]
    ThreadPool {
        /// Threads asked for.
        threads: usize,
        /// The error.
        reason: String,
    },
    /// The background producer stopped without an error (it panicked).
    #[error("the loader's background thread stopped unexpectedly")]
    ProducerGone,
}

fn default_true() -> bool {
    true
}
fn default_one() -> usize {
    1
}
fn default_threads() -> usize {
    2
}
fn default_prefetch() -> usize {
    4
}

/// What a [`Loader`] produces and how (serde, unknown keys refused).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoaderConfig {
    /// Which frames make a clip.
    pub sampler: Sampler,
    /// How frames are preprocessed.
    pub preprocess: Preprocess,
    /// Samples per batch on each rank (`B`).
    pub batch_size: usize,
    /// Seed of the shuffle and of every random draw.
    #[serde(default)]
    pub seed: u64,
    /// Shuffle each epoch (default true, like AVDC's `DataLoader(shuffle=True)`).
    #[serde(default = "default_true")]
    pub shuffle: bool,
    /// What a step does at the end of an epoch ([`LastBatch`]): `carry` (default) fills it from the next
    /// epoch so every batch is full, `short` gives the epoch's last batch only the clips left (AVDC, PyTorch's
    /// `DataLoader`), `drop` leaves out an epoch's incomplete last step.
    #[serde(default)]
    pub last_batch: LastBatch,
    /// This process's data-parallel rank (default 0).
    #[serde(default)]
    pub rank: usize,
    /// Number of data-parallel ranks (default 1).
    #[serde(default = "default_one")]
    pub world_size: usize,
    /// Decode threads (default 2).
    #[serde(default = "default_threads")]
    pub threads: usize,
    /// Batches the background thread may hold ready (default 4); bounds the loader's memory.
    #[serde(default = "default_prefetch")]
    pub prefetch: usize,
    /// Stop at the start of this epoch (default: never; the trainer cycles forever as AVDC does). No batch
    /// holds a clip of this epoch, so with `carry` the last batch before it may be short.
    #[serde(default)]
    pub epochs: Option<u64>,
    /// Restrict the loader to these global video indices (a training or held-out split); `None` = all videos.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub videos: Option<Vec<usize>>,
    /// Make the sampler's and the crop's random draws (training, default); `false` gives start frame 0 and the
    /// centred crop (deterministic evaluation clips).
    #[serde(default = "default_true")]
    pub random_draws: bool,
    /// When every sample is deterministic (no random start, no random crop: Bridge's uniform sampler with a plain
    /// resize), keep up to this many bytes of preprocessed RGB8 clips in memory, so a clip is read and resized
    /// once and later epochs only convert it to `f32` — what AVDC's Bridge loader does by holding its frames in
    /// RAM, but bounded. Filled until full, never evicted; output identical with or without. Default 0 (off).
    #[serde(default)]
    pub cache_bytes: u64,
}

impl LoaderConfig {
    /// A config with the defaults of every optional key.
    pub fn new(sampler: Sampler, preprocess: Preprocess, batch_size: usize) -> LoaderConfig {
        LoaderConfig {
            sampler,
            preprocess,
            batch_size,
            seed: 0,
            shuffle: true,
            last_batch: LastBatch::Carry,
            rank: 0,
            world_size: 1,
            threads: default_threads(),
            prefetch: default_prefetch(),
            epochs: None,
            videos: None,
            random_draws: true,
            cache_bytes: 0,
        }
    }

    /// The rank split of this config.
    pub fn split(&self) -> Split {
        Split {
            batch_size: self.batch_size,
            rank: self.rank,
            world_size: self.world_size,
            last_batch: self.last_batch,
            end: self.epochs,
        }
    }

    fn validate(&self) -> Result<(), LoaderError> {
        self.sampler.validate()?;
        let bad = |key, reason: &str| {
            Err(LoaderError::Config {
                key,
                reason: reason.to_string(),
            })
        };
        if self.batch_size == 0 {
            return bad("batch_size", "must be at least 1");
        }
        if self.world_size == 0 {
            return bad("world_size", "must be at least 1");
        }
        if self.rank >= self.world_size {
            return bad(
                "rank",
                &format!("{} is not below world_size {}", self.rank, self.world_size),
            );
        }
        if self.threads == 0 {
            return bad("threads", "must be at least 1");
        }
        if self.prefetch == 0 {
            return bad("prefetch", "must be at least 1");
        }
        Ok(())
    }
}

/// One batch of one rank.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// Future frames, `x_shape` = `[B, 3·(T−1), H, W]`, channel `3·f + c`, values in `[0, 1]`.
    pub x: Vec<f32>,
    /// `[B, 3·(T−1), H, W]`.
    pub x_shape: [usize; 4],
    /// Conditioning frames, `x_cond_shape` = `[B, 3, H, W]`, values in `[0, 1]`.
    pub x_cond: Vec<f32>,
    /// `[B, 3, H, W]`.
    pub x_cond_shape: [usize; 4],
    /// Task text of each sample.
    pub tasks: Vec<String>,
    /// Index of each sample's task in [`BatchBuilder::tasks`] (sorted distinct texts), for cached encodings.
    pub task_ids: Vec<u32>,
    /// Provenance of each sample (its own epoch and position, video, start, indices, crop): a batch that
    /// carries over an epoch's end holds samples of two epochs.
    pub samples: Vec<SampleSpec>,
    /// Where this batch's step starts.
    pub cursor: Cursor,
    /// The resume point after this batch.
    pub next: Cursor,
}

impl Batch {
    /// Samples in the batch.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// The first `n` samples of the batch (all of it when `n >= len`); `next` is unchanged.
    pub fn truncate(mut self, n: usize) -> Batch {
        let n = n.min(self.len());
        let per_x: usize = self.x_shape[1..].iter().product();
        let per_c: usize = self.x_cond_shape[1..].iter().product();
        self.x.truncate(n * per_x);
        self.x_cond.truncate(n * per_c);
        self.tasks.truncate(n);
        self.task_ids.truncate(n);
        self.samples.truncate(n);
        self.x_shape[0] = n;
        self.x_cond_shape[0] = n;
        self
    }

    /// Whether the batch has no samples.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
}

/// Turns steps into batches (synchronously; [`Loader`] runs one on a background thread).
#[derive(Debug)]
pub struct BatchBuilder {
    dataset: Arc<Dataset>,
    plan: Plan,
    split: Split,
    tasks: Vec<String>,
    task_of_video: Vec<u32>,
    /// Plan-local video index → global video index (identity without `LoaderConfig::videos`).
    video_map: Vec<usize>,
    output: Size,
    pool: rayon::ThreadPool,
    /// The orders of the epochs the last step touched (more than one when it carried over an epoch's end).
    orders: BTreeMap<u64, Vec<u64>>,
    /// Preprocessed clips, when the samples are deterministic and `cache_bytes > 0`.
    cache: Option<decode::ClipCache>,
}

impl BatchBuilder {
    /// Checks `config` against `dataset` (every video non-empty, one output size) and builds the plan and a
    /// decode pool of `config.threads` threads.
    pub fn new(dataset: Arc<Dataset>, config: &LoaderConfig) -> Result<BatchBuilder, LoaderError> {
        config.validate()?;
        let metas = dataset.metas();
        if metas.is_empty() {
            return Err(LoaderError::Empty {
                dir: dataset.dir().display().to_string(),
                reason: "no videos".into(),
            });
        }
        let mut output: Option<Size> = None;
        let video_map: Vec<usize> = match &config.videos {
            Some(v) => {
                if let Some(&bad) = v.iter().find(|&&i| i >= metas.len()) {
                    return Err(LoaderError::Config {
                        key: "videos",
                        reason: format!(
                            "video index {bad} is out of range ({} videos)",
                            metas.len()
                        ),
                    });
                }
                v.clone()
            }
            None => (0..metas.len()).collect(),
        };
        if video_map.is_empty() {
            return Err(LoaderError::Empty {
                dir: dataset.dir().display().to_string(),
                reason: "no videos selected".into(),
            });
        }
        let mut shapes = Vec::with_capacity(video_map.len());
        for &video in &video_map {
            let m = &metas[video];
            if m.num_frames == 0 {
                return Err(PlanError::Sampler {
                    video,
                    source: SamplerError::EmptyVideo,
                }
                .into());
            }
            let geom = config
                .preprocess
                .geometry(m.width, m.height, CropChoice::Center)
                .map_err(|source| PlanError::Transform { video, source })?;
            match output {
                None => output = Some(geom.output),
                Some(first) if first != geom.output => {
                    return Err(LoaderError::MixedSizes {
                        video,
                        video_id: m.video_id.clone(),
                        size: geom.output,
                        first,
                    });
                }
                Some(_) => {}
            }
            shapes.push(VideoShape {
                length: m.num_frames as usize,
                width: m.width,
                height: m.height,
            });
        }
        let tasks: Vec<String> = metas
            .iter()
            .map(|m| m.task.clone())
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        let task_of_video = metas
            .iter()
            .map(|m| {
                tasks
                    .binary_search(&m.task)
                    .map(|i| i as u32)
                    .unwrap_or_default()
            })
            .collect();
        let mut plan = Plan::new(
            config.sampler,
            config.preprocess,
            config.seed,
            config.shuffle,
            shapes,
        )?;
        if !config.random_draws {
            plan = plan.without_random_draws();
        }
        let split = config.split();
        if !split.has_steps(plan.epoch_len()) {
            return Err(LoaderError::Empty {
                dir: dataset.dir().display().to_string(),
                reason: format!(
                    "{} samples per epoch, last_batch = drop needs at least batch_size·world_size = {}",
                    plan.epoch_len(),
                    split.step_len()
                ),
            });
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(config.threads)
            .thread_name(|i| format!("avdc-loader-{i}"))
            .start_handler(|_| yield_to_compute())
            .build()
            .map_err(|e| LoaderError::ThreadPool {
                threads: config.threads,
                reason: e.to_string(),
            })?;
        let output = output.unwrap_or(Size::new(0, 0));
        let cache = (config.cache_bytes > 0 && plan.is_deterministic())
            .then(|| decode::ClipCache::new(config.cache_bytes));
        Ok(BatchBuilder {
            dataset,
            plan,
            split,
            tasks,
            task_of_video,
            video_map,
            output,
            pool,
            orders: BTreeMap::new(),
            cache,
        })
    }

    /// The plan (order and draws).
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// The rank split.
    pub fn split(&self) -> Split {
        self.split
    }

    /// Samples per epoch (all ranks together).
    pub fn epoch_len(&self) -> u64 {
        self.plan.epoch_len()
    }

    /// Size `(W, H)` of every preprocessed frame.
    pub fn frame_size(&self) -> Size {
        self.output
    }

    /// The distinct task texts, sorted; [`Batch::task_ids`] index into this.
    pub fn tasks(&self) -> &[String] {
        &self.tasks
    }

    /// The dataset.
    pub fn dataset(&self) -> &Arc<Dataset> {
        &self.dataset
    }

    /// The specs of this rank's next step at `cursor` (no pixels touched); `None` when no step is left (see
    /// [`Split::step`]).
    pub fn specs(
        &mut self,
        cursor: Cursor,
    ) -> Result<Option<(Step, Vec<SampleSpec>)>, LoaderError> {
        let Some(step) = self.split.step(cursor, self.plan.epoch_len()) else {
            return Ok(None);
        };
        // Only the orders of this step's epochs are kept (a later call that goes back recomputes its own).
        self.orders.retain(|&e, _| e >= step.cursor.epoch);
        let mut specs = Vec::with_capacity(step.positions.len());
        for &at in &step.positions {
            let plan = &self.plan;
            let order = self
                .orders
                .entry(at.epoch)
                .or_insert_with(|| plan.order(at.epoch));
            let (mut s, _) = plan.sample(at.epoch, at.position, order)?;
            s.video = self.video_map[s.video];
            specs.push(s);
        }
        Ok(Some((step, specs)))
    }

    /// The batch of this rank's step at `cursor` (`None` when no step is left: no epoch has a step, or the
    /// end epoch is reached). A step in which this rank has no position (a short step with `W > 1`) is
    /// skipped.
    pub fn batch(&mut self, cursor: Cursor) -> Result<Option<Batch>, LoaderError> {
        let mut cursor = cursor;
        loop {
            let Some((step, specs)) = self.specs(cursor)? else {
                return Ok(None);
            };
            if specs.is_empty() {
                cursor = step.next;
                continue;
            }
            return self.assemble(step, specs).map(Some);
        }
    }

    fn assemble(&self, step: Step, specs: Vec<SampleSpec>) -> Result<Batch, LoaderError> {
        let t = self.plan.sampler().frames();
        let (w, h) = (self.output.width as usize, self.output.height as usize);
        let frame_len = 3 * w * h;
        let b = specs.len();
        // Uninitialised on purpose: zeroing ~25 MB per Meta-World batch would cost a serial pass over memory.
        let mut x = Box::<[f32]>::new_uninit_slice(b * (t - 1) * frame_len);
        let mut x_cond = Box::<[f32]>::new_uninit_slice(b * frame_len);
        let dataset = &*self.dataset;
        let plan = &self.plan;
        let cache = self.cache.as_ref();
        self.pool.install(|| {
            x_cond
                .par_chunks_mut(frame_len)
                .zip(x.par_chunks_mut((t - 1) * frame_len))
                .zip(specs.par_iter())
                .try_for_each_init(Scratch::default, |scratch, ((cond, future), spec)| {
                    // Recomputing the geometry from (seed, epoch, item) is cheaper than storing it and keeps
                    // SampleSpec a plain record.
                    let (_, geom) = plan.item_sample(spec.epoch, spec.position, spec.item)?;
                    match cache {
                        Some(c) => decode::fill_sample_cached(
                            dataset, spec, &geom, c, cond, future, scratch,
                        ),
                        None => decode::fill_sample(dataset, spec, &geom, cond, future, scratch),
                    }
                })
        })?;
        // SAFETY: `try_for_each_init` returned Ok, so `fill_sample` succeeded for every sample, and it writes every
        // element of its `cond` and `future` chunks on success; the chunks tile both buffers exactly
        // (`b` chunks of `frame_len` and of `(t − 1)·frame_len`).
        let (x, x_cond) = unsafe { (x.assume_init().into_vec(), x_cond.assume_init().into_vec()) };
        let metas = self.dataset.metas();
        let tasks = specs.iter().map(|s| metas[s.video].task.clone()).collect();
        let task_ids = specs.iter().map(|s| self.task_of_video[s.video]).collect();
        Ok(Batch {
            x,
            x_shape: [b, 3 * (t - 1), h, w],
            x_cond,
            x_cond_shape: [b, 3, h, w],
            tasks,
            task_ids,
            samples: specs,
            cursor: step.cursor,
            next: step.next,
        })
    }
}

/// Batches from a background thread through a bounded queue; iterate it (`Item = Result<Batch, LoaderError>`).
///
/// Dropping the loader stops and joins the thread. After an error the iterator ends.
#[derive(Debug)]
pub struct Loader {
    rx: Option<Receiver<Result<Batch, LoaderError>>>,
    handle: Option<JoinHandle<()>>,
    epoch_len: u64,
    tasks: Vec<String>,
    frame_size: Size,
    failed: bool,
}

impl Loader {
    /// Starts producing batches of `config` from `start` (use `Cursor::default()` for a fresh run, or the
    /// [`Batch::next`] of the last batch a run consumed to resume it).
    pub fn new(
        dataset: Arc<Dataset>,
        config: &LoaderConfig,
        start: Cursor,
    ) -> Result<Loader, LoaderError> {
        let builder = BatchBuilder::new(dataset, config)?;
        let (tx, rx) = sync_channel(config.prefetch);
        let epoch_len = builder.epoch_len();
        let tasks = builder.tasks().to_vec();
        let frame_size = builder.frame_size();
        let handle = std::thread::Builder::new()
            .name("avdc-loader".into())
            .spawn(move || {
                yield_to_compute();
                produce(builder, start, tx)
            })
            .map_err(|e| LoaderError::ThreadPool {
                threads: 1,
                reason: e.to_string(),
            })?;
        Ok(Loader {
            rx: Some(rx),
            handle: Some(handle),
            epoch_len,
            tasks,
            frame_size,
            failed: false,
        })
    }

    /// Samples per epoch (all ranks together).
    pub fn epoch_len(&self) -> u64 {
        self.epoch_len
    }

    /// The distinct task texts, sorted; [`Batch::task_ids`] index into this.
    pub fn tasks(&self) -> &[String] {
        &self.tasks
    }

    /// Size `(W, H)` of every preprocessed frame.
    pub fn frame_size(&self) -> Size {
        self.frame_size
    }
}

/// The nice value of the loader's threads: the lowest priority.
pub const LOADER_NICE: i32 = 19;

/// Lowers the calling thread (only it: on Linux the nice value is per thread) to [`LOADER_NICE`], so that the
/// scheduler gives a core to a compute thread first. A failure leaves the thread at its priority: the loader
/// works the same, only with less regard for the compute threads. Other systems: nothing.
pub fn yield_to_compute() {
    #[cfg(target_os = "linux")]
    // SAFETY: gettid and setpriority take no pointers; they change only this thread's nice value.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, LOADER_NICE);
    }
}

fn produce(mut builder: BatchBuilder, start: Cursor, tx: SyncSender<Result<Batch, LoaderError>>) {
    // The end epoch is the split's: `batch` returns `None` once no step is left before it.
    let mut cursor = start;
    loop {
        match builder.batch(cursor) {
            Ok(Some(batch)) => {
                cursor = batch.next;
                if tx.send(Ok(batch)).is_err() {
                    return;
                }
            }
            Ok(None) => return,
            Err(e) => {
                let _ = tx.send(Err(e));
                return;
            }
        }
    }
}

impl Iterator for Loader {
    type Item = Result<Batch, LoaderError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let rx = self.rx.as_ref()?;
        match rx.recv() {
            Ok(Ok(b)) => Some(Ok(b)),
            Ok(Err(e)) => {
                self.failed = true;
                Some(Err(e))
            }
            Err(_) => {
                // The producer hung up: either it finished (epochs reached) or it panicked.
                let panicked = self
                    .handle
                    .take()
                    .map(|h| h.join().is_err())
                    .unwrap_or(false);
                self.failed = true;
                panicked.then_some(Err(LoaderError::ProducerGone))
            }
        }
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        // Dropping the receiver makes the producer's next `send` fail, so it returns; then join it.
        self.rx.take();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
