//! `avdc-sample`: one video from a first frame and a text, with exactly the preprocessing of training
//! (the preset's centred crop / resize, [`avdc_datasets::transform::preprocess_image`]), written as an animated
//! GIF and a PNG strip (conditioning frame first).

use std::path::{Path, PathBuf};

use avdc_datasets::transform::{RgbView, preprocess_image};
use burn::tensor::Device;

use super::TrainError;
use super::generate::generate;
use super::load::{WeightsChoice, open_checkpoint};
use super::milestone::with_cond;
use super::text::build_embedder;
use crate::diffusion::GaussianDiffusion;
use crate::report::{write_gif, write_strip};

/// What to generate.
#[derive(Debug, Clone)]
pub struct SampleOptions {
    /// Run folder or checkpoint folder.
    pub checkpoint: PathBuf,
    /// First frame (any size; preprocessed like training frames).
    pub image: PathBuf,
    /// Task text.
    pub text: String,
    /// Output GIF (a PNG strip is written beside it).
    pub out: PathBuf,
    /// Sampling steps (default: the run's `sample.steps`, else its `diffusion.sampling_timesteps`).
    pub steps: Option<usize>,
    /// Guidance weight (default: the run's `sample.guidance`).
    pub guidance: Option<f64>,
    /// EMA or online weights.
    pub weights: WeightsChoice,
    /// Noise seed.
    pub seed: u64,
    /// The device.
    pub device: Device,
}

/// The files written.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleFiles {
    /// The GIF.
    pub gif: PathBuf,
    /// The PNG strip.
    pub png: PathBuf,
    /// Frames generated (without the conditioning frame).
    pub frames: usize,
    /// The text encoder identity.
    pub text_encoder: String,
}

/// Generates the video.
pub fn sample(opts: &SampleOptions) -> Result<SampleFiles, TrainError> {
    if opts
        .out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        return Err(TrainError::Io {
            path: opts.out.clone(),
            source: std::io::Error::other(
                "--out names the GIF (the PNG strip is written beside it): use a .gif name",
            ),
        });
    }
    super::eval::check_guidance(opts.guidance)?;
    let loaded = open_checkpoint(&opts.checkpoint, opts.weights, &opts.device)?;
    super::eval::warn_skipped(&loaded.skipped);
    let cfg = &loaded.config;
    super::eval::check_steps("--steps", opts.steps, cfg)?;
    let img = image::open(&opts.image)
        .map_err(|e| TrainError::Io {
            path: opts.image.clone(),
            source: std::io::Error::other(e),
        })?
        .to_rgb8();
    let view = RgbView::of_image(&img);
    let (cond, size) =
        preprocess_image(&cfg.data.preprocess, view).map_err(|e| TrainError::Io {
            path: opts.image.clone(),
            source: std::io::Error::other(e),
        })?;
    let (oh, ow) = (size.height as usize, size.width as usize);
    let diffusion = GaussianDiffusion::new(cfg.diffusion.clone())?;
    let (mut embedder, _) = build_embedder(&cfg.text, &cfg.data.path, &opts.device)?;
    let frames = cfg.model.sample_per_seq - 1;
    let pred = generate(
        &loaded.model,
        &diffusion,
        &mut embedder,
        &cond,
        [1, 3, oh, ow],
        std::slice::from_ref(&opts.text),
        frames,
        opts.steps.unwrap_or(cfg.sample_steps()),
        opts.guidance.unwrap_or(cfg.sample.guidance),
        opts.seed,
        &opts.device,
    )?;
    let video = with_cond(&cond, &pred, frames, oh, ow);
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |source| TrainError::Io { path: p, source }
    };
    if let Some(parent) = opts.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    let scale = (256 / ow.max(oh)).max(1) as u32;
    write_gif(&opts.out, &video, scale, 250).map_err(io(&opts.out))?;
    let png = opts.out.with_extension("png");
    write_strip(&png, &[&video], scale).map_err(io(&png))?;
    Ok(SampleFiles {
        gif: opts.out.clone(),
        png,
        frames,
        text_encoder: embedder.identity().to_string(),
    })
}
