//! The training loop: `avdc-train` / `avdc-train --resume` / `avdc-finetune` all end up in [`train`].
//!
//! Reads top to bottom like nanoGPT's `train.py`: lock the run, resolve the config, build data, text encoder,
//! model, EMA and optimizer, restore the newest valid checkpoint, then loop over steps, logging, sampling and
//! checkpointing at fixed intervals. The loop stops at `train.steps` (the run is finished), at `--max-steps`, at
//! the `--time-budget`, or at SIGTERM/SIGINT — always at a step boundary and after a checkpoint, so the next
//! `--resume` continues at exactly the same step, batch and random draw (`docs/reference.md#resume`: the original
//! resumes
//! neither RNG nor data position, writes checkpoints in place and has no lock).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use avdc_checkpoints::{CheckpointStore, Retention, RunLock};
use avdc_datasets::loader::{Batch, Cursor, Loader};
use burn::tensor::{Device, Tensor, TensorData};

use super::config::RunConfig;
use super::data;
use super::metrics::{Metrics, Row};
use super::progress::Progress;
use super::signals::StopFlag;
use super::state::{self, EMA_FILE, MODEL_FILE, OPTIMIZER_FILE, TrainState};
use super::text::build_embedder;
use super::{TrainError, milestone, step};
use crate::diffusion::{DiffusionRng, GaussianDiffusion};
use crate::ema::Ema;
use crate::model::AvdcUnet;
use crate::optim::{Adam, AdamConfig};

/// How a run is started.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// The run folder.
    pub run: PathBuf,
    /// The config of a new run (ignored when the run exists: its saved config is used).
    pub config: Option<ConfigSource>,
    /// `--set key=value` overrides.
    pub sets: Vec<String>,
    /// `--resume`: continue the run (or start it if it does not exist yet).
    pub resume: bool,
    /// Stop this invocation at this step (the run's own target stays `train.steps`).
    pub max_steps: Option<u64>,
    /// Checkpoint and stop before this much wall time has passed.
    pub time_budget: Option<Duration>,
    /// The device (without autodiff).
    pub device: Device,
    /// Initial weights for a new run (fine-tuning): online weights as safetensors bytes.
    pub init_weights: Option<Vec<u8>>,
    /// The command line, recorded in the lock.
    pub command: String,
    /// SIGTERM/SIGINT flag.
    pub stop: StopFlag,
}

/// Where a new run's config comes from.
#[derive(Debug, Clone)]
pub enum ConfigSource {
    /// A preset TOML file (`configs/*.toml`); `--set` overrides apply.
    Preset(PathBuf),
    /// An already resolved config (fine-tuning builds one); `--set` overrides apply.
    Resolved(Box<RunConfig>),
}

/// Why a training invocation returned without error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// `train.steps` reached: the run is finished.
    Finished,
    /// `--max-steps` reached.
    MaxSteps,
    /// The time budget would have been exceeded by another step.
    TimeBudget,
    /// SIGTERM or SIGINT.
    Signal,
}

impl StopReason {
    /// The reason in words, for the one-line summaries of the binaries.
    pub fn describe(self) -> &'static str {
        match self {
            StopReason::Finished => "finished",
            StopReason::MaxSteps => "stopped at --max-steps",
            StopReason::TimeBudget => "stopped before the time budget ran out",
            StopReason::Signal => "stopped by a signal",
        }
    }
}

/// What a training invocation did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOutcome {
    /// Step reached.
    pub step: u64,
    /// Step the invocation started from.
    pub started_at: u64,
    /// Why it stopped.
    pub reason: StopReason,
    /// The newest checkpoint folder.
    pub checkpoint: Option<PathBuf>,
    /// Loss of the last step run by this invocation.
    pub last_loss: Option<f32>,
}

