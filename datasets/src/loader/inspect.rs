//! What `avdc-data sample` shows: the clips the loader would train on, as JSON lines and as PNG strips.
//!
//! Why: the sampler formulas and crops decide what the model learns, and a wrong frame order or crop is
//! invisible in a loss curve. This module plans samples with the very [`Plan`] the loader uses (same seed, same
//! epoch order, same draws) and renders them with the same preprocessing, so what it shows is exactly what
//! training gets.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::LoaderError;
use super::plan::{Plan, SampleSpec, VideoShape};
use crate::codec;
use crate::manifest::write_atomic;
use crate::sampler::{Sampler, SamplerError};
use crate::shard::Dataset;
use crate::transform::{Preprocess, Scratch};

/// What to sample.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleOptions {
    /// The sampler.
    pub sampler: Sampler,
    /// Samples to show: positions `0..count` of the training order, continuing into later epochs.
    pub count: usize,
    /// The loader seed.
    pub seed: u64,
    /// Shuffle as training does (default in the command line); `false` shows videos in dataset order.
    pub shuffle: bool,
    /// Preprocessing for the PNG strips (and the crop fields); `None` shows stored frames uncropped.
    pub preprocess: Option<Preprocess>,
}

/// One printed sample. `indices` are absolute frame numbers; the first is the conditioning frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SampleLine {
    /// Global video index.
    pub video: usize,
    /// Frames in the video.
    pub length: usize,
    /// The sampler's start frame.
    pub start: usize,
    /// The clip's frame indices.
    pub indices: Vec<usize>,
    /// The video's id.
    pub video_id: String,
    /// The video's task text.
    pub task: String,
}

/// Errors of the `sample` command.
#[derive(Debug, thiserror::Error)]
pub enum InspectError {
    /// Planning or reading failed.
    #[error(transparent)]
    Loader(#[from] LoaderError),
    /// Writing a strip failed.
    #[error("writing {path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// The plan `avdc-data sample` uses: the loader's, over every video of `dataset`.
pub fn plan_for(dataset: &Dataset, opts: &SampleOptions) -> Result<Plan, LoaderError> {
    let mut shapes = Vec::with_capacity(dataset.len());
    for (video, m) in dataset.metas().iter().enumerate() {
        if m.num_frames == 0 {
            return Err(super::PlanError::Sampler {
                video,
                source: SamplerError::EmptyVideo,
            }
            .into());
        }
        shapes.push(VideoShape {
            length: m.num_frames as usize,
            width: m.width,
            height: m.height,
        });
    }
    let pre = opts.preprocess.unwrap_or_default();
    Ok(Plan::new(
        opts.sampler,
        pre,
        opts.seed,
        opts.shuffle,
        shapes,
    )?)
}

/// The first `opts.count` samples of the training order (epoch 0 first, then epoch 1, ...).
pub fn sample_specs(
    dataset: &Dataset,
    opts: &SampleOptions,
) -> Result<Vec<SampleSpec>, LoaderError> {
    let plan = plan_for(dataset, opts)?;
    let n = plan.epoch_len();
    if n == 0 {
        return Err(LoaderError::Empty {
            dir: dataset.dir().display().to_string(),
            reason: "no videos".into(),
        });
    }
    let mut out = Vec::with_capacity(opts.count);
    let mut order: Option<(u64, Vec<u64>)> = None;
    for i in 0..opts.count as u64 {
        let (epoch, position) = (i / n, i % n);
        if order.as_ref().is_none_or(|(e, _)| *e != epoch) {
            order = Some((epoch, plan.order(epoch)));
        }
        let o = order
            .as_ref()
            .map(|(_, o)| o.as_slice())
            .unwrap_or_default();
        out.push(plan.sample(epoch, position, o)?.0);
    }
    Ok(out)
}

/// [`SampleLine`]s of specs (adds the id and task of each video).
pub fn sample_lines(dataset: &Dataset, specs: &[SampleSpec]) -> Vec<SampleLine> {
    specs
        .iter()
        .map(|s| {
            let m = &dataset.metas()[s.video];
            SampleLine {
                video: s.video,
                length: s.length,
                start: s.start,
                indices: s.indices.clone(),
                video_id: m.video_id.clone(),
                task: m.task.clone(),
            }
        })
        .collect()
}

/// The clip of `spec` preprocessed as training does, frames side by side (first = conditioning frame), as
/// `(width, height, RGB8)`.
pub fn clip_strip(
    dataset: &Dataset,
    plan: &Plan,
    spec: &SampleSpec,
) -> Result<(u32, u32, Vec<u8>), LoaderError> {
    let (_, geom) = plan.item_sample(spec.epoch, spec.position, spec.item)?;
    let (w, h) = (geom.output.width as usize, geom.output.height as usize);
    let t = spec.indices.len();
    let mut strip = vec![0u8; t * w * h * 3];
    let mut scratch = Scratch::default();
    for (slot, &f) in spec.indices.iter().enumerate() {
        let img = dataset
            .decode_frame(spec.video, f)
            .map_err(|source| LoaderError::Shard {
                video: spec.video,
                source,
            })?;
        let view = crate::transform::RgbView::of_image(&img);
        let px =
            geom.frame_to_rgb8(view, &mut scratch)
                .map_err(|source| LoaderError::Transform {
                    video: spec.video,
                    frame: f,
                    source,
                })?;
        for y in 0..h {
            let dst = (y * t * w + slot * w) * 3;
            strip[dst..dst + w * 3].copy_from_slice(&px[y * w * 3..(y + 1) * w * 3]);
        }
    }
    Ok(((t * w) as u32, h as u32, strip))
}

/// Writes the strip of each spec as `<out>/sample-<i:05>-video-<v>.png` (atomically), returning the paths.
pub fn write_strips(
    dataset: &Dataset,
    opts: &SampleOptions,
    specs: &[SampleSpec],
    out: &Path,
) -> Result<Vec<PathBuf>, InspectError> {
    let plan = plan_for(dataset, opts)?;
    std::fs::create_dir_all(out).map_err(|e| InspectError::Write {
        path: out.to_path_buf(),
        reason: e.to_string(),
    })?;
    let mut paths = Vec::with_capacity(specs.len());
    for (i, spec) in specs.iter().enumerate() {
        let path = out.join(format!("sample-{i:05}-video-{}.png", spec.video));
        let (w, h, px) = clip_strip(dataset, &plan, spec)?;
        let werr = |reason: String| InspectError::Write {
            path: path.clone(),
            reason,
        };
        let img =
            image::RgbImage::from_raw(w, h, px).ok_or_else(|| werr("strip buffer size".into()))?;
        let png = codec::encode_png(&img).map_err(|e| werr(e.to_string()))?;
        write_atomic(&path, &png).map_err(|e| werr(e.to_string()))?;
        paths.push(path);
    }
    Ok(paths)
}
