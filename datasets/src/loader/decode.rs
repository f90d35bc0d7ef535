//! Filling one sample's slots of a batch: read the frames of a clip from the shards and preprocess them.
//!
//! Why separate: this is the only code that touches frame bytes, so the zero-copy rule lives here. A `raw` frame
//! is handed to the transform as a view straight into the shard's memory map (no copy, no decode); PNG/JPEG
//! frames are decoded with the one decoder of [`crate::codec`]. A frame index that appears several times in a
//! clip (AVDC's samplers repeat the last frame) is read and preprocessed once and then copied.

use std::mem::MaybeUninit;

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, RwLock};

use crate::codec;
use crate::schema::Codec;
use crate::shard::Dataset;
use crate::transform::{ClipGeometry, RgbView, Scratch};

use super::LoaderError;
use super::plan::SampleSpec;

/// `(video, start)` → the clip's preprocessed RGB8 frames, one after the other.
type ClipMap = HashMap<(usize, usize), Arc<[u8]>>;

/// Preprocessed RGB8 clips of deterministic samples, keyed by `(video, start)`, filled until `budget` bytes are
/// held and never evicted (so the contents, and the hit pattern, do not depend on thread timing beyond which
/// clips got in first; the pixels a hit returns are the ones a miss computes).
#[derive(Debug)]
pub(crate) struct ClipCache {
    clips: RwLock<ClipMap>,
    held: AtomicU64,
    budget: u64,
}

impl ClipCache {
    /// An empty cache that holds at most `budget` bytes.
    pub(crate) fn new(budget: u64) -> ClipCache {
        ClipCache {
            clips: RwLock::new(HashMap::new()),
            held: AtomicU64::new(0),
            budget,
        }
    }

    fn get(&self, key: (usize, usize)) -> Option<Arc<[u8]>> {
        self.clips.read().ok()?.get(&key).cloned()
    }

    fn insert(&self, key: (usize, usize), clip: Arc<[u8]>) {
        let n = clip.len() as u64;
        if self.held.load(Ordering::Relaxed) + n > self.budget {
            return;
        }
        if let Ok(mut map) = self.clips.write()
            && !map.contains_key(&key)
            && self.held.load(Ordering::Relaxed) + n <= self.budget
        {
            self.held.fetch_add(n, Ordering::Relaxed);
            map.insert(key, clip);
        }
    }
}

/// [`fill_sample`] through a [`ClipCache`] (deterministic samples only): a hit converts the cached RGB8 clip,
/// a miss reads and preprocesses the clip to RGB8, stores it, then converts it. Same output as `fill_sample`.
pub(crate) fn fill_sample_cached(
    dataset: &Dataset,
    spec: &SampleSpec,
    geom: &ClipGeometry,
    cache: &ClipCache,
    cond: &mut [MaybeUninit<f32>],
    future: &mut [MaybeUninit<f32>],
    scratch: &mut Scratch,
) -> Result<(), LoaderError> {
    let key = (spec.video, spec.start);
    let (w, h) = (geom.output.width as usize, geom.output.height as usize);
    let frame_bytes = w * h * 3;
    let clip = match cache.get(key) {
        Some(c) => c,
        None => {
            let video = spec.video;
            let row = dataset
                .row(video)
                .map_err(|source| LoaderError::Shard { video, source })?;
            let mut clip = Vec::with_capacity(frame_bytes * spec.indices.len());
            for &t in &spec.indices {
                let img = row.decode_frame(t).map_err(|source| LoaderError::Decode {
                    video,
                    at: dataset.location(video),
                    frame: t,
                    source,
                })?;
                let view = RgbView::of_image(&img);
                let px =
                    geom.frame_to_rgb8(view, scratch)
                        .map_err(|source| LoaderError::Transform {
                            video,
                            frame: t,
                            source,
                        })?;
                clip.extend_from_slice(&px);
            }
            let clip: Arc<[u8]> = clip.into();
            cache.insert(key, clip.clone());
            clip
        }
    };
    let frame_len = geom.frame_len();
    for slot in 0..spec.indices.len() {
        let px = &clip[slot * frame_bytes..(slot + 1) * frame_bytes];
        let view = RgbView::packed(px, w, h).ok_or(LoaderError::Transform {
            video: spec.video,
            frame: spec.indices[slot],
            source: crate::transform::TransformError::OutputSize {
                len: px.len(),
                expected: frame_bytes,
            },
        })?;
        crate::transform::rgb8_to_chw_uninit(view, slot_mut(cond, future, frame_len, slot))
            .map_err(|source| LoaderError::Transform {
                video: spec.video,
                frame: spec.indices[slot],
                source,
            })?;
    }
    Ok(())
}

