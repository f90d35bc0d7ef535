//! `avdc-eval`: how well a checkpoint predicts held-out clips — the paper's appendix-E metric (mean squared
//! error between the true and the synthesized last frame, in [0, 1] pixel units) and, beside it, per-frame MSE,
//! PSNR and SSIM ([`metrics`]), each with its standard error, overall, per task and per frame position (the
//! original code has no metric at all, `docs/reference.md#evaluation`).
//!
//! Clips: a frozen [`set`] — given (`--eval-set`), or drawn from `seed` over the held-out videos when `--data`
//! is the run's training dataset (all videos, with a note, when the run holds none out) and over every video of
//! any other dataset. Noise: clips are generated in set order, `batch` at a time, batch `i` with noise seed
//! `seed + i`. The [`EvalReport`] records all of it (checkpoint, weights, sampler, seeds, batch, set digest,
//! text encoder, metric definitions, tool version), so the same command gives the same report, byte for byte
//! apart from its `timing`; [`report`] writes it as JSON and a Markdown table, and [`sweep`] evaluates every
//! kept checkpoint of a run on one set.

pub mod metrics;
pub mod report;
pub mod set;
pub mod sweep;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use avdc_datasets::Dataset;
use serde::Serialize;

use crate::checkpoint::{LoadedModel, ModelSampling, WeightsChoice};
use crate::diffusion::GaussianDiffusion;
use crate::generate::generate;
use crate::trainer::TrainError;
use crate::trainer::config::{RunConfig, SamplingSteps};
use crate::trainer::progress::Progress;
use crate::trainer::text::build_embedder;
pub use metrics::MeanErr;
use metrics::{ClipScores, FrameSummary, Scores, Summary, ser_f64};
use set::{EvalSet, VideoChoice, select_videos};

/// The `format` of an evaluation report.
pub const REPORT_FORMAT: &str = "avdc-eval-report/1";

/// How to evaluate.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// The model and how it samples.
    pub model: ModelSampling,
    /// The dataset to evaluate on.
    pub data: PathBuf,
    /// Number of clips to draw when no `eval_set` is given.
    pub samples: usize,
    /// Seed of the noise, and of the clip draws when no `eval_set` is given.
    pub seed: u64,
    /// Videos generated per batch.
    pub batch: usize,
    /// A frozen eval set file ([`set`]); `None` draws one.
    pub eval_set: Option<PathBuf>,
}

/// The sampler of a report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SamplerInfo {
    /// `ddim` (steps below the diffusion's timesteps) or `ddpm` (ancestral, every timestep).
    pub kind: &'static str,
    /// Sampling steps.
    pub steps: usize,
    /// The diffusion's timesteps `T`.
    pub timesteps: usize,
    /// DDIM's η (`diffusion.ddim_eta`; unused by DDPM).
    pub eta: f64,
    /// Classifier-free guidance weight (0 = off).
    pub guidance: f64,
}

/// The seeds of a report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Seeds {
    /// Seed the eval set's clips were drawn with.
    pub clips: u64,
    /// Noise seed.
    pub noise: u64,
    /// Clips per batch.
    pub batch: usize,
    /// How the noise seeds follow from `noise` and `batch`.
    pub rule: &'static str,
}

/// Which clips a report scored.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SetInfo {
    /// [`EvalSet::digest`].
    pub digest: String,
    /// The set file, when the set was read from or written to one.
    pub file: Option<PathBuf>,
    /// Clips in the set.
    pub clips: usize,
    /// Which videos, in words.
    pub videos: String,
    /// The dataset's videos digest.
    pub dataset_videos_digest: String,
}

/// Wall time of an evaluation: the only part of a report that differs between two runs of one command.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Timing {
    /// Seconds from start to report.
    pub seconds: f64,
}

