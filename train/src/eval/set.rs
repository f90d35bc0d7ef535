//! Frozen evaluation sets: the exact clips an evaluation scores, as a JSON file.
//!
//! Why: clips drawn on the fly make two evaluations comparable only if every input of the draw (dataset order,
//! sampler, crop, seed, count) is the same, and nothing checks that. An eval set writes the outcome of the draw
//! down — for every clip the video (index and id), its task, the conditioning frame, the predicted frames'
//! indices and the crop window — together with the sampler and preprocessing, and the dataset's videos digest
//! ([`avdc_datasets::Dataset::videos_digest`]). An evaluation with a set decodes exactly those frames and
//! refuses a dataset whose digest differs, so checkpoints, runs and machines are scored on the same clips.
//!
//! Drawing: the clips are the first `count` of the evaluation order of the chosen videos — epoch after epoch in
//! dataset order (no shuffle), each clip's start frame and crop drawn from `(seed, epoch, item)` by the
//! loader's own [`avdc_datasets::loader::Plan`], so the same arguments give the same set.
//!
//! The set's digest (sha256 of its canonical JSON, [`EvalSet::digest`]) identifies it in reports. The
//! dataset's `shards_digest` (over the manifest's shard checksums) is recorded as well: a dataset with the same
//! videos stored differently (re-encoded, re-sharded) is accepted with a warning, since lossy re-encoding
//! changes pixels.

use std::path::Path;
use std::sync::Arc;

use avdc_datasets::Dataset;
use avdc_datasets::loader::{BatchBuilder, Cursor, LoaderConfig};
use avdc_datasets::sampler::Sampler;
use avdc_datasets::transform::{ClipGeometry, CropChoice, Preprocess, RgbView, Scratch, Size};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::trainer::TrainError;
use crate::trainer::config::RunConfig;
use crate::trainer::data::holdout_videos;

/// The `format` of an eval-set file.
pub const FORMAT: &str = "avdc-eval-set/1";

/// The file name an evaluation writes the set it built under, in its output folder.
pub const FILE: &str = "eval-set.json";

/// Which dataset a set was drawn from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetDataset {
    /// [`Dataset::videos_digest`]: every video's id, frame count, size and task, in order.
    pub videos_digest: String,
    /// Number of videos in the dataset.
    pub videos: usize,
    /// sha256 over the manifest's shard checksums, in order (how the videos are stored).
    pub shards_digest: String,
}

/// A crop window `(x, y, width, height)` in the input-resized frame (before the final resize).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Crop {
    /// Left column.
    pub x: u32,
    /// Top row.
    pub y: u32,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
}

/// One clip of a set.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalClip {
    /// Global video index in the dataset.
    pub video: usize,
    /// The video's id.
    pub video_id: String,
    /// The video's task text.
    pub task: String,
    /// Index of the conditioning (first) frame.
    pub cond_frame: usize,
    /// Indices of the frames to predict, in order.
    pub frames: Vec<usize>,
    /// The crop window.
    pub crop: Crop,
}

/// A frozen evaluation set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalSet {
    /// [`FORMAT`].
    pub format: String,
    /// The dataset drawn from.
    pub dataset: SetDataset,
    /// The sampler that chose the frames.
    pub sampler: Sampler,
    /// The preprocessing of every frame.
    pub preprocess: Preprocess,
    /// Size of every preprocessed frame.
    pub frame_size: Size,
    /// Seed of the draw.
    pub seed: u64,
    /// Which videos the clips come from, in words.
    pub videos: String,
    /// The clips, in evaluation order.
    pub clips: Vec<EvalClip>,
}

/// Which videos a set draws from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VideoChoice {
    /// The held-out split of `data.holdout_every` (all videos, said so, when it holds none out).
    Holdout,
    /// Every video.
    All,
}

/// The videos of a `n`-video dataset that `choice` selects under `holdout_every`, and the selection in words.
pub fn select_videos(n: usize, holdout_every: usize, choice: VideoChoice) -> (Vec<usize>, String) {
    match choice {
        VideoChoice::Holdout => {
            let h = holdout_videos(n, holdout_every);
            if h.is_empty() {
                (
                    (0..n).collect(),
                    "all videos of the training dataset (the run holds none out: this measures fit, not generalisation)".into(),
                )
            } else {
                let k = h.len();
                (
                    h,
                    format!(
                        "held-out split of the training dataset: every {holdout_every}-th video ({k} of {n})"
                    ),
                )
            }
        }
        VideoChoice::All => ((0..n).collect(), format!("all {n} videos of the dataset")),
    }
}

fn shards_digest(ds: &Dataset) -> String {
    let sums: Vec<&str> = ds
        .manifest()
        .shards
        .iter()
        .map(|s| s.sha256.as_str())
        .collect();
    crate::trainer::config::table::hash(&sums)
}

fn bad(path: &Path, reason: String) -> TrainError {
    TrainError::BadState {
        path: path.to_path_buf(),
        reason,
    }
}

