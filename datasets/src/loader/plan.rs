//! The order of samples: per-epoch shuffle, per-item random draws, rank split and the resume cursor.
//!
//! Why pure functions: AVDC draws its random start and crop from Python's global `random` inside each worker, so
//! neither its order nor its clips can be reproduced or resumed. Here everything a sample depends on is computed
//! from `(seed, epoch, position)` alone:
//!
//! - **Shuffle.** Epoch `e` visits the items in the order `perm_e`, a Fisher–Yates shuffle of `0..n` driven by
//!   `ChaCha8Rng` with key [`rng_key`]`(seed, e, "shuffle")`, stream 0: for `i = n−1` down to 1, swap `i` with
//!   `j =` [`uniform_below`]`(i + 1)`. Without shuffling, `perm_e` is the identity. Items are videos in dataset
//!   order (one per video), or every frame of every video for the consecutive sampler ([`ItemIndex`]).
//! - **Draws.** Item `k` of epoch `e` draws from its own generator: `ChaCha8Rng` with key
//!   [`rng_key`]`(seed, e, "item")`, stream `k`; first the sampler's start (adaptive, frameskip), then the crop's
//!   `x`, then its `y` (only when the preset has a random crop). No generator is shared between items, so
//!   decoding in parallel, in any order, or after a resume gives the same clips.
//! - **Global steps.** The samples are consumed in *global steps* of `B·W` positions (`B` = batch size per
//!   rank, `W` = world size). A step is a list of `(epoch, position)` pairs, taken in order from its starting
//!   cursor; what happens when the epoch runs out before the list is full is [`LastBatch`]:
//!   - `carry` (default): the step goes on with positions `0, 1, …` of the *next* epoch, in that epoch's own
//!     order and with its own draws (through as many epochs as it takes when an epoch is shorter than a step),
//!     so every step has exactly `B·W` samples. Each sample's [`SampleSpec`] records its own epoch, and the
//!     stream of samples is the same as without carrying: epoch 0's order, then epoch 1's, …, only cut into
//!     batches differently. Why the default: with one clip per video per epoch, an epoch is often just over a
//!     batch (9 training videos at batch 8 in the tiny preset), and a short last batch would then make every
//!     other optimizer step a step on one clip instead of eight.
//!   - `short` (what AVDC does: PyTorch's `DataLoader` with `drop_last=False`): the step stops at the end of
//!     the epoch, so the epoch's last batch may be smaller and, with `W > 1`, some ranks may have no sample in
//!     it (they skip it, so ranks can see different numbers of batches in an epoch).
//!   - `drop`: a step with fewer than `B·W` positions left in its epoch is not taken; the epoch ends there, so
//!     every batch is full and every rank has one at every step (as with `carry`; what lock-step
//!     data-parallel training needs), but the clips at the end of each epoch's order are not seen in that epoch.
//! - **Rank split.** Rank `r` takes the entries `r, r + W, r + 2W, …` of its global step's list (`B` of them,
//!   fewer in a short step), whichever epochs they come from. Every position of the step goes to exactly one
//!   rank.
//! - **Cursor.** `(epoch, position)`: the positions before `position` of `epoch`, and every earlier epoch, are
//!   consumed (by all ranks together). The cursor after a step is the pair after its last entry: `(epoch,
//!   next position)`, or `(epoch + 1, 0)` once the epoch is done — after a carrying step that is `(the next
//!   epoch, the positions already taken from it)`. Since a step is a function of its cursor alone, a run
//!   restarted from a saved cursor continues with exactly the batches the uninterrupted run would have
//!   produced (same `B`, `W` and [`LastBatch`]; with other values it still visits the rest of the stream once,
//!   without overlap).
//! - **End.** With an end epoch (`LoaderConfig::epochs`), no step takes a position of that epoch or a later
//!   one: the last step before it stops at the end of the previous epoch, so it may be short even with
//!   `carry` (the loader's samples are then exactly the epochs before the end, each once).

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::sampler::{ItemIndex, Sampler, SamplerError, uniform_below};
use crate::transform::{ClipGeometry, Preprocess, TransformError};