/// The resolved config of a run: the saved one (with overrides checked) or a new one from the preset.
fn resolve_config(opts: &TrainOptions) -> Result<(RunConfig, bool), TrainError> {
    let saved = opts.run.join("config.toml");
    if saved.exists() {
        if !opts.resume {
            return Err(TrainError::RunExists(opts.run.clone()));
        }
        let base = RunConfig::load_saved(&saved, &[])?;
        let mut new = RunConfig::load_saved(&saved, &opts.sets)?;
        new.absolutize();
        base.check_resume(&new, &opts.run)?;
        Ok((new, true))
    } else {
        let mut c = match &opts.config {
            None => return Err(TrainError::NoConfig(opts.run.clone())),
            Some(ConfigSource::Preset(preset)) => RunConfig::load(preset, &opts.sets)?,
            Some(ConfigSource::Resolved(c)) => c.with_overrides(&opts.sets)?,
        };
        c.absolutize();
        Ok((c, false))
    }
}

/// Saves the resolved config in the run folder (atomically).
pub fn save_config(run: &Path, cfg: &RunConfig) -> Result<(), TrainError> {
    let text = format!(
        "# Resolved config of this run (written by avdc-train; edit only the keys --resume may change).\n{}",
        cfg.to_toml()?
    );
    avdc_checkpoints::atomic::write_atomic(&run.join("config.toml"), text.as_bytes()).map_err(
        |source| TrainError::Io {
            path: run.join("config.toml"),
            source,
        },
    )
}

fn tensor4(data: Vec<f32>, shape: [usize; 4], device: &Device) -> Tensor<4> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

/// Runs (or continues) a training run. See the module docs for when it stops.
///
/// A start that fails before the run has a checkpoint (a bad path, a damaged or empty dataset, a loader error
/// at the first batch) takes back what it wrote — `config.toml`, `metrics.csv`, samples, the checksum cache,
/// `checkpoints/`, the lock file, and the run folder itself when this call created it — so the corrected
/// command starts cleanly instead of finding a run that exists. A run that had a `config.toml` before is never
/// touched this way.
pub fn train(opts: &TrainOptions) -> Result<TrainOutcome, TrainError> {
    let created = !opts.run.exists();
    let lock = RunLock::acquire(&opts.run, &opts.command)?;
    let had_config = opts.run.join("config.toml").exists();
    let result = train_locked(opts);
    if result.is_err() && !had_config {
        discard_failed_start(&opts.run, created);
    }
    drop(lock);
    result
}

/// Removes what a failed first start wrote into `run` (see [`train`]), unless a checkpoint was written.
fn discard_failed_start(run: &Path, created: bool) {
    let checkpoints = run.join("checkpoints");
    let has_checkpoint = CheckpointStore::open(run)
        .and_then(|s| s.list())
        .is_ok_and(|l| !l.is_empty());
    if has_checkpoint {
        return;
    }
    for f in ["config.toml", "metrics.csv", data::DATASET_CHECKS_FILE] {
        let _ = std::fs::remove_file(run.join(f));
    }
    let _ = std::fs::remove_file(checkpoints.join("latest"));
    let _ = std::fs::remove_dir(&checkpoints);
    let _ = std::fs::remove_dir_all(run.join("samples"));
    let _ = std::fs::remove_file(run.join("lock"));
    if created {
        let _ = std::fs::remove_dir(run);
    }
}

