//! `avdc-eval`: the paper's appendix-E metric — mean squared error between the ground-truth last frame and the
//! synthesized last frame, in [0, 1] pixel units, over N generated videos, with its standard error and per-task
//! means (the original code has no metric at all, `docs/reference.md#evaluation`).
//!
//! Clips: N clips of the held-out videos (see [`super::data`]): when `--data` is the run's training dataset its
//! held-out split is used (all videos, with a note in the report, when the run holds none out); any other dataset
//! is used whole. Clips are drawn epoch after epoch over those videos in a fixed order, each with a start frame
//! and crop drawn from `(seed, epoch, item)`, and each video is generated with noise from `seed + batch index`:
//! the same command gives the same numbers.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use burn::tensor::Device;
use serde::Serialize;

use super::TrainError;
use super::config::RunConfig;
use super::data::{eval_batches, holdout_videos};
use super::generate::{generate, last_frame_mse};
use super::load::{WeightsChoice, open_checkpoint};
use super::progress::Progress;
use super::text::build_embedder;
use crate::diffusion::GaussianDiffusion;

/// How to evaluate.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// A run folder or a checkpoint folder.
    pub checkpoint: PathBuf,
    /// The dataset to evaluate on.
    pub data: PathBuf,
    /// Number of generated videos.
    pub samples: usize,
    /// Sampling steps (`ddim:K` → K; `ddpm` → the diffusion's T).
    pub steps: Option<usize>,
    /// Guidance weight (default: the run's `sample.guidance`).
    pub guidance: Option<f64>,
    /// EMA or online weights.
    pub weights: WeightsChoice,
    /// Seed of the clip draws and the noise.
    pub seed: u64,
    /// Videos generated per batch.
    pub batch: usize,
    /// The device.
    pub device: Device,
}

/// Mean, standard error and count.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeanErr {
    /// Mean.
    pub mean: f64,
    /// Standard error of the mean (sample std / √n; 0 when n < 2).
    pub stderr: f64,
    /// Count.
    pub n: usize,
}

impl MeanErr {
    /// Of a list of values.
    pub fn of(v: &[f64]) -> MeanErr {
        let n = v.len();
        if n == 0 {
            return MeanErr {
                mean: f64::NAN,
                stderr: f64::NAN,
                n,
            };
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let stderr = if n > 1 {
            let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
            (var / n as f64).sqrt()
        } else {
            0.0
        };
        MeanErr { mean, stderr, n }
    }
}

/// What `avdc-eval --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Mean last-frame MSE.
    pub mse_mean: f64,
    /// Its standard error.
    pub mse_stderr: f64,
    /// Generated videos.
    pub n: usize,
    /// Per-task means.
    pub per_task: BTreeMap<String, MeanErr>,
    /// Checkpoint step.
    pub step: u64,
    /// The checkpoint folder.
    pub checkpoint: PathBuf,
    /// `ema` or `online`.
    pub weights: WeightsChoice,
    /// Sampling steps used.
    pub sampling_steps: usize,
    /// Guidance weight used.
    pub guidance: f64,
    /// Which videos were evaluated, in words.
    pub split: String,
    /// Text encoder identity.
    pub text_encoder: String,
}

