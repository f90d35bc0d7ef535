//! `avdc-ablate`: the paper's appendix-E ablations as one resumable command each.
//!
//! `first-frame` trains the `cat_c` arm (the original's channel concat) and the `cat_t` arm (first frame on the
//! time axis); `text-encoder` trains the `clip` and `t5` arms. Both arms share the preset, the seed (so the same
//! initial draws and data order), the data and the step budget. Each arm is an ordinary run folder `OUT/<arm>`
//! (usable with `avdc-eval --run`); every `eval_every` steps the arm is evaluated with [`crate::eval`] (last-frame
//! MSE, and PSNR and SSIM averaged over the predicted frames; same clips and noise for both arms) and the result
//! appended to `OUT/<arm>/evals.json`. `OUT/results.csv`
//! (`arm,step,mse_mean,mse_stderr,n,psnr_mean,psnr_stderr,ssim_mean,ssim_stderr`; the first five columns are
//! those of earlier versions, so readers of them keep working) and `OUT/plot.png` / `OUT/plot.svg` (MSE vs step with standard-error bars,
//! one line per arm, like Figure 12) are redrawn from those files at the end of every invocation. A time budget
//! or a signal stops at a step boundary; the next invocation picks up where it stopped; re-running a finished
//! ablation only redraws the outputs. Arms need no gradient sync, so a scheduler may run them as a job array,
//! one arm per job ([`AblateOptions::arms`] holding one), and [`collect`] draws the results of whichever arm
//! folders exist.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::checkpoint::ModelSampling;
use crate::eval::{EvalOptions, evaluate};
use crate::model::Conditioning;
use crate::report::{Plot, Series};
use crate::trainer::TrainError;
use crate::trainer::config::{RunConfig, RunConfigError, SamplingSteps, TextConfig};
use crate::trainer::run::{StopReason, TrainOptions, train};
use crate::trainer::signals::StopFlag;

/// Which ablation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Ablation {
    /// `cat_c` vs `cat_t`.
    FirstFrame,
    /// `clip` vs `t5`.
    TextEncoder,
}

impl Ablation {
    /// The arms' names (each arm's run folder is `OUT/<arm>`).
    pub fn arms(self) -> [&'static str; 2] {
        match self {
            Ablation::FirstFrame => ["cat_c", "cat_t"],
            Ablation::TextEncoder => ["clip", "t5"],
        }
    }

    /// The config of arm `arm`: `base` with the arm's setting. The text-encoder arms keep `base`'s files and
    /// change only the encoder kind, so the T5 arm's files come from the caller's overrides of that arm
    /// ([`Ablation::check_arms`] refuses two arms on the same files).
    pub fn arm_config(self, arm: &str, base: &RunConfig) -> Result<RunConfig, RunConfigError> {
        let mut c = base.clone();
        match (self, arm) {
            (Ablation::FirstFrame, "cat_c") => c.model.conditioning = Conditioning::CatC,
            (Ablation::FirstFrame, "cat_t") => c.model.conditioning = Conditioning::CatT,
            (Ablation::TextEncoder, "clip" | "t5") => {
                let (TextConfig::Clip {
                    tokenizer,
                    weights,
                    config,
                }
                | TextConfig::T5 {
                    tokenizer,
                    weights,
                    config,
                }) = base.text.clone()
                else {
                    return Err(RunConfigError::Inconsistent {
                        key: "text.kind",
                        reason: format!(
                            "the text-encoder ablation compares pretrained encoders, but the preset's is {}",
                            base.text.kind()
                        ),
                    });
                };
                c.text = if arm == "clip" {
                    TextConfig::Clip {
                        tokenizer,
                        weights,
                        config,
                    }
                } else {
                    TextConfig::T5 {
                        tokenizer,
                        weights,
                        config,
                    }
                };
            }
            _ => {
                return Err(RunConfigError::Inconsistent {
                    key: "arm",
                    reason: format!(
                        "{arm:?} is not an arm of this ablation (its arms: {})",
                        self.arms().join(", ")
                    ),
                });
            }
        }
        c.validate()?;
        Ok(c)
    }