impl EvalSet {
    /// Draws the first `count` clips of `videos` (see the module doc).
    pub fn build(
        dataset: Arc<Dataset>,
        sampler: Sampler,
        preprocess: Preprocess,
        (videos, description): (Vec<usize>, String),
        count: usize,
        seed: u64,
    ) -> Result<EvalSet, TrainError> {
        let mut l = LoaderConfig::new(sampler, preprocess, 1);
        l.videos = Some(videos);
        l.shuffle = false;
        l.random_draws = true;
        l.seed = seed;
        l.threads = 1;
        let mut b = BatchBuilder::new(Arc::clone(&dataset), &l)?;
        let frame_size = b.frame_size();
        let metas = dataset.metas();
        let mut clips = Vec::with_capacity(count);
        let mut cursor = Cursor::default();
        while clips.len() < count {
            let Some((step, specs)) = b.specs(cursor)? else {
                break;
            };
            cursor = step.next;
            for s in specs {
                let m = &metas[s.video];
                clips.push(EvalClip {
                    video: s.video,
                    video_id: m.video_id.clone(),
                    task: m.task.clone(),
                    cond_frame: s.indices[0],
                    frames: s.indices[1..].to_vec(),
                    crop: Crop {
                        x: s.crop.0,
                        y: s.crop.1,
                        width: s.crop_size.0,
                        height: s.crop_size.1,
                    },
                });
            }
        }
        clips.truncate(count);
        Ok(EvalSet {
            format: FORMAT.into(),
            dataset: SetDataset {
                videos_digest: dataset.videos_digest(),
                videos: dataset.len(),
                shards_digest: shards_digest(&dataset),
            },
            sampler,
            preprocess,
            frame_size,
            seed,
            videos: description,
            clips,
        })
    }

    /// sha256 (hex) of the set's canonical JSON: what reports cite.
    pub fn digest(&self) -> String {
        crate::trainer::config::table::hash(self)
    }

    /// Frames per clip, the conditioning frame included (`T`).
    pub fn clip_frames(&self) -> usize {
        self.sampler.frames()
    }

