//! `avdc-sample`: videos from a first frame and a text, with exactly the preprocessing of training (the
//! preset's centred crop / resize, [`avdc_datasets::transform::preprocess_image`]), written as a PNG grid — a
//! row per draw, conditioning frame first, the ground truth on top when given — and an animated GIF of the
//! whole grid beside it, plus `<out>.json` recording the checkpoint, sampler and each row's seed.
//!
//! Why several draws: a diffusion model's single sample says little about the model (the original's users took
//! one bad draw for a bad model); `n` draws with seeds `seed, seed + 1, ...` show its spread. Row `i` is the
//! video `avdc-sample --n 1 --seed <seed + i>` gives, so any row can be reproduced alone.

use std::path::{Path, PathBuf};

use serde::Serialize;

use avdc_datasets::transform::{RgbView, preprocess_image};

use crate::checkpoint::{ModelSampling, WeightsChoice};
use crate::diffusion::GaussianDiffusion;
use crate::generate::generate;
use crate::report::{Video, write_gif, write_strip};
use crate::trainer::TrainError;
use crate::trainer::milestone::with_cond;
use crate::trainer::text::build_embedder;

/// What to generate.
#[derive(Debug, Clone)]
pub struct SampleOptions {
    /// The model and how it samples.
    pub model: ModelSampling,
    /// First frame (any size; preprocessed like training frames).
    pub image: PathBuf,
    /// Task text.
    pub text: String,
    /// Output: `grid.png` (the GIF is written beside it as `grid.gif`) or `video.gif` (the PNG beside it).
    pub out: PathBuf,
    /// Draws (rows of the grid), 1 or more.
    pub n: usize,
    /// The ground-truth clip: a folder of its frames (PNG/JPEG, in name order), `T` of them (the first is the
    /// conditioning frame) or `T − 1` (the frames after `image`); drawn as the top row.
    pub truth: Option<PathBuf>,
    /// Noise seed.
    pub seed: u64,
}

/// The files written.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleFiles {
    /// The GIF.
    pub gif: PathBuf,
    /// The PNG grid.
    pub png: PathBuf,
    /// The record (`<out>.json`).
    pub record: PathBuf,
    /// Frames generated per draw (without the conditioning frame).
    pub frames: usize,
    /// The text encoder identity.
    pub text_encoder: String,
    /// Each draw's noise seed, in row order (after the truth row).
    pub seeds: Vec<u64>,
}

/// What `<out>.json` records.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SampleRecord {
    /// `avdc <version>`.
    pub tool: String,
    /// The checkpoint folder.
    pub checkpoint: PathBuf,
    /// Its step.
    pub step: u64,
    /// `ema` or `online`.
    pub weights: WeightsChoice,
    /// The first frame.
    pub image: PathBuf,
    /// The task text.
    pub text: String,
    /// `ddim` or `ddpm`.
    pub sampler: &'static str,
    /// Sampling steps.
    pub steps: usize,
    /// DDIM's η.
    pub eta: f64,
    /// Guidance weight.
    pub guidance: f64,
    /// Text encoder identity.
    pub text_encoder: String,
    /// The ground-truth folder (top row), if any.
    pub truth: Option<PathBuf>,
    /// The grid's rows, top to bottom: `truth` or `sample`.
    pub rows: Vec<String>,
    /// The noise seed of each sample row, in order.
    pub seeds: Vec<u64>,
    /// Frame size (width, height) after preprocessing.
    pub frame_size: (usize, usize),
}

/// The preprocessed frames of a ground-truth folder (each `[3, H, W]`), in file-name order.
fn truth_frames(
    dir: &Path,
    cfg: &crate::trainer::config::RunConfig,
    size: (usize, usize),
) -> Result<Vec<Vec<f32>>, TrainError> {
    let err = |reason: String| TrainError::Io {
        path: dir.to_path_buf(),
        source: std::io::Error::other(reason),
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|source| TrainError::Io {
            path: dir.to_path_buf(),
            source,
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|e| {
                let e = e.to_ascii_lowercase();
                e == "png" || e == "jpg" || e == "jpeg"
            })
        })
        .collect();
    files.sort();
    let mut out = Vec::with_capacity(files.len());
    for f in &files {
        let img = image::open(f)
            .map_err(|e| TrainError::Io {
                path: f.clone(),
                source: std::io::Error::other(e),
            })?
            .to_rgb8();
        let (px, s) =
            preprocess_image(&cfg.preprocess(), RgbView::of_image(&img)).map_err(|e| {
                TrainError::Io {
                    path: f.clone(),
                    source: std::io::Error::other(e),
                }
            })?;
        if (s.width as usize, s.height as usize) != size {
            return Err(err(format!(
                "{} preprocesses to {s}, the first frame to {}x{}",
                f.display(),
                size.0,
                size.1
            )));
        }
        out.push(px);
    }
    if out.is_empty() {
        return Err(err("--truth: no PNG or JPEG frames in this folder".into()));
    }
    Ok(out)
}

/// The GIF and PNG paths of `out`: `grid.png` → (`grid.gif`, `grid.png`), `video.gif` → (`video.gif`,
/// `video.png`).
pub fn output_paths(out: &Path) -> Result<(PathBuf, PathBuf), TrainError> {
    match out
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .as_deref()
    {
        Some("png") => Ok((out.with_extension("gif"), out.to_path_buf())),
        Some("gif") => Ok((out.to_path_buf(), out.with_extension("png"))),
        _ => Err(TrainError::Usage {
            flag: "--out",
            reason: format!(
                "{} names neither a .png grid nor a .gif (the other is written beside it)",
                out.display()
            ),
        }),
    }
}

