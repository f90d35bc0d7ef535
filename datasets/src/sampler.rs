//! Frame samplers: which frames of a video make one training clip.
//!
//! Why a closed enum with formulas: the three AVDC training scripts each hard-code a different way of picking
//! frames (`docs/reference.md#frame-sampling`), and checkpoint parity depends on picking them exactly the
//! same way. Each variant documents its formula; the loader only ever calls [`Sampler::indices`] with a start that
//! [`Sampler::start`] chose, so the formulas live here and nowhere else.
//!
//! Notation: `L` = frames in the video, `T` = frames per clip (`frames`), indices are absolute frame numbers in
//! `0..L`. The first index is the conditioning frame (`x_cond`), the other `T − 1` are the frames to predict (`x`).

use rand_chacha::rand_core::RngCore;
use serde::{Deserialize, Serialize};

/// Errors of sampler configuration.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SamplerError {
    /// `frames` must be at least 2 (one conditioning frame plus at least one frame to predict).
    #[error(
        "sampler `{sampler}`: frames = {frames}, need at least 2 (conditioning frame + one target)"
    )]
    TooFewFrames {
        /// Sampler name.
        sampler: &'static str,
        /// The configured `frames`.
        frames: usize,
    },
    /// `frameskip` needs a step of at least 1.
    #[error("sampler `frameskip`: skip = 0, need at least 1")]
    ZeroSkip,
    /// A video with no frames cannot be sampled.
    #[error("video has no frames")]
    EmptyVideo,
}

/// How the frames of one clip are chosen. Serialised as `{"kind": "adaptive", "frames": 8}` etc.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Sampler {
    /// Meta-World's "adaptable frame sampling" (`SequentialDatasetv2`, datasets.py:283-297; AVDC uses T = 8).
    ///
    /// One item per video per epoch. Start `s` uniform in `[0, L−1]` (inclusive, like Python's
    /// `random.randint`); `N = L − s`; indices `s + ⌊i·(N−1)/(T−1)⌋` for `i = 0..T−2`, then `L − 1`.
    /// So the clip always ends on the video's last frame; `s = L − 1` gives a static clip of the last frame.
    Adaptive {
        /// Frames per clip `T` (≥ 2).
        frames: usize,
    },
    /// iTHOR's "last-frame padding" (`SequentialNavDataset`, datasets.py:362-407; AVDC uses T = 8).
    ///
    /// Every frame of every video is an item (so an epoch has `ΣL` items). Item `s` of a video gives the `T`
    /// consecutive indices `min(s + i, L − 1)` for `i = 0..T−1`.
    Consecutive {
        /// Frames per clip `T` (≥ 2).
        frames: usize,
    },
    /// Bridge's fixed uniform sample (`SequentialDatasetNp`, datasets.py:20-79; AVDC uses T = 7).
    ///
    /// One item per video, no randomness: indices `⌊i·(L−1)/(T−1)⌋` for `i = 0..T−2`, then `L − 1`.
    Uniform {
        /// Frames per clip `T` (≥ 2).
        frames: usize,
    },
    /// The `frameskip` option of `SequentialDatasetv2` (unused by AVDC's scripts).
    ///
    /// One item per video per epoch. Start `s` uniform in `[0, L−1]`; indices `s + i·k` for `i = 0..T−1`,
    /// each index `≥ L` replaced by `L − 1`.
    Frameskip {
        /// Frames per clip `T` (≥ 2).
        frames: usize,
        /// Step `k` between consecutive indices (≥ 1).
        skip: usize,
    },
}

/// A sampler without its clip length: what a run config names (`data.sampler = { kind = "adaptive" }`), since
/// the clip length `T` is the model's `sample_per_seq` and is stated once, there. [`SamplerKind::with_frames`]
/// makes the [`Sampler`] the loader runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SamplerKind {
    /// [`Sampler::Adaptive`]. (The variants without fields are empty structs, not units, so that
    /// `deny_unknown_fields` refuses a stray key such as `frames` instead of ignoring it.)
    Adaptive {},
    /// [`Sampler::Consecutive`].
    Consecutive {},
    /// [`Sampler::Uniform`].
    Uniform {},
    /// [`Sampler::Frameskip`].
    Frameskip {
        /// Step `k` between consecutive indices (≥ 1).
        skip: usize,
    },
}

impl SamplerKind {
    /// The sampler drawing clips of `frames` frames (checked: `frames ≥ 2`, `skip ≥ 1`).
    pub fn with_frames(self, frames: usize) -> Result<Sampler, SamplerError> {
        let sampler = match self {
            SamplerKind::Adaptive {} => Sampler::Adaptive { frames },
            SamplerKind::Consecutive {} => Sampler::Consecutive { frames },
            SamplerKind::Uniform {} => Sampler::Uniform { frames },
            SamplerKind::Frameskip { skip } => Sampler::Frameskip { frames, skip },
        };
        sampler.validate()?;
        Ok(sampler)
    }
}