/// An evaluation's report (what `avdc-eval --json` prints and `RUN/eval/step-N.json` holds).
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// [`REPORT_FORMAT`].
    pub format: &'static str,
    /// `avdc <version>`.
    pub tool: String,
    /// The run folder.
    pub run: PathBuf,
    /// The checkpoint folder.
    pub checkpoint: PathBuf,
    /// Checkpoint step.
    pub step: u64,
    /// `ema` or `online`.
    pub weights: WeightsChoice,
    /// The sampler.
    pub sampler: SamplerInfo,
    /// The seeds.
    pub seeds: Seeds,
    /// The dataset folder.
    pub data: PathBuf,
    /// The clips.
    pub eval_set: SetInfo,
    /// Text encoder identity.
    pub text_encoder: String,
    /// The device.
    pub device: String,
    /// Metric definitions ([`metrics::DEFINITIONS`]).
    pub metrics: BTreeMap<String, String>,
    /// Clips scored.
    pub n: usize,
    /// Mean last-frame MSE (the paper's number; = `overall.mse_last.mean`).
    #[serde(serialize_with = "ser_f64")]
    pub mse_mean: f64,
    /// Its standard error.
    #[serde(serialize_with = "ser_f64")]
    pub mse_stderr: f64,
    /// Every metric over every clip.
    pub overall: Summary,
    /// Every metric per task.
    pub per_task: BTreeMap<String, Summary>,
    /// MSE, PSNR and SSIM per predicted-frame position.
    pub per_frame: Vec<FrameSummary>,
    /// Wall time.
    pub timing: Timing,
}