    /// Refuses arms that would train the same thing: the text-encoder arms on the same weights file.
    pub fn check_arms(self, arms: &[Arm]) -> Result<(), RunConfigError> {
        if let [a, b] = arms
            && let (TextConfig::Clip { weights: wa, .. }, TextConfig::T5 { weights: wb, .. }) =
                (&a.config.text, &b.config.text)
            && wa == wb
        {
            return Err(RunConfigError::Inconsistent {
                key: "text.weights",
                reason: format!(
                    "the t5 arm uses the clip arm's weights ({}); give it T5's files with --arm-set t5:text.weights=... (and text.config, text.tokenizer)",
                    wa.display()
                ),
            });
        }
        Ok(())
    }
}

/// One arm: its name and resolved config.
#[derive(Debug, Clone)]
pub struct Arm {
    /// `cat_c`, `t5`, ...
    pub name: String,
    /// The arm's config ([`Ablation::arm_config`] plus the command line's overrides of it).
    pub config: RunConfig,
}

/// How to run an ablation.
#[derive(Debug, Clone)]
pub struct AblateOptions {
    /// Which ablation.
    pub ablation: Ablation,
    /// The arms, in order.
    pub arms: Vec<Arm>,
    /// The dataset (training; its held-out split is evaluated).
    pub data: PathBuf,
    /// Output folder.
    pub out: PathBuf,
    /// Steps per arm (default: the first arm's `train.steps`).
    pub steps: Option<u64>,
    /// Stop each arm of this invocation at this step (checkpointed and evaluated if due; the next invocation
    /// continues).
    pub max_steps: Option<u64>,
    /// Evaluate every this many steps.
    pub eval_every: u64,
    /// Generated videos per evaluation.
    pub eval_samples: usize,
    /// Sampling steps of the evaluation (default: the arm's `sample.steps`).
    pub eval_steps: Option<SamplingSteps>,
    /// Stop (at a step boundary, after a checkpoint) before this much wall time.
    pub time_budget: Option<Duration>,
    /// The device (of evaluation, and the model's in training).
    pub device: Device,
    /// Data parallel training of each arm over these devices (`TrainOptions::devices`).
    pub devices: Vec<Device>,
    /// SIGTERM/SIGINT flag.
    pub stop: StopFlag,
    /// Command line (for the locks).
    pub command: String,
}

/// One evaluation of one arm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalPoint {
    /// Training step of the evaluated checkpoint.
    pub step: u64,
    /// Mean last-frame MSE.
    pub mse_mean: f64,
    /// Standard error.
    pub mse_stderr: f64,
    /// Videos generated.
    pub n: usize,
    /// Mean PSNR (dB) over the predicted frames, mean over clips (absent in files of earlier versions).
    #[serde(default, skip_serializing_if = "Option::is_none", with = "opt_f64")]
    pub psnr_mean: Option<f64>,
    /// Its standard error.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "opt_f64")]
    pub psnr_stderr: Option<f64>,
    /// Mean SSIM over the predicted frames, mean over clips.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "opt_f64")]
    pub ssim_mean: Option<f64>,
    /// Its standard error.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "opt_f64")]
    pub ssim_stderr: Option<f64>,
}

/// `Option<f64>` in JSON with PSNR's `"inf"` ([`crate::eval::metrics::ser_f64`]).
mod opt_f64 {
    use serde::{Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(x) => crate::eval::metrics::ser_f64(x, s),
            None => s.serialize_none(),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
        crate::eval::metrics::de_f64(d).map(Some)
    }
}

impl EvalPoint {
    /// A CSV field of an optional value: empty when absent, `inf` / `nan` spelled out.
    fn field(v: Option<f64>) -> String {
        match v {
            None => String::new(),
            Some(x) if x.is_finite() => format!("{x:.6e}"),
            Some(x) => crate::eval::metrics::fmt_value(x, 0),
        }
    }
}

/// What an invocation did.
#[derive(Debug, Clone)]
pub struct AblateSummary {
    /// `(arm, point)` for every evaluation so far, arms in order.
    pub rows: Vec<(String, EvalPoint)>,
    /// Whether every arm reached its last step and was evaluated there.
    pub finished: bool,
    /// `OUT/results.csv`.
    pub results_csv: PathBuf,
    /// `OUT/plot.png`.
    pub plot_png: PathBuf,
    /// `OUT/plot.svg`.
    pub plot_svg: PathBuf,
    /// Arms with no evaluation in `OUT` yet (not started, or run elsewhere and not copied back).
    pub missing: Vec<String>,
}