/// A resume point: the positions before `position` of `epoch` have been consumed.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, PartialOrd, Ord, Serialize, Deserialize,
)]
#[serde(deny_unknown_fields)]
pub struct Cursor {
    /// Epoch (0-based).
    pub epoch: u64,
    /// Global position within the epoch's order (all ranks together).
    pub position: u64,
}

impl Cursor {
    /// `Cursor { epoch, position }`.
    pub const fn new(epoch: u64, position: u64) -> Cursor {
        Cursor { epoch, position }
    }
}

/// What a step does at the end of an epoch (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum LastBatch {
    /// Fill the step from the next epoch's order: every batch has `B` samples.
    #[default]
    Carry,
    /// Stop the step at the end of the epoch: its last batch may be short (AVDC's behaviour).
    Short,
    /// Leave out an epoch's incomplete last step: every batch is full, the epoch's last clips are skipped.
    Drop,
}

impl LastBatch {
    /// Every mode, in declaration order.
    pub const ALL: [LastBatch; 3] = [LastBatch::Carry, LastBatch::Short, LastBatch::Drop];

    /// The name used in configs (`carry`, `short`, `drop`).
    pub fn as_str(self) -> &'static str {
        match self {
            LastBatch::Carry => "carry",
            LastBatch::Short => "short",
            LastBatch::Drop => "drop",
        }
    }
}

impl std::fmt::Display for LastBatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for LastBatch {
    type Err = String;

    fn from_str(s: &str) -> Result<LastBatch, String> {
        LastBatch::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| format!("{s:?} is not one of carry, short, drop"))
    }
}

/// The 32-byte ChaCha key for `(seed, epoch, purpose)`: `seed` (u64 LE) ‖ `epoch` (u64 LE) ‖ `purpose` padded
/// with zeros to 16 bytes.
pub fn rng_key(seed: u64, epoch: u64, purpose: &str) -> [u8; 32] {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&epoch.to_le_bytes());
    let p = purpose.as_bytes();
    let n = p.len().min(16);
    key[16..16 + n].copy_from_slice(&p[..n]);
    key
}

/// The generator of item `item` in epoch `epoch` (see the module docs).
pub fn item_rng(seed: u64, epoch: u64, item: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::from_seed(rng_key(seed, epoch, "item"));
    rng.set_stream(item);
    rng
}

/// The permutation of `0..n` for `epoch` (Fisher–Yates, see the module docs).
pub fn permutation(seed: u64, epoch: u64, n: u64) -> Vec<u64> {
    let mut perm: Vec<u64> = (0..n).collect();
    let mut rng = ChaCha8Rng::from_seed(rng_key(seed, epoch, "shuffle"));
    for i in (1..perm.len()).rev() {
        let j = uniform_below(&mut rng, i as u64 + 1) as usize;
        perm.swap(i, j);
    }
    perm
}

/// Everything one sample is made of (a pure function of seed, epoch and position).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SampleSpec {
    /// Epoch.
    pub epoch: u64,
    /// Position in the epoch's order.
    pub position: u64,
    /// Item (before shuffling) at that position.
    pub item: u64,
    /// Global video index.
    pub video: usize,
    /// Frames in the video.
    pub length: usize,
    /// The sampler's start frame.
    pub start: usize,
    /// The `T` absolute frame indices; the first is the conditioning frame.
    pub indices: Vec<usize>,
    /// Top-left corner `(x, y)` of the crop window in the (input-resized) frame.
    pub crop: (u32, u32),
    /// Size `(width, height)` of the crop window before the final resize.
    pub crop_size: (u32, u32),
}