    /// Reads and checks a set file (format, and every clip has `T − 1` frames to predict).
    pub fn read(path: &Path) -> Result<EvalSet, TrainError> {
        let text = std::fs::read_to_string(path).map_err(|source| TrainError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let set: EvalSet =
            serde_json::from_str(&text).map_err(|e| bad(path, format!("not an eval set ({e})")))?;
        if set.format != FORMAT {
            return Err(bad(
                path,
                format!(
                    "eval-set format {:?}, this version reads {FORMAT:?}",
                    set.format
                ),
            ));
        }
        let t = set.clip_frames();
        if let Some((i, c)) = set
            .clips
            .iter()
            .enumerate()
            .find(|(_, c)| c.frames.len() + 1 != t)
        {
            return Err(bad(
                path,
                format!(
                    "clip {i} has {} frames to predict, its sampler gives {}",
                    c.frames.len(),
                    t - 1
                ),
            ));
        }
        if set.clips.is_empty() {
            return Err(bad(path, "the set has no clips".into()));
        }
        Ok(set)
    }

    /// Writes the set as pretty JSON (atomically).
    pub fn write(&self, path: &Path) -> Result<(), TrainError> {
        let mut text = serde_json::to_string_pretty(self).map_err(|e| bad(path, e.to_string()))?;
        text.push('\n');
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|source| TrainError::Io {
                path: parent.to_path_buf(),
                source,
            })?;
        }
        crate::trainer::write_file(path, text.as_bytes())
    }

    /// Refuses a dataset that is not the one the set was drawn from (another videos digest, or a clip whose
    /// video or frames it lacks). Returns warnings (the same videos stored differently).
    pub fn check_dataset(
        &self,
        ds: &Dataset,
        set_path: &Path,
        data_path: &Path,
    ) -> Result<Vec<String>, TrainError> {
        let digest = ds.videos_digest();
        if digest != self.dataset.videos_digest {
            return Err(bad(
                set_path,
                format!(
                    "drawn from another dataset: its videos digest is {}, {} has {} ({} videos here, {} in the set's); \
evaluate on the dataset the set was made from, or make a set of this one with `avdc-data eval-set`",
                    crate::trainer::short_digest(&self.dataset.videos_digest),
                    data_path.display(),
                    crate::trainer::short_digest(&digest),
                    ds.len(),
                    self.dataset.videos
                ),
            ));
        }
        let metas = ds.metas();
        for (i, c) in self.clips.iter().enumerate() {
            let Some(m) = metas.get(c.video).filter(|m| m.video_id == c.video_id) else {
                return Err(bad(
                    set_path,
                    format!(
                        "clip {i}: video {} (`{}`) is not in {}",
                        c.video,
                        c.video_id,
                        data_path.display()
                    ),
                ));
            };
            if let Some(&f) = std::iter::once(&c.cond_frame)
                .chain(&c.frames)
                .find(|&&f| f >= m.num_frames as usize)
            {
                return Err(bad(
                    set_path,
                    format!(
                        "clip {i}: frame {f} of video {} (`{}`), which has {} frames",
                        c.video, c.video_id, m.num_frames
                    ),
                ));
            }
        }
        let mut warnings = Vec::new();
        let here = shards_digest(ds);
        if here != self.dataset.shards_digest {
            warnings.push(format!(
                "{} holds the set's videos, stored differently (shards digest {} here, {} when the set was made): \
re-encoded frames can change the scores",
                data_path.display(),
                crate::trainer::short_digest(&here),
                crate::trainer::short_digest(&self.dataset.shards_digest)
            ));
        }
        Ok(warnings)
    }

    /// Refuses a run whose model takes other clips than the set holds (frames per clip, frame size).
    pub fn check_run(&self, cfg: &RunConfig, set_path: &Path) -> Result<(), TrainError> {
        let t = self.clip_frames();
        if t != cfg.model.sample_per_seq {
            return Err(bad(
                set_path,
                format!(
                    "clips of {t} frames, the run's model takes {} (model.sample_per_seq)",
                    cfg.model.sample_per_seq
                ),
            ));
        }
        let s = self.frame_size;
        if [s.height as usize, s.width as usize] != cfg.model.image_size {
            return Err(bad(
                set_path,
                format!(
                    "frames of {}x{} (WxH), the run's model takes {:?} (HxW, model.image_size)",
                    s.width, s.height, cfg.model.image_size
                ),
            ));
        }
        Ok(())
    }

    /// The preprocessing geometry of clip `i` (its stored size, the set's steps, its crop window).
    fn geometry(&self, ds: &Dataset, i: usize) -> Result<ClipGeometry, String> {
        let c = &self.clips[i];
        let m = ds.meta(c.video).map_err(|e| e.to_string())?;
        let g = self
            .preprocess
            .geometry(m.width, m.height, CropChoice::Center)
            .map_err(|e| e.to_string())?;
        let (_, _, size) = g.window;
        let Crop {
            x,
            y,
            width,
            height,
        } = c.crop;
        if (width, height) != (size.width, size.height) {
            return Err(format!(
                "clip {i}: crop {width}x{height}, the set's preprocessing crops {size}"
            ));
        }
        if x + width > g.input.width || y + height > g.input.height {
            return Err(format!(
                "clip {i}: crop at ({x}, {y}) of {width}x{height} leaves the {} frame",
                g.input
            ));
        }
        if g.output != self.frame_size {
            return Err(format!(
                "clip {i}: preprocessed to {}, the set says {}",
                g.output, self.frame_size
            ));
        }
        Ok(ClipGeometry {
            window: (x, y, size),
            ..g
        })
    }

    /// Decodes and preprocesses clips `range` into one batch.
    pub fn batch(
        &self,
        ds: &Dataset,
        range: std::ops::Range<usize>,
        set_path: &Path,
    ) -> Result<ClipBatch, TrainError> {
        let (w, h) = (
            self.frame_size.width as usize,
            self.frame_size.height as usize,
        );
        let frame_len = 3 * w * h;
        let f = self.clip_frames() - 1;
        let n = range.len();
        let mut x = vec![0f32; n * f * frame_len];
        let mut x_cond = vec![0f32; n * frame_len];
        x_cond
            .par_chunks_mut(frame_len)
            .zip(x.par_chunks_mut(f * frame_len))
            .zip(range.clone())
            .try_for_each_init(Scratch::default, |scratch, ((cond, future), i)| {
                let geom = self.geometry(ds, i).map_err(|r| bad(set_path, r))?;
                let c = &self.clips[i];
                let slots = std::iter::once((c.cond_frame, &mut cond[..]))
                    .chain(c.frames.iter().copied().zip(future.chunks_mut(frame_len)));
                for (frame, out) in slots {
                    let img =
                        ds.decode_frame(c.video, frame)
                            .map_err(|source| TrainError::Data {
                                path: ds.dir().to_path_buf(),
                                source: Box::new(source),
                            })?;
                    geom.frame_to_chw(RgbView::of_image(&img), out, scratch)
                        .map_err(|e| {
                            bad(
                                set_path,
                                format!("clip {i}, video {}, frame {frame}: {e}", c.video),
                            )
                        })?;
                }
                Ok::<(), TrainError>(())
            })?;
        Ok(ClipBatch {
            x,
            x_shape: [n, 3 * f, h, w],
            x_cond,
            x_cond_shape: [n, 3, h, w],
            tasks: range.map(|i| self.clips[i].task.clone()).collect(),
        })
    }
}

/// Clips of a set, decoded: the layout of [`avdc_datasets::loader::Batch`].
#[derive(Debug, Clone, PartialEq)]
pub struct ClipBatch {
    /// Frames to predict, `[B, 3F, H, W]` frame-major, on [0, 1].
    pub x: Vec<f32>,
    /// `[B, 3F, H, W]`.
    pub x_shape: [usize; 4],
    /// Conditioning frames, `[B, 3, H, W]`.
    pub x_cond: Vec<f32>,
    /// `[B, 3, H, W]`.
    pub x_cond_shape: [usize; 4],
    /// Task texts.
    pub tasks: Vec<String>,
}
