//! Milestone samples: at `train.sample_every` steps, the EMA model generates the fixed validation clips
//! (held-out videos when the run holds any out, else training videos; start frame 0, centred crop) and the
//! trainer writes `RUN/samples/step-<N>.png` (per clip: ground truth row, then prediction row) and
//! `step-<N>.gif` (ground truth | prediction, side by side, animated).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use avdc_datasets::Dataset;
use avdc_text::TextEmbedder;
use burn::tensor::Device;

use super::TrainError;
use super::config::RunConfig;
use super::data::{eval_batches, holdout_videos, train_videos};
use crate::diffusion::GaussianDiffusion;
use crate::generate::generate;
use crate::model::AvdcUnet;
use crate::report::{Video, write_gif, write_strip};

/// A clip for display: the conditioning frame followed by `frames` frames (`[3(F+1), H, W]` frame-major).
pub fn with_cond(cond: &[f32], future: &[f32], frames: usize, h: usize, w: usize) -> Video {
    let mut data = cond.to_vec();
    data.extend_from_slice(future);
    Video::from_frame_major(&data, frames + 1, h, w)
}

/// Two videos side by side (same frame count and size).
pub fn side_by_side(a: &Video, b: &Video) -> Video {
    let (h, w) = (a.height, a.width);
    let frames = a
        .frames
        .iter()
        .zip(&b.frames)
        .map(|(fa, fb)| {
            let mut out = vec![0f32; 3 * h * 2 * w];
            for c in 0..3 {
                for y in 0..h {
                    let dst = c * h * 2 * w + y * 2 * w;
                    let src = c * h * w + y * w;
                    out[dst..dst + w].copy_from_slice(&fa[src..src + w]);
                    out[dst + w..dst + 2 * w].copy_from_slice(&fb[src..src + w]);
                }
            }
            out
        })
        .collect();
    Video {
        height: h,
        width: 2 * w,
        frames,
    }
}

/// Writes the milestone files of `step`; returns the PNG path (None when there is nothing to sample).
#[allow(clippy::too_many_arguments)]
pub fn write_milestone(
    run: &Path,
    cfg: &RunConfig,
    dataset: Arc<Dataset>,
    ema: &AvdcUnet,
    diffusion: &GaussianDiffusion,
    embedder: &mut TextEmbedder,
    device: &Device,
    step: u64,
) -> Result<Option<PathBuf>, TrainError> {
    let n = dataset.len();
    let mut videos = holdout_videos(n, cfg.data.holdout_every);
    if videos.is_empty() {
        videos = train_videos(n, cfg.data.holdout_every);
    }
    let batches = eval_batches(
        dataset,
        cfg,
        videos,
        cfg.sample.clips,
        cfg.sample.clips,
        false,
        0,
    )?;
    let Some(batch) = batches.into_iter().next() else {
        return Ok(None);
    };
    let frames = cfg.model.sample_per_seq - 1;
    let pred = generate(
        ema,
        diffusion,
        embedder,
        &batch.x_cond,
        batch.x_cond_shape,
        &batch.tasks,
        frames,
        cfg.sample_steps(),
        cfg.sample.guidance,
        cfg.train.seed,
        device,
    )?;
    let [b, c, h, w] = batch.x_shape;
    let dir = run.join("samples");
    std::fs::create_dir_all(&dir).map_err(|source| TrainError::Io {
        path: dir.clone(),
        source,
    })?;
    let mut rows = Vec::new();
    for i in 0..b {
        let cond = &batch.x_cond[i * 3 * h * w..(i + 1) * 3 * h * w];
        rows.push(with_cond(
            cond,
            &batch.x[i * c * h * w..(i + 1) * c * h * w],
            frames,
            h,
            w,
        ));
        rows.push(with_cond(
            cond,
            &pred[i * c * h * w..(i + 1) * c * h * w],
            frames,
            h,
            w,
        ));
    }
    let png = dir.join(format!("step-{step:010}.png"));
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| TrainError::Io { path, source }
    };
    write_strip(&png, &rows.iter().collect::<Vec<_>>(), cfg.sample.scale).map_err(io(&png))?;
    let gif = dir.join(format!("step-{step:010}.gif"));
    write_gif(
        &gif,
        &side_by_side(&rows[0], &rows[1]),
        cfg.sample.scale,
        250,
    )
    .map_err(io(&gif))?;
    Ok(Some(png))
}