fn train_locked(opts: &TrainOptions) -> Result<TrainOutcome, TrainError> {
    let (cfg, existed) = resolve_config(opts)?;
    cfg.validate()?;
    let t0 = Instant::now();
    let device = opts.device.clone();
    let ad = device.clone().autodiff();

    // Data and text.
    let (dataset, check) = data::open_dataset(
        &cfg.data.path,
        Some(&opts.run.join(data::DATASET_CHECKS_FILE)),
        data::hash_threads(&cfg),
    )?;
    let dataset = Arc::new(dataset);
    let (mut embedder, cached) = build_embedder(&cfg.text, &cfg.data.path, &device)?;
    let text_id = embedder.identity().to_string();
    let text_full_id = embedder.identity().id.clone();
    let data_id = dataset.videos_digest();

    // Model, EMA, optimizer, diffusion.
    let diffusion = GaussianDiffusion::new(cfg.diffusion.clone())?;
    let mut model = AvdcUnet::new(&cfg.model, &ad, cfg.train.seed)?;
    let mut adam = Adam::new(AdamConfig {
        lr: cfg.train.lr,
        beta1: cfg.train.betas[0],
        beta2: cfg.train.betas[1],
        eps: cfg.train.eps,
        max_grad_norm: cfg.train.grad_clip,
    });
    let store = CheckpointStore::open(&opts.run)?;
    store.clean_stale()?;
    let mut step = 0u64;
    let mut cursor = Cursor::default();
    let mut rng = DiffusionRng::new(cfg.train.seed);
    let mut ema;
    let mut checkpoint = None;
    let mut log = vec![data::describe_check(&check)];
    match store.load_latest()? {
        Some(ck) => {
            for (p, why) in &ck.skipped {
                log.push(format!(
                    "warning: skipped damaged checkpoint {}: {why}",
                    p.display()
                ));
            }
            let st: TrainState =
                serde_json::from_value(ck.state.clone()).map_err(|e| TrainError::BadState {
                    path: ck.info.path.clone(),
                    reason: e.to_string(),
                })?;
            // The checkpoint's own config is the authority: a hand edit of RUN/config.toml that changes a
            // shape-defining key is refused like a `--set` would be.
            if let Some(text) = ck.files.get("config.toml") {
                let bad = |reason: String| TrainError::BadState {
                    path: ck.info.path.join("config.toml"),
                    reason,
                };
                let table: toml::Table = std::str::from_utf8(text)
                    .map_err(|e| bad(e.to_string()))?
                    .parse()
                    .map_err(|e: toml::de::Error| bad(e.to_string()))?;
                let saved: RunConfig = avdc_checkpoints::config::from_table(
                    table,
                    &ck.info.path.join("config.toml").display().to_string(),
                )
                .map_err(|e| bad(e.to_string()))?;
                saved.check_resume(&cfg, &opts.run)?;
            }
            // The loader position and the weights mean what they mean only on the same videos and the same
            // text features: `data.path` may move (it is resumable), the data may not change.
            if !st.dataset.is_empty() && st.dataset != data_id {
                return Err(TrainError::ResumeMismatch {
                    run: opts.run.clone(),
                    what: format!(
                        "data.path {} holds other videos than the run was trained on (videos digest {} here, {} in {}); point data.path at the run's dataset, or fine-tune from this run with avdc-finetune",
                        cfg.data.path.display(),
                        short(&data_id),
                        short(&st.dataset),
                        ck.info.path.display()
                    ),
                });
            }
            if !st.text_encoder_id.is_empty() && st.text_encoder_id != text_full_id {
                return Err(TrainError::ResumeMismatch {
                    run: opts.run.clone(),
                    what: format!(
                        "the text encoder is not the one the run was trained with ({text_id} here, {} in {}): its weights or tokenizer files changed",
                        st.text_encoder,
                        ck.info.path.display()
                    ),
                });
            }
            let file = |name: &str| {
                ck.files.get(name).ok_or_else(|| TrainError::BadState {
                    path: ck.info.path.clone(),
                    reason: format!("{name} is missing"),
                })
            };
            let what = |name: &str| ck.info.path.join(name).display().to_string();
            model = state::load_model(model, file(MODEL_FILE)?, &what(MODEL_FILE))?;
            state::load_optimizer(
                &mut adam,
                &model,
                file(OPTIMIZER_FILE)?,
                &what(OPTIMIZER_FILE),
                &ad,
            )?;
            let ema_model = AvdcUnet::new(&cfg.model, &device, cfg.train.seed)?;
            let ema_model = state::load_model(ema_model, file(EMA_FILE)?, &what(EMA_FILE))?;
            ema = Ema::from_parts(ema_model, st.ema, cfg.train.ema.clone());
            step = st.step;
            cursor = st.cursor;
            rng = DiffusionRng::from_state(st.rng);
            checkpoint = Some(ck.info.path.clone());
            log.push(format!("resumed {} at step {step}", opts.run.display()));
        }
        None => {
            if let Some(bytes) = &opts.init_weights {
                model = state::load_model(model, bytes, "initial weights")?;
            }
            ema = Ema::new(&model, cfg.train.ema.clone());
            log.push(format!(
                "{} run {} ({} videos, text encoder: {text_id}{})",
                if existed { "restarted" } else { "started" },
                opts.run.display(),
                dataset.len(),
                if cached { ", cached embeddings" } else { "" }
            ));
        }
    }
    // The loader is built before anything is written: a dataset with no training videos is refused here.
    let mut loader: Loader = data::train_loader(Arc::clone(&dataset), &cfg, cursor)?;
    // Written only now that data, text encoder, model, checkpoint and loader all loaded: a first start that
    // fails on a bad path leaves no config behind to block the corrected retry.
    save_config(&opts.run, &cfg)?;
    let mut metrics =
        Metrics::open(&opts.run.join("metrics.csv"), step).map_err(|source| TrainError::Io {
            path: opts.run.join("metrics.csv"),
            source,
        })?;

    let target = cfg.train.steps;
    let stop_at = opts.max_steps.map_or(target, |m| m.min(target));
    let started_at = step;
    let progress = Progress::new("train", step, target, cfg.train.log_every);
    for line in &log {
        progress.println(line);
    }
    let save = |step: u64,
                model: &AvdcUnet,
                ema: &Ema<AvdcUnet>,
                adam: &Adam,
                cursor: Cursor,
                rng: &DiffusionRng|
     -> Result<PathBuf, TrainError> {
        let st = TrainState {
            step,
            cursor,
            rng: rng.state(),
            ema: ema.state(),
            config_hash: cfg.hash(),
            text_encoder: text_id.clone(),
            text_encoder_id: text_full_id.clone(),
            dataset: data_id.clone(),
            versions: state::versions(),
        };
        let files = [
            (MODEL_FILE, state::model_bytes(model)?),
            (EMA_FILE, state::model_bytes(ema.model())?),
            (OPTIMIZER_FILE, state::optimizer_bytes(adam)?),
            ("config.toml", cfg.to_toml()?.into_bytes()),
        ];
        let refs: Vec<(&str, &[u8])> = files.iter().map(|(n, b)| (*n, b.as_slice())).collect();
        let state_json = serde_json::to_value(&st).map_err(|e| TrainError::BadState {
            path: opts.run.clone(),
            reason: e.to_string(),
        })?;
        let info = store.save(step, &refs, &state_json)?;
        store.retain(Retention {
            keep_last: cfg.train.keep_last,
            keep_every: cfg.train.keep_every,
        })?;
        Ok(info.path)
    };

    if step >= target && checkpoint.is_some() {
        progress.finish();
        return Ok(TrainOutcome {
            step,
            started_at,
            reason: StopReason::Finished,
            checkpoint,
            last_loss: None,
        });
    }

    let mut step_secs: Option<f64> = None;
    // Before the first save is timed, assume 400 MB/s for model + EMA + two Adam moments (f32).
    let param_bytes: usize = model
        .param_infos()
        .iter()
        .map(|p| p.shape.iter().product::<usize>() * 4)
        .sum();
    let mut save_secs = (4 * param_bytes) as f64 / 400e6;
    let mut milestone_secs = 0.0f64;
    let mut last_loss = None;
    let reason = loop {
        if step >= stop_at {
            break if step >= target {
                StopReason::Finished
            } else {
                StopReason::MaxSteps
            };
        }
        if opts.stop.is_set() {
            break StopReason::Signal;
        }
        if let Some(budget) = opts.time_budget {
            // Room for the next step (unknown before the first: then only the final save is budgeted), its
            // milestone if one is due, and the final checkpoint, with a margin.
            let next = step + 1;
            let milestone_due =
                cfg.train.sample_every > 0 && next.is_multiple_of(cfg.train.sample_every);
            let need = t0.elapsed().as_secs_f64()
                + step_secs.map_or(0.0, |s| 1.5 * s)
                + if milestone_due { milestone_secs } else { 0.0 }
                + 2.0 * save_secs
                + 1.0;
            if need > budget.as_secs_f64() {
                break StopReason::TimeBudget;
            }
        }
        let ts = Instant::now();
        let mut loss_value = 0.0f32;
        let mut grads = Vec::with_capacity(cfg.train.grad_accum);
        let mut samples = 0usize;
        for _ in 0..cfg.train.grad_accum {
            let batch: Batch = loader.next().ok_or(TrainError::LoaderEnded)??;
            cursor = batch.next;
            samples += batch.len();
            let tokens = embedder.embed_tensor(&batch.tasks, &ad)?;
            let x = tensor4(batch.x, batch.x_shape, &ad);
            let xc = tensor4(batch.x_cond, batch.x_cond_shape, &ad);
            let part = step::loss_and_grads(
                &model,
                &diffusion,
                x,
                xc,
                tokens,
                &mut rng,
                cfg.train.grad_accum,
            )?;
            loss_value += part.loss;
            grads.push(part.grads);
        }
        if grads.is_empty() {
            return Err(TrainError::LoaderEnded);
        }
        // The micro-batches' gradients, summed in order (gradient accumulation).
        let grads = crate::parallel::sum_grads(&model, grads);
        if !loss_value.is_finite() {
            return Err(TrainError::NonFinite {
                step: step + 1,
                value: loss_value,
                last_checkpoint: checkpoint.clone(),
            });
        }
        let (updated, report) = adam.clip_and_step(model, grads)?;
        model = updated;
        step += 1;
        ema.update(&model)?;
        let secs = ts.elapsed().as_secs_f64();
        step_secs = Some(step_secs.map_or(secs, |s| 0.8 * s + 0.2 * secs));
        last_loss = Some(loss_value);
        metrics
            .append(&Row {
                step,
                loss: loss_value,
                grad_norm: report.total_norm,
                lr: cfg.train.lr,
                samples_per_s: samples as f64 / secs.max(1e-9),
                seconds: secs,
                samples,
            })
            .map_err(|source| TrainError::Io {
                path: metrics.path().to_path_buf(),
                source,
            })?;
        progress.update(step, &format!("loss {loss_value:.4}"));
        if step.is_multiple_of(cfg.train.save_every) || step == target {
            let s0 = Instant::now();
            checkpoint = Some(save(step, &model, &ema, &adam, cursor, &rng)?);
            save_secs = save_secs.max(s0.elapsed().as_secs_f64());
        }
        let sample_now = (cfg.train.sample_every > 0
            && step.is_multiple_of(cfg.train.sample_every))
            || step == target;
        if sample_now {
            let m0 = Instant::now();
            let written = milestone::write_milestone(
                &opts.run,
                &cfg,
                Arc::clone(&dataset),
                ema.model(),
                &diffusion,
                &mut embedder,
                &device,
                step,
            )?;
            milestone_secs = milestone_secs.max(m0.elapsed().as_secs_f64());
            if let Some(p) = written {
                progress.println(&format!("step {step}: samples {}", p.display()));
            }
        }
    };
    // Always leave a checkpoint of the step reached (also of step 0 for a run stopped before its first step,
    // so that the untrained model can be evaluated).
    if checkpoint
        .as_ref()
        .is_none_or(|p| !p.ends_with(avdc_checkpoints::store::step_dir_name(step)))
    {
        checkpoint = Some(save(step, &model, &ema, &adam, cursor, &rng)?);
    }
    progress.finish();
    Ok(TrainOutcome {
        step,
        started_at,
        reason,
        checkpoint,
        last_loss,
    })
}

/// The first 16 hex digits of a digest, for messages.
fn short(digest: &str) -> &str {
    &digest[..16.min(digest.len())]
}