impl Sampler {
    /// The variant's name (`adaptive`, `consecutive`, `uniform`, `frameskip`).
    pub fn name(&self) -> &'static str {
        match self {
            Sampler::Adaptive { .. } => "adaptive",
            Sampler::Consecutive { .. } => "consecutive",
            Sampler::Uniform { .. } => "uniform",
            Sampler::Frameskip { .. } => "frameskip",
        }
    }

    /// Frames per clip `T`.
    pub fn frames(&self) -> usize {
        match *self {
            Sampler::Adaptive { frames }
            | Sampler::Consecutive { frames }
            | Sampler::Uniform { frames }
            | Sampler::Frameskip { frames, .. } => frames,
        }
    }

    /// Checks `T ≥ 2` and, for frameskip, `k ≥ 1`.
    pub fn validate(&self) -> Result<(), SamplerError> {
        if self.frames() < 2 {
            return Err(SamplerError::TooFewFrames {
                sampler: self.name(),
                frames: self.frames(),
            });
        }
        if let Sampler::Frameskip { skip: 0, .. } = self {
            return Err(SamplerError::ZeroSkip);
        }
        Ok(())
    }

    /// Items a video of `len` frames contributes to an epoch: `len` for consecutive, else 1.
    pub fn items_per_video(&self, len: usize) -> usize {
        match self {
            Sampler::Consecutive { .. } => len,
            _ => 1,
        }
    }

    /// Whether [`Sampler::start`] consumes a random draw (adaptive and frameskip).
    pub fn is_random(&self) -> bool {
        matches!(self, Sampler::Adaptive { .. } | Sampler::Frameskip { .. })
    }

    /// The start frame of item `local` (`0..items_per_video(len)`) of a video of `len` frames.
    ///
    /// Adaptive and frameskip draw `s` uniformly from `[0, len−1]` with [`uniform_below`] (exactly one draw from
    /// `rng`); consecutive returns `local`; uniform returns 0. Other samplers do not touch `rng`.
    pub fn start(
        &self,
        len: usize,
        local: usize,
        rng: &mut impl RngCore,
    ) -> Result<usize, SamplerError> {
        if len == 0 {
            return Err(SamplerError::EmptyVideo);
        }
        Ok(match self {
            Sampler::Adaptive { .. } | Sampler::Frameskip { .. } => {
                uniform_below(rng, len as u64) as usize
            }
            Sampler::Consecutive { .. } => local.min(len - 1),
            Sampler::Uniform { .. } => 0,
        })
    }

    /// The `T` absolute frame indices of the clip starting at `start` in a video of `len` frames (formulas on
    /// the variants). `start` is clamped to `len − 1`; `len = 0` is an error.
    pub fn indices(&self, len: usize, start: usize) -> Result<Vec<usize>, SamplerError> {
        self.validate()?;
        if len == 0 {
            return Err(SamplerError::EmptyVideo);
        }
        let last = len - 1;
        let s = start.min(last);
        let t = self.frames();
        Ok(match *self {
            Sampler::Adaptive { .. } => spread(s, len - s, t),
            Sampler::Uniform { .. } => spread(0, len, t),
            Sampler::Consecutive { .. } => (0..t).map(|i| (s + i).min(last)).collect(),
            Sampler::Frameskip { skip, .. } => (0..t)
                .map(|i| s.saturating_add(i.saturating_mul(skip)).min(last))
                .collect(),
        })
    }
}

/// `offset + ⌊i·(n−1)/(t−1)⌋` for `i = 0..t−2`, then `offset + n − 1` (AVDC's `int(i*(N-1)/(T-1))`; for
/// non-negative integers truncation and floor division agree).
fn spread(offset: usize, n: usize, t: usize) -> Vec<usize> {
    let mut out: Vec<usize> = (0..t - 1).map(|i| offset + i * (n - 1) / (t - 1)).collect();
    out.push(offset + n - 1);
    out
}

/// A uniform integer in `[0, n)` from `rng` (`n ≥ 1`), by Lemire's multiply-and-reject method: take a 64-bit
/// word `x`, form the 128-bit product `x·n`; accept when its low half is `≥ (2^64 − n) mod n`, and return the
/// high half. Written out here (not `rand::Rng::random_range`) so the stream of draws is fixed by this crate, not
/// by a dependency's version.
pub fn uniform_below(rng: &mut impl RngCore, n: u64) -> u64 {
    debug_assert!(n > 0);
    if n <= 1 {
        return 0;
    }
    let threshold = n.wrapping_neg() % n;
    loop {
        let m = u128::from(rng.next_u64()) * u128::from(n);
        if (m as u64) >= threshold {
            return (m >> 64) as u64;
        }
    }
}

/// Maps the items of an epoch (before shuffling) to `(video, local item)`: videos in dataset order, each
/// contributing [`Sampler::items_per_video`] consecutive items.
#[derive(Debug, Clone)]
pub struct ItemIndex {
    /// `starts[v]` = first item of video `v`; one extra entry holding the total.
    starts: Vec<u64>,
}

impl ItemIndex {
    /// Builds the index for videos of the given lengths.
    pub fn new(sampler: &Sampler, lengths: &[usize]) -> ItemIndex {
        let mut starts = Vec::with_capacity(lengths.len() + 1);
        let mut acc = 0u64;
        for &len in lengths {
            starts.push(acc);
            acc += sampler.items_per_video(len) as u64;
        }
        starts.push(acc);
        ItemIndex { starts }
    }

    /// Items per epoch.
    pub fn len(&self) -> u64 {
        self.starts.last().copied().unwrap_or(0)
    }

    /// Whether an epoch has no items.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// `(video, local item)` of `item` (`< len()`), by binary search over the per-video starts.
    pub fn locate(&self, item: u64) -> Option<(usize, usize)> {
        if item >= self.len() {
            return None;
        }
        // The last video whose first item is <= item (videos contributing 0 items are skipped over).
        let v = self.starts.partition_point(|&s| s <= item) - 1;
        Some((v, (item - self.starts[v]) as usize))
    }
}