/// Errors of planning a sample.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PlanError {
    /// The sampler refused a video.
    #[error("video {video}: {source}")]
    Sampler {
        /// Global video index.
        video: usize,
        /// The sampler error.
        source: SamplerError,
    },
    /// The preprocessing preset does not fit a video.
    #[error("video {video}: {source}")]
    Transform {
        /// Global video index.
        video: usize,
        /// The transform error.
        source: TransformError,
    },
    /// A position beyond the epoch.
    #[error("position {position} is past the end of the epoch ({len} samples)")]
    OutOfRange {
        /// The position.
        position: u64,
        /// Samples per epoch.
        len: u64,
    },
}

/// Size facts of one video the plan needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VideoShape {
    /// Frames.
    pub length: usize,
    /// Stored width.
    pub width: u32,
    /// Stored height.
    pub height: u32,
}

/// The order and the draws of every sample of every epoch.
#[derive(Debug, Clone)]
pub struct Plan {
    sampler: Sampler,
    preprocess: Preprocess,
    seed: u64,
    shuffle: bool,
    /// Whether random draws are made (training); `false` uses start 0 / the centred crop where a sampler or the
    /// preset would draw (evaluation).
    random: bool,
    videos: Vec<VideoShape>,
    items: ItemIndex,
}

impl Plan {
    /// A plan over videos of the given shapes.
    pub fn new(
        sampler: Sampler,
        preprocess: Preprocess,
        seed: u64,
        shuffle: bool,
        videos: Vec<VideoShape>,
    ) -> Result<Plan, SamplerError> {
        sampler.validate()?;
        let lengths: Vec<usize> = videos.iter().map(|v| v.length).collect();
        let items = ItemIndex::new(&sampler, &lengths);
        Ok(Plan {
            sampler,
            preprocess,
            seed,
            shuffle,
            random: true,
            videos,
            items,
        })
    }

    /// Turns the random draws off: start 0 for adaptive/frameskip and the centred crop, for deterministic
    /// evaluation clips.
    pub fn without_random_draws(mut self) -> Plan {
        self.random = false;
        self
    }

    /// Whether a sample's pixels depend on its video and start only (no random start, no random crop): then
    /// every epoch yields the same clip for the same item, and preprocessed clips may be cached.
    pub fn is_deterministic(&self) -> bool {
        !self.random || (!self.sampler.is_random() && !self.preprocess.is_random())
    }

    /// Samples per epoch.
    pub fn epoch_len(&self) -> u64 {
        self.items.len()
    }

    /// The sampler.
    pub fn sampler(&self) -> &Sampler {
        &self.sampler
    }

    /// The preprocessing preset.
    pub fn preprocess(&self) -> &Preprocess {
        &self.preprocess
    }

    /// The item order of `epoch` (identity without shuffling).
    pub fn order(&self, epoch: u64) -> Vec<u64> {
        if self.shuffle {
            permutation(self.seed, epoch, self.epoch_len())
        } else {
            (0..self.epoch_len()).collect()
        }
    }

    /// The sample at `position` of `epoch`, given that epoch's [`Plan::order`].
    pub fn sample(
        &self,
        epoch: u64,
        position: u64,
        order: &[u64],
    ) -> Result<(SampleSpec, ClipGeometry), PlanError> {
        let item = *order.get(position as usize).ok_or(PlanError::OutOfRange {
            position,
            len: self.epoch_len(),
        })?;
        self.item_sample(epoch, position, item)
    }