/// Generates the draws and writes the grid, the GIF and the record.
pub fn sample(opts: &SampleOptions) -> Result<SampleFiles, TrainError> {
    let (gif, png) = output_paths(&opts.out)?;
    if opts.n == 0 {
        return Err(TrainError::Usage {
            flag: "--n",
            reason: "0 draws: the valid range is 1 or more".into(),
        });
    }
    crate::eval::check_guidance(opts.model.guidance)?;
    let loaded = opts.model.open()?;
    crate::eval::warn_skipped(&loaded.skipped);
    let cfg = &loaded.config;
    let steps = crate::eval::sampling_steps("--steps", opts.model.steps, cfg)?;
    let img = image::open(&opts.image)
        .map_err(|e| TrainError::Io {
            path: opts.image.clone(),
            source: std::io::Error::other(e),
        })?
        .to_rgb8();
    let view = RgbView::of_image(&img);
    let (cond, size) = preprocess_image(&cfg.preprocess(), view).map_err(|e| TrainError::Io {
        path: opts.image.clone(),
        source: std::io::Error::other(e),
    })?;
    let (oh, ow) = (size.height as usize, size.width as usize);
    let frames = cfg.model.sample_per_seq - 1;
    let mut rows = Vec::new();
    let mut kinds = Vec::new();
    if let Some(dir) = &opts.truth {
        let t = truth_frames(dir, cfg, (ow, oh))?;
        let truth = if t.len() == frames + 1 {
            Video::from_frame_major(&t.concat(), frames + 1, oh, ow)
        } else if t.len() == frames {
            with_cond(&cond, &t.concat(), frames, oh, ow)
        } else {
            return Err(TrainError::Io {
                path: dir.clone(),
                source: std::io::Error::other(format!(
                    "--truth holds {} frames; this run's clips have {} (conditioning frame included) or {} (after it)",
                    t.len(),
                    frames + 1,
                    frames
                )),
            });
        };
        rows.push(truth);
        kinds.push("truth".to_string());
    }
    let diffusion = GaussianDiffusion::new(cfg.diffusion.clone())?;
    let (mut embedder, _) = build_embedder(&cfg.text, &cfg.data.path, &opts.model.device)?;

    let guidance = opts.model.guidance.unwrap_or(cfg.sample.guidance);
    let seeds: Vec<u64> = (0..opts.n as u64)
        .map(|i| opts.seed.wrapping_add(i))
        .collect();
    for &seed in &seeds {
        let pred = generate(
            &loaded.model,
            &diffusion,
            &mut embedder,
            &cond,
            [1, 3, oh, ow],
            std::slice::from_ref(&opts.text),
            frames,
            steps,
            guidance,
            seed,
            &opts.model.device,
        )?;
        rows.push(with_cond(&cond, &pred, frames, oh, ow));
        kinds.push("sample".to_string());
    }
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |source| TrainError::Io { path: p, source }
    };
    if let Some(parent) = opts.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    let scale = (256 / ow.max(oh)).max(1) as u32;
    write_strip(&png, &rows.iter().collect::<Vec<_>>(), scale).map_err(io(&png))?;
    write_gif(&gif, &stack(&rows, scale as usize), 1, 250).map_err(io(&gif))?;
    let record = SampleRecord {
        tool: format!("avdc {}", env!("CARGO_PKG_VERSION")),
        checkpoint: loaded.checkpoint.clone(),
        step: loaded.state.step,
        weights: opts.model.weights,
        image: opts.image.clone(),
        text: opts.text.clone(),
        sampler: diffusion.sampler_kind(steps),
        steps,
        eta: cfg.diffusion.ddim_eta,
        guidance,
        text_encoder: embedder.identity().to_string(),
        truth: opts.truth.clone(),
        rows: kinds,
        seeds: seeds.clone(),
        frame_size: (ow, oh),
    };
    let record_path = opts.out.with_extension("json");
    let mut text = serde_json::to_string_pretty(&record).map_err(|e| TrainError::BadState {
        path: record_path.clone(),
        reason: e.to_string(),
    })?;
    text.push('\n');
    crate::trainer::write_file(&record_path, text.as_bytes())?;
    Ok(SampleFiles {
        gif,
        png,
        record: record_path,
        frames,
        text_encoder: embedder.identity().to_string(),
        seeds,
    })
}

/// The rows of a grid stacked into one tall video enlarged `scale` times (nearest neighbour) with 2-pixel white
/// gaps: the GIF of the PNG grid ([`write_strip`] draws the same rows and gaps).
pub fn stack(rows: &[Video], scale: usize) -> Video {
    let Some(first) = rows.first() else {
        return Video {
            height: 0,
            width: 0,
            frames: Vec::new(),
        };
    };
    let scale = scale.max(1);
    let (h, w) = (first.height, first.width);
    let (sh, sw) = (h * scale, w * scale);
    let gap = 2;
    let total_h = rows.len() * (sh + gap) - gap;
    let frames = (0..first.frames.len())
        .map(|f| {
            let mut out = vec![1f32; 3 * total_h * sw];
            for (r, v) in rows.iter().enumerate() {
                let src = &v.frames[f];
                for c in 0..3 {
                    for y in 0..sh {
                        let dst = c * total_h * sw + (r * (sh + gap) + y) * sw;
                        let row = &src[c * h * w + (y / scale) * w..][..w];
                        for (x, px) in out[dst..dst + sw].iter_mut().enumerate() {
                            *px = row[x / scale];
                        }
                    }
                }
            }
            out
        })
        .collect();
    Video {
        height: total_h,
        width: sw,
        frames,
    }
}