fn same_dir(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

/// Refuses a sampling-step count the run's diffusion cannot take: 0, or more than its `diffusion.timesteps`
/// (DDIM walks a subset of the trained timesteps). `flag` names the option for the message.
pub fn check_steps(
    flag: &'static str,
    steps: Option<usize>,
    cfg: &RunConfig,
) -> Result<(), TrainError> {
    let t = cfg.diffusion.timesteps;
    match steps {
        Some(s) if s == 0 || s > t => Err(TrainError::Usage {
            flag,
            reason: format!(
                "{s} sampling steps is out of range: this run's diffusion has {t} timesteps, so the valid range is 1..={t} ({t} = DDPM)"
            ),
        }),
        _ => Ok(()),
    }
}

/// Tells the user (stderr) which damaged checkpoints were skipped for an older valid one.
pub fn warn_skipped(skipped: &[(PathBuf, String)]) {
    for (p, why) in skipped {
        eprintln!("warning: skipped damaged checkpoint {}: {why}", p.display());
    }
}

/// Refuses a guidance weight that is NaN or infinite.
pub fn check_guidance(guidance: Option<f64>) -> Result<(), TrainError> {
    match guidance {
        Some(g) if !g.is_finite() => Err(TrainError::Usage {
            flag: "--guidance",
            reason: format!("{g} is not a guidance weight: the valid range is any finite number"),
        }),
        _ => Ok(()),
    }
}

/// Runs the evaluation.
pub fn evaluate(opts: &EvalOptions) -> Result<EvalReport, TrainError> {
    if opts.batch == 0 {
        return Err(TrainError::Usage {
            flag: "--batch",
            reason: "0 videos per batch: the valid range is 1 or more".into(),
        });
    }
    check_guidance(opts.guidance)?;
    let loaded = open_checkpoint(&opts.checkpoint, opts.weights, &opts.device)?;
    warn_skipped(&loaded.skipped);
    let cfg = &loaded.config;
    check_steps("--sampling", opts.steps, cfg)?;
    let run = super::data::run_folder_of(&loaded.checkpoint);
    let cache = run.join(super::data::DATASET_CHECKS_FILE);
    let (dataset, _) = super::data::open_dataset(
        &opts.data,
        run.join("config.toml").is_file().then_some(cache.as_path()),
        super::data::hash_threads(cfg),
    )?;
    let dataset = Arc::new(dataset);
    let n_videos = dataset.len();
    let (videos, split) = if same_dir(&opts.data, &cfg.data.path) {
        let h = holdout_videos(n_videos, cfg.data.holdout_every);
        if h.is_empty() {
            (
                (0..n_videos).collect::<Vec<_>>(),
                "all videos of the training dataset (the run holds none out: this measures fit, not generalisation)".to_string(),
            )
        } else {
            let n = h.len();
            (
                h,
                format!(
                    "held-out split of the training dataset: every {}-th video ({n} of {n_videos})",
                    cfg.data.holdout_every
                ),
            )
        }
    } else {
        (
            (0..n_videos).collect(),
            format!("all {n_videos} videos of {}", opts.data.display()),
        )
    };
    let mut eval_cfg = cfg.clone();
    eval_cfg.data.path = opts.data.clone();
    let batches = eval_batches(
        Arc::clone(&dataset),
        &eval_cfg,
        videos,
        opts.samples,
        opts.batch.max(1),
        true,
        opts.seed,
    )?;
    if batches.is_empty() {
        return Err(TrainError::BadState {
            path: opts.data.clone(),
            reason: format!(
                "nothing to evaluate ({} samples requested, {split})",
                opts.samples
            ),
        });
    }
    let diffusion = GaussianDiffusion::new(cfg.diffusion.clone())?;
    let (mut embedder, _) = build_embedder(&cfg.text, &opts.data, &opts.device)?;
    let steps = opts.steps.unwrap_or(cfg.sample_steps());
    let guidance = opts.guidance.unwrap_or(cfg.sample.guidance);
    let frames = cfg.model.sample_per_seq - 1;
    let progress = Progress::new("eval", 0, opts.samples as u64, 1);
    let mut all = Vec::new();
    let mut per_task: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for (i, b) in batches.iter().enumerate() {
        let pred = generate(
            &loaded.model,
            &diffusion,
            &mut embedder,
            &b.x_cond,
            b.x_cond_shape,
            &b.tasks,
            frames,
            steps,
            guidance,
            opts.seed.wrapping_add(i as u64),
            &opts.device,
        )?;
        let mse = last_frame_mse(&pred, &b.x, b.x_shape);
        for (task, m) in b.tasks.iter().zip(&mse) {
            per_task.entry(task.clone()).or_default().push(*m);
        }
        all.extend(mse);
        progress.update(all.len() as u64, "");
    }
    progress.finish();
    let total = MeanErr::of(&all);
    Ok(EvalReport {
        mse_mean: total.mean,
        mse_stderr: total.stderr,
        n: total.n,
        per_task: per_task
            .iter()
            .map(|(k, v)| (k.clone(), MeanErr::of(v)))
            .collect(),
        step: loaded.state.step,
        checkpoint: loaded.checkpoint,
        weights: opts.weights,
        sampling_steps: steps,
        guidance,
        split,
        text_encoder: loaded.state.text_encoder,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_standard_error() {
        // values 1, 2, 3: mean 2, sample std 1, stderr 1/sqrt(3).
        let m = MeanErr::of(&[1.0, 2.0, 3.0]);
        assert_eq!(m.mean, 2.0);
        assert!((m.stderr - 1.0 / 3f64.sqrt()).abs() < 1e-12);
        assert_eq!(MeanErr::of(&[5.0]).stderr, 0.0);
        assert!(MeanErr::of(&[]).mean.is_nan());
    }
}