fn same_dir(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

/// The sampling steps of an evaluation or a sample: `steps` for the run of `cfg` (its `sample.steps` when
/// `None`). A count above the run's `diffusion.timesteps` is a usage error naming `flag`.
pub fn sampling_steps(
    flag: &'static str,
    steps: Option<SamplingSteps>,
    cfg: &RunConfig,
) -> Result<usize, TrainError> {
    let t = cfg.diffusion.timesteps;
    match steps {
        None => Ok(cfg.sample_steps()),
        Some(SamplingSteps::Steps(s)) if s == 0 || s > t => Err(TrainError::Usage {
            flag,
            reason: format!(
                "{s} sampling steps is out of range: this run's diffusion has {t} timesteps, so the valid range is 1..={t}, or ddpm (= {t})"
            ),
        }),
        Some(s) => Ok(s.count(t)),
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
    evaluate_with_set(opts).map(|(r, _)| r)
}

/// Refuses option values that cannot work, before anything is opened: no batch, a non-finite guidance.
pub fn check_options(opts: &EvalOptions) -> Result<(), TrainError> {
    if opts.batch == 0 {
        return Err(TrainError::Usage {
            flag: "--batch",
            reason: "0 videos per batch: the valid range is 1 or more".into(),
        });
    }
    check_guidance(opts.model.guidance)
}

/// Opens the checkpoint to evaluate and checks the options against its config.
pub fn open_for_eval(opts: &EvalOptions) -> Result<LoadedModel, TrainError> {
    check_options(opts)?;
    let loaded = opts.model.open()?;
    warn_skipped(&loaded.skipped);
    // A usage error before the dataset and the text encoder are opened.
    sampling_steps("--steps", opts.model.steps, &loaded.config)?;
    Ok(loaded)
}

/// Opens the dataset `data` for an evaluation of `loaded` (checked against its manifest, with the run's
/// checksum cache when the checkpoint belongs to a run folder).
pub fn open_eval_dataset(loaded: &LoadedModel, data: &Path) -> Result<Arc<Dataset>, TrainError> {
    let run = crate::trainer::data::run_folder_of(&loaded.checkpoint);
    let cache = run.join(crate::trainer::data::DATASET_CHECKS_FILE);
    let (dataset, _) = crate::trainer::data::open_dataset(
        data,
        run.join("config.toml").is_file().then_some(cache.as_path()),
        crate::trainer::data::hash_threads(&loaded.config),
    )?;
    Ok(Arc::new(dataset))
}

/// Runs the evaluation; returns the report and the set it scored (to write beside the report when drawn).
pub fn evaluate_with_set(opts: &EvalOptions) -> Result<(EvalReport, EvalSet), TrainError> {
    let loaded = open_for_eval(opts)?;
    evaluate_loaded(opts, loaded)
}

/// [`evaluate_with_set`] of a checkpoint already opened by [`open_for_eval`].
pub fn evaluate_loaded(
    opts: &EvalOptions,
    loaded: LoadedModel,
) -> Result<(EvalReport, EvalSet), TrainError> {
    let t0 = Instant::now();
    let cfg = &loaded.config;
    let run = crate::trainer::data::run_folder_of(&loaded.checkpoint);
    let dataset = open_eval_dataset(&loaded, &opts.data)?;
    let set = match &opts.eval_set {
        Some(path) => {
            let set = EvalSet::read(path)?;
            for w in set.check_dataset(&dataset, path, &opts.data)? {
                eprintln!("warning: {w}");
            }
            set.check_run(cfg, path)?;
            set
        }
        None => draw_set(&dataset, cfg, &opts.data, opts.samples, opts.seed)?,
    };
    let set_path = opts
        .eval_set
        .clone()
        .unwrap_or_else(|| PathBuf::from(set::FILE));
    let diffusion = GaussianDiffusion::new(cfg.diffusion.clone())?;
    let (mut embedder, _) = build_embedder(&cfg.text, &opts.data, &opts.model.device)?;

    let guidance = opts.model.guidance.unwrap_or(cfg.sample.guidance);
    let steps = sampling_steps("--steps", opts.model.steps, cfg)?;
    let frames = cfg.model.sample_per_seq - 1;
    let n = set.clips.len();
    let progress = Progress::new("eval", 0, n as u64, 1);
    let mut clips = Vec::with_capacity(n);
    for (i, start) in (0..n).step_by(opts.batch).enumerate() {
        let b = set.batch(&dataset, start..(start + opts.batch).min(n), &set_path)?;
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
            &opts.model.device,
        )?;
        let [bn, c, h, w] = b.x_shape;
        let per = c * h * w;
        for k in 0..bn {
            let s = ClipScores::of(
                &b.tasks[k],
                &pred[k * per..(k + 1) * per],
                &b.x[k * per..(k + 1) * per],
                frames,
                h,
                w,
            )
            .map_err(|e| TrainError::Backend(format!("scoring clip {}: {e}", start + k)))?;
            clips.push(s);
        }
        progress.update(clips.len() as u64, "");
    }
    progress.finish();
    let scores = Scores::of(&clips);
    let report = EvalReport {
        format: REPORT_FORMAT,
        tool: format!("avdc {}", env!("CARGO_PKG_VERSION")),
        run,
        checkpoint: loaded.checkpoint,
        step: loaded.state.step,
        weights: opts.model.weights,
        sampler: SamplerInfo {
            kind: diffusion.sampler_kind(steps),
            steps,
            timesteps: diffusion.timesteps(),
            eta: cfg.diffusion.ddim_eta,
            guidance,
        },
        seeds: Seeds {
            clips: set.seed,
            noise: opts.seed,
            batch: opts.batch,
            rule: "clips in eval-set order, `batch` per batch; batch i (from 0) draws its noise from seed noise + i",
        },
        data: opts.data.clone(),
        eval_set: SetInfo {
            digest: set.digest(),
            file: opts.eval_set.clone(),
            clips: n,
            videos: set.videos.clone(),
            dataset_videos_digest: set.dataset.videos_digest.clone(),
        },
        text_encoder: loaded.state.text_encoder,
        device: format!("{:?}", opts.model.device),
        metrics: metrics::definitions(),
        n: scores.overall.n,
        mse_mean: scores.overall.mse_last.mean,
        mse_stderr: scores.overall.mse_last.stderr,
        overall: scores.overall,
        per_task: scores.per_task,
        per_frame: scores.per_frame,
        timing: Timing {
            seconds: t0.elapsed().as_secs_f64(),
        },
    };
    Ok((report, set))
}

/// The set an evaluation without `--eval-set` scores: `samples` clips drawn with `seed` from the held-out
/// videos when `data` is the run's training dataset, else from every video of `data`.
pub fn draw_set(
    dataset: &Arc<Dataset>,
    cfg: &RunConfig,
    data: &Path,
    samples: usize,
    seed: u64,
) -> Result<EvalSet, TrainError> {
    let choice = if same_dir(data, &cfg.data.path) {
        VideoChoice::Holdout
    } else {
        VideoChoice::All
    };
    let videos = select_videos(dataset.len(), cfg.data.holdout_every, choice);
    let what = videos.1.clone();
    let set = EvalSet::build(
        Arc::clone(dataset),
        cfg.sampler()?,
        cfg.preprocess(),
        videos,
        samples,
        seed,
    )?;
    if set.clips.is_empty() {
        return Err(TrainError::BadState {
            path: data.to_path_buf(),
            reason: format!("nothing to evaluate ({samples} samples requested, {what})"),
        });
    }
    Ok(set)
}