/// Writes sample `spec`'s conditioning frame into `cond` (`[3, H, W]`) and its other frames into `future`
/// (`[(T−1)·3, H, W]`, frame-major). On `Ok`, every element of both has been written (each slot is either
/// preprocessed by `frame_to_chw_uninit`, which writes all of it, or copied from a slot written before).
pub(crate) fn fill_sample(
    dataset: &Dataset,
    spec: &SampleSpec,
    geom: &ClipGeometry,
    cond: &mut [MaybeUninit<f32>],
    future: &mut [MaybeUninit<f32>],
    scratch: &mut Scratch,
) -> Result<(), LoaderError> {
    let video = spec.video;
    let shard_err = |source| LoaderError::Shard { video, source };
    let row = dataset.row(video).map_err(shard_err)?;
    let codec = row.codec();
    let (w, h) = (row.meta().width as usize, row.meta().height as usize);
    let frame_len = geom.frame_len();
    let mut done: Vec<(usize, usize)> = Vec::with_capacity(spec.indices.len()); // (frame index, slot)
    for (slot, &t) in spec.indices.iter().enumerate() {
        if let Some(&(_, first)) = done.iter().find(|(ft, _)| *ft == t) {
            copy_slot(cond, future, frame_len, first, slot);
            continue;
        }
        let bytes = row.frame(t).ok_or(LoaderError::Shard {
            video,
            source: crate::shard::ShardError::OutOfRange {
                what: "frame",
                index: t as u64,
                len: row.num_frames() as u64,
            },
        })?;
        let out = slot_mut(cond, future, frame_len, slot);
        let transform_err = |source| LoaderError::Transform {
            video,
            frame: t,
            source,
        };
        match codec {
            Codec::Raw => {
                let view = RgbView::packed(bytes, w, h).ok_or_else(|| LoaderError::Decode {
                    video,
                    at: dataset.location(video),
                    frame: t,
                    source: codec::CodecError::RawLength {
                        len: bytes.len(),
                        width: w as u32,
                        height: h as u32,
                        expected: w * h * 3,
                    },
                })?;
                geom.frame_to_chw_uninit(view, out, scratch)
                    .map_err(transform_err)?;
            }
            Codec::Png | Codec::Jpeg { .. } => {
                let img = codec::decode_rgb8(bytes).map_err(|source| LoaderError::Decode {
                    video,
                    at: dataset.location(video),
                    frame: t,
                    source,
                })?;
                geom.frame_to_chw_uninit(RgbView::of_image(&img), out, scratch)
                    .map_err(transform_err)?;
            }
        }
        done.push((t, slot));
    }
    Ok(())
}

/// Slot 0 is the conditioning frame, slot `s ≥ 1` is future frame `s − 1`.
fn slot_mut<'a>(
    cond: &'a mut [MaybeUninit<f32>],
    future: &'a mut [MaybeUninit<f32>],
    frame_len: usize,
    slot: usize,
) -> &'a mut [MaybeUninit<f32>] {
    if slot == 0 {
        cond
    } else {
        &mut future[(slot - 1) * frame_len..slot * frame_len]
    }
}

/// Copies an already written slot (`from`) to another (`to`).
fn copy_slot(
    cond: &mut [MaybeUninit<f32>],
    future: &mut [MaybeUninit<f32>],
    frame_len: usize,
    from: usize,
    to: usize,
) {
    match (from, to) {
        (0, t) => future[(t - 1) * frame_len..t * frame_len].copy_from_slice(cond),
        (f, 0) => cond.copy_from_slice(&future[(f - 1) * frame_len..f * frame_len]),
        (f, t) => future.copy_within((f - 1) * frame_len..f * frame_len, (t - 1) * frame_len),
    }
}