fn read_points(path: &Path) -> Result<Vec<EvalPoint>, TrainError> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).map_err(|source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| TrainError::BadState {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

fn latest_step(run: &Path) -> Result<u64, TrainError> {
    if !run.join("checkpoints").exists() {
        return Ok(0);
    }
    let store = avdc_checkpoints::CheckpointStore::open(run)?;
    Ok(store.load_latest()?.map_or(0, |c| c.info.step))
}

/// Runs (or continues) the ablation. A first invocation that fails before any arm's run folder exists (a
/// damaged dataset, a bad preset) removes the output folder it created, lock file included.
pub fn ablate(opts: &AblateOptions) -> Result<AblateSummary, TrainError> {
    let created = !opts.out.exists();
    // An ablation's folder holds its arms' run folders and results beside the run markers.
    let mut markers = avdc_checkpoints::lock::RUN_MARKERS.to_vec();
    markers.extend(opts.ablation.arms());
    markers.push("results.csv");
    if !avdc_checkpoints::lock::owns_folder(&opts.out, &markers) {
        return Err(avdc_checkpoints::LockError::NotOwned {
            path: opts.out.clone(),
            markers: markers.join(", "),
        }
        .into());
    }
    std::fs::create_dir_all(&opts.out).map_err(|source| TrainError::Io {
        path: opts.out.clone(),
        source,
    })?;
    // All arms: one ablation process per output folder. One arm of a job array (`--arm`): arms run at the
    // same time, so only the arm's own run folder is locked (by the training); the results are redrawn with
    // atomic writes from what the arm folders hold.
    let all = opts.arms.len() == opts.ablation.arms().len();
    let lock = if all {
        Some(avdc_checkpoints::RunLock::acquire(
            &opts.out,
            &opts.command,
        )?)
    } else {
        None
    };
    let result = ablate_locked(opts);
    let arm_started = opts
        .arms
        .iter()
        .any(|arm| opts.out.join(&arm.name).exists());
    if result.is_err() && created && !arm_started {
        let _ = std::fs::remove_file(opts.out.join("lock"));
        let _ = std::fs::remove_dir(&opts.out);
    }
    drop(lock);
    result
}

fn ablate_locked(opts: &AblateOptions) -> Result<AblateSummary, TrainError> {
    let t0 = Instant::now();
    opts.ablation.check_arms(&opts.arms)?;
    let Some(first) = opts.arms.first() else {
        return Err(TrainError::Usage {
            flag: "--arm",
            reason: "no arm to run".into(),
        });
    };
    let total = opts.steps.unwrap_or(first.config.train.steps);
    let every = opts.eval_every.max(1);
    let mut finished = true;
    'arms: for arm in &opts.arms {
        let run = opts.out.join(&arm.name);
        let evals_path = run.join("evals.json");
        loop {
            let step = latest_step(&run)?;
            let mut points = read_points(&evals_path)?;
            if step > 0
                && (step.is_multiple_of(every) || step == total)
                && !points.iter().any(|p| p.step == step)
            {
                let r = evaluate(&EvalOptions {
                    model: ModelSampling {
                        steps: opts.eval_steps,
                        ..ModelSampling::new(run.clone(), opts.device.clone())
                    },
                    data: opts.data.clone(),
                    samples: opts.eval_samples,
                    seed: 1234,
                    batch: 8,
                    eval_set: None,
                })?;
                if !r.mse_mean.is_finite() {
                    return Err(TrainError::BadState {
                        path: run.clone(),
                        reason: format!(
                            "evaluation at step {step} gave a non-finite MSE ({})",
                            r.mse_mean
                        ),
                    });
                }
                points.push(EvalPoint {
                    step,
                    mse_mean: r.mse_mean,
                    mse_stderr: r.mse_stderr,
                    n: r.n,
                    psnr_mean: Some(r.overall.psnr_frames.mean),
                    psnr_stderr: Some(r.overall.psnr_frames.stderr),
                    ssim_mean: Some(r.overall.ssim_frames.mean),
                    ssim_stderr: Some(r.overall.ssim_frames.stderr),
                });
                points.sort_by_key(|p| p.step);
                let text =
                    serde_json::to_string_pretty(&points).map_err(|e| TrainError::BadState {
                        path: evals_path.clone(),
                        reason: e.to_string(),
                    })?;
                crate::trainer::write_file(&evals_path, text.as_bytes())?;
            }
            if step >= total {
                break;
            }
            if opts.max_steps.is_some_and(|m| step >= m) {
                finished = false;
                break;
            }
            if opts.stop.is_set() {
                finished = false;
                break 'arms;
            }
            let next = ((step / every + 1) * every)
                .min(total)
                .min(opts.max_steps.unwrap_or(u64::MAX));
            let budget = match opts.time_budget {
                Some(b) => match b.checked_sub(t0.elapsed()) {
                    Some(left) if left > Duration::from_secs(1) => Some(left),
                    _ => {
                        finished = false;
                        break 'arms;
                    }
                },
                None => None,
            };
            let outcome = train(&TrainOptions {
                config: Some(arm.config.clone()),
                resume: true,
                data: Some(opts.data.clone()),
                steps: Some(total),
                max_steps: Some(next),
                time_budget: budget,
                command: opts.command.clone(),
                stop: opts.stop.clone(),
                devices: opts.devices.clone(),
                ..TrainOptions::new(run.clone(), opts.device.clone())
            })?;
            if matches!(outcome.reason, StopReason::TimeBudget | StopReason::Signal) {
                finished = false;
                break 'arms;
            }
        }
    }
    collect(opts.ablation, &opts.out, finished)
}

/// The ablation whose arm folders `out` holds (`None`: no arm folder).
pub fn ablation_in(out: &Path) -> Option<Ablation> {
    [Ablation::FirstFrame, Ablation::TextEncoder]
        .into_iter()
        .find(|a| a.arms().iter().any(|arm| out.join(arm).is_dir()))
}

/// Redraws `OUT/results.csv` and the plot from the arm folders `OUT/<arm>/evals.json` that exist, naming the
/// arms that have none: what every invocation does at its end, and `avdc-ablate collect` on its own after
/// the arms ran as separate jobs (each `--arm`, on whichever machines). `finished` says whether this
/// invocation's arms all reached their last step.
pub fn collect(
    ablation: Ablation,
    out: &Path,
    finished: bool,
) -> Result<AblateSummary, TrainError> {
    let arms = ablation.arms();
    let mut missing = Vec::new();
    let mut rows = Vec::new();
    let mut csv = String::from(
        "arm,step,mse_mean,mse_stderr,n,psnr_mean,psnr_stderr,ssim_mean,ssim_stderr\n",
    );
    let mut series = Vec::new();
    for arm in arms {
        let points = read_points(&out.join(arm).join("evals.json"))?;
        if points.is_empty() {
            missing.push(arm.to_string());
        }
        for p in &points {
            csv.push_str(&format!(
                "{arm},{},{:.6e},{:.6e},{},{},{},{},{}\n",
                p.step,
                p.mse_mean,
                p.mse_stderr,
                p.n,
                EvalPoint::field(p.psnr_mean),
                EvalPoint::field(p.psnr_stderr),
                EvalPoint::field(p.ssim_mean),
                EvalPoint::field(p.ssim_stderr)
            ));
            rows.push((arm.to_string(), *p));
        }
        series.push(Series {
            label: arm.to_string(),
            points: points
                .iter()
                .map(|p| (p.step as f64, p.mse_mean, p.mse_stderr))
                .collect(),
        });
    }
    let results_csv = out.join("results.csv");
    crate::trainer::write_file(&results_csv, csv.as_bytes())?;
    let plot = Plot {
        title: match ablation {
            Ablation::FirstFrame => "First-frame conditioning: last-frame MSE".into(),
            Ablation::TextEncoder => "Text encoder: last-frame MSE".into(),
        },
        x_label: "training step".into(),
        y_label: "last-frame MSE".into(),
        series,
        log_y: false,
    };
    let stem = out.join("plot");
    let (plot_png, plot_svg) = plot.write(&stem).map_err(|source| TrainError::Io {
        path: stem.with_extension("png"),
        source,
    })?;
    Ok(AblateSummary {
        rows,
        finished,
        results_csv,
        plot_png,
        plot_svg,
        missing,
    })
}