    /// The sample made of `item` in `epoch` (its position only recorded).
    pub fn item_sample(
        &self,
        epoch: u64,
        position: u64,
        item: u64,
    ) -> Result<(SampleSpec, ClipGeometry), PlanError> {
        let (video, local) = self.items.locate(item).ok_or(PlanError::OutOfRange {
            position: item,
            len: self.epoch_len(),
        })?;
        let shape = self.videos[video];
        let mut rng = item_rng(self.seed, epoch, item);
        let start = if self.random || !self.sampler.is_random() {
            self.sampler.start(shape.length, local, &mut rng)
        } else {
            Ok(0)
        }
        .map_err(|source| PlanError::Sampler { video, source })?;
        let indices = self
            .sampler
            .indices(shape.length, start)
            .map_err(|source| PlanError::Sampler { video, source })?;
        let geom = if self.random {
            self.preprocess
                .draw_geometry(shape.width, shape.height, &mut rng)
        } else {
            self.preprocess.geometry(
                shape.width,
                shape.height,
                crate::transform::CropChoice::Center,
            )
        }
        .map_err(|source| PlanError::Transform { video, source })?;
        let (x, y, size) = geom.window;
        let spec = SampleSpec {
            epoch,
            position,
            item,
            video,
            length: shape.length,
            start,
            indices,
            crop: (x, y),
            crop_size: (size.width, size.height),
        };
        Ok((spec, geom))
    }
}

/// One rank's share of one global step.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Step {
    /// Where the step starts (normalised: within an epoch that has a step).
    pub cursor: Cursor,
    /// This rank's samples as `(epoch, position)` pairs, in order; they span two or more epochs when the step
    /// carries over an epoch's end, and the list is empty when this rank has no sample in a short step.
    pub positions: Vec<Cursor>,
    /// The cursor after the step.
    pub next: Cursor,
}

/// Batch size, rank split, [`LastBatch`] and end epoch (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Split {
    /// Samples per batch on each rank.
    pub batch_size: usize,
    /// This process's rank, `< world_size`.
    pub rank: usize,
    /// Number of data-parallel ranks.
    pub world_size: usize,
    /// What a step does at the end of an epoch.
    pub last_batch: LastBatch,
    /// No step takes a position of this epoch or a later one (`None`: never ends).
    pub end: Option<u64>,
}

impl Split {
    /// Positions per global step (`B·W`).
    pub fn step_len(&self) -> u64 {
        (self.batch_size * self.world_size) as u64
    }

    /// Moves a cursor that points at or past the end of its epoch (or, with [`LastBatch::Drop`], at an
    /// incomplete last step) to the start of the next epoch.
    pub fn normalize(&self, cursor: Cursor, epoch_len: u64) -> Cursor {
        let left = epoch_len.saturating_sub(cursor.position);
        if left == 0 || (self.last_batch == LastBatch::Drop && left < self.step_len()) {
            Cursor::new(cursor.epoch + 1, 0)
        } else {
            cursor
        }
    }

    /// Whether every epoch has at least one step (`false` for an empty epoch, or with
    /// [`LastBatch::Drop`] for an epoch shorter than `B·W`).
    pub fn has_steps(&self, epoch_len: u64) -> bool {
        epoch_len > 0 && (self.last_batch != LastBatch::Drop || epoch_len >= self.step_len())
    }

    /// The step starting at `cursor` (normalised first). `None` when an epoch has no step at all (see
    /// [`Split::has_steps`]) or the step would start at or after the end epoch.
    pub fn step(&self, cursor: Cursor, epoch_len: u64) -> Option<Step> {
        if !self.has_steps(epoch_len) {
            return None;
        }
        let start = self.normalize(cursor, epoch_len);
        if self.end.is_some_and(|e| start.epoch >= e) {
            return None;
        }
        let want = self.step_len();
        let mut global: Vec<Cursor> = Vec::with_capacity(want as usize);
        let mut at = start;
        loop {
            let stop = (at.position + (want - global.len() as u64)).min(epoch_len);
            global.extend((at.position..stop).map(|p| Cursor::new(at.epoch, p)));
            at.position = stop;
            let full = global.len() as u64 == want;
            let next_epoch = at.epoch + 1;
            if full
                || self.last_batch != LastBatch::Carry
                || self.end.is_some_and(|e| next_epoch >= e)
            {
                break;
            }
            at = Cursor::new(next_epoch, 0);
        }
        let positions = global
            .into_iter()
            .skip(self.rank)
            .step_by(self.world_size)
            .collect();
        Some(Step {
            cursor: start,
            positions,
            next: self.normalize(at, epoch_len),
        })
    }
}
