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

use avdc_checkpoints::store::LoadedCheckpoint;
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
use crate::model::{AvdcUnet, UnetConfig};
use crate::optim::Adam;

/// How a run is started or continued.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// The run folder.
    pub run: PathBuf,
    /// The resolved config of a new run (the command line's overrides already applied); ignored when the run
    /// exists, whose saved config is the base.
    pub config: Option<RunConfig>,
    /// `--resume`: continue the run (or start it from `config` if it does not exist yet).
    pub resume: bool,
    /// The command line's `--set` overrides of the saved config, on a resume (only [`super::RESUMABLE_KEYS`]
    /// may change).
    pub resume_sets: Vec<super::config::Override>,
    /// `data.path` of this invocation, new run or resume alike (fine-tuning and ablation arms set it).
    pub data: Option<PathBuf>,
    /// `train.steps` of this invocation, likewise.
    pub steps: Option<u64>,
    /// Stop this invocation at this step (the run's own target stays `train.steps`).
    pub max_steps: Option<u64>,
    /// Checkpoint and stop before this much wall time has passed.
    pub time_budget: Option<Duration>,
    /// The device (without autodiff): the model's, the optimizer's and, with `devices`, the first replica's.
    pub device: Device,
    /// Data parallel: the replicas' devices, the first being `device` (`train.batch_size` is the global batch,
    /// split into equal slices, one per device); empty or one for `device` alone.
    pub devices: Vec<Device>,
    /// Initial weights for a new run (fine-tuning): online weights as safetensors bytes.
    pub init_weights: Option<Vec<u8>>,
    /// The command line, recorded in the lock.
    pub command: String,
    /// SIGTERM/SIGINT flag.
    pub stop: StopFlag,
}

impl TrainOptions {
    /// Options for `run` with everything else at its default (no config, no resume, CPU).
    pub fn new(run: PathBuf, device: Device) -> TrainOptions {
        TrainOptions {
            run,
            config: None,
            resume: false,
            resume_sets: Vec::new(),
            data: None,
            steps: None,
            max_steps: None,
            time_budget: None,
            device,
            devices: Vec::new(),
            init_weights: None,
            command: String::new(),
            stop: StopFlag::never(),
        }
    }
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

/// The resolved config of a run: the saved one with the resume's overrides (checked against it), or the new
/// run's; then this invocation's `data` and `steps`. Paths stay as the user wrote them (module docs of
/// [`super::config`]).
fn resolve_config(opts: &TrainOptions) -> Result<(RunConfig, bool), TrainError> {
    let saved = opts.run.join("config.toml");
    let existed = saved.exists();
    let (base, mut cfg) = if existed {
        if !opts.resume {
            return Err(TrainError::RunExists(opts.run.clone()));
        }
        let base = RunConfig::load_saved(&saved, &[])?;
        let new = base.with_overrides(&opts.resume_sets)?;
        (Some(base), new)
    } else {
        let c = opts
            .config
            .clone()
            .ok_or_else(|| TrainError::NoConfig(opts.run.clone()))?;
        (None, c)
    };
    if let Some(d) = &opts.data {
        cfg.data.path = d.clone();
    }
    if let Some(s) = opts.steps {
        cfg.train.steps = s;
    }
    cfg.validate()?;
    if let Some(base) = base {
        base.check_resume(&cfg, &opts.run)?;
    }
    let n = opts.devices.len();
    if n > 1 && !cfg.train.batch_size.is_multiple_of(n) {
        return Err(TrainError::Usage {
            flag: "--devices",
            reason: format!(
                "train.batch_size = {} does not split into {n} equal slices, one per device (the batch is the global one: give a multiple of {n})",
                cfg.train.batch_size
            ),
        });
    }
    Ok((cfg, existed))
}

/// Saves the resolved config in the run folder (atomically).
pub fn save_config(run: &Path, cfg: &RunConfig) -> Result<(), TrainError> {
    let text = format!(
        "# Resolved config of this run (written by avdc-train; edit only the keys --resume may change).\n{}",
        cfg.to_toml()?
    );
    super::write_file(&run.join("config.toml"), text.as_bytes())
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

/// The identities a checkpoint records of its inputs, by content: a resume on other videos or another text
/// encoder is refused, whatever the paths say.
struct Inputs {
    /// The text encoder's short id, for messages.
    text: String,
    /// The text encoder's full id (weights or recipe, tokenizer, padding, config).
    text_id: String,
    /// The training videos' digest.
    dataset: String,
}

/// What a run holds between steps: everything a checkpoint saves.
struct Session {
    cfg: RunConfig,
    model: AvdcUnet,
    ema: Ema<AvdcUnet>,
    adam: Adam,
    step: u64,
    cursor: Cursor,
    rng: DiffusionRng,
    /// The newest checkpoint folder.
    checkpoint: Option<PathBuf>,
}

fn train_locked(opts: &TrainOptions) -> Result<TrainOutcome, TrainError> {
    let (cfg, existed) = resolve_config(opts)?;
    let t0 = Instant::now();
    let device = opts.device.clone();
    let ad = device.clone().autodiff();
    let checks = opts.run.join(data::DATASET_CHECKS_FILE);
    let (dataset, check) =
        data::open_dataset(&cfg.data.path, Some(&checks), data::hash_threads(&cfg))?;
    let dataset = Arc::new(dataset);
    let (mut embedder, cached) = build_embedder(&cfg.text, &cfg.data.path, &device)?;
    let inputs = Inputs {
        text: embedder.identity().to_string(),
        text_id: embedder.identity().id.clone(),
        dataset: dataset.videos_digest(),
    };
    let diffusion = GaussianDiffusion::new(cfg.diffusion.clone())?;
    let unet = cfg.unet(embedder.encoder().dim());
    let store = CheckpointStore::open(&opts.run)?;
    store.clean_stale()?;
    let mut log = vec![data::describe_check(&check)];
    log.extend(describe_devices(opts, &cfg));
    let mut s = match store.load_latest()? {
        Some(ck) => resume(ck, cfg, &unet, &inputs, opts, &mut log)?,
        None => {
            log.push(format!(
                "{} run {} ({} videos, text encoder: {}{})",
                if existed { "restarted" } else { "started" },
                opts.run.display(),
                dataset.len(),
                inputs.text,
                if cached { ", cached embeddings" } else { "" }
            ));
            start(cfg, &unet, opts)?
        }
    };
    // The loader is built before anything is written: a dataset with no training videos is refused here.
    let mut loader = data::train_loader(Arc::clone(&dataset), &s.cfg, s.cursor)?;
    // Written only now that data, text encoder, model, checkpoint and loader all loaded: a first start that
    // fails on a bad path leaves no config behind to block the corrected retry.
    save_config(&opts.run, &s.cfg)?;
    let metrics_path = opts.run.join("metrics.csv");
    let mut metrics = Metrics::open(&metrics_path, s.step).map_err(|source| TrainError::Io {
        path: metrics_path.clone(),
        source,
    })?;
    let target = s.cfg.train.steps;
    let stop_at = opts.max_steps.map_or(target, |m| m.min(target));
    let started_at = s.step;
    let progress = Progress::new("train", s.step, target, s.cfg.train.log_every);
    for line in &log {
        progress.println(line);
    }
    if s.step >= target && s.checkpoint.is_some() {
        progress.finish();
        return Ok(TrainOutcome {
            step: s.step,
            started_at,
            reason: StopReason::Finished,
            checkpoint: s.checkpoint,
            last_loss: None,
        });
    }
    let mut timing = Timing::new(&s.model);
    let mut last_loss = None;
    let reason = loop {
        if let Some(reason) = stop_before_next(opts, &s, stop_at, &timing, t0) {
            break reason;
        }
        let ts = Instant::now();
        let row;
        (s, row) = s.train_step(&mut loader, &mut embedder, &diffusion, &ad, &opts.devices)?;
        timing.stepped(ts.elapsed().as_secs_f64());
        last_loss = Some(row.loss);
        metrics.append(&row).map_err(|source| TrainError::Io {
            path: metrics_path.clone(),
            source,
        })?;
        progress.update(s.step, &format!("loss {:.4}", row.loss));
        if s.step.is_multiple_of(s.cfg.train.save_every) || s.step == target {
            let t = Instant::now();
            s.save(&store, &inputs, opts)?;
            timing.saved(t.elapsed().as_secs_f64());
        }
        let every = s.cfg.train.sample_every;
        if (every > 0 && s.step.is_multiple_of(every)) || s.step == target {
            let t = Instant::now();
            let written = milestone::write_milestone(
                &opts.run,
                &s.cfg,
                Arc::clone(&dataset),
                s.ema.model(),
                &diffusion,
                &mut embedder,
                &device,
                s.step,
            )?;
            timing.sampled(t.elapsed().as_secs_f64());
            if let Some(p) = written {
                progress.println(&format!("step {}: samples {}", s.step, p.display()));
            }
        }
    };
    // Always leave a checkpoint of the step reached (also of step 0 for a run stopped before its first step,
    // so that the untrained model can be evaluated).
    let step_dir = avdc_checkpoints::store::step_dir_name(s.step);
    if s.checkpoint.as_ref().is_none_or(|p| !p.ends_with(step_dir)) {
        s.save(&store, &inputs, opts)?;
    }
    progress.finish();
    Ok(TrainOutcome {
        step: s.step,
        started_at,
        reason,
        checkpoint: s.checkpoint,
        last_loss,
    })
}

/// The log line of a data-parallel run.
fn describe_devices(opts: &TrainOptions, cfg: &RunConfig) -> Option<String> {
    let n = opts.devices.len();
    (n > 1).then(|| {
        format!(
            "data parallel over {n} devices: global batch {}, {} per device",
            cfg.train.batch_size,
            cfg.train.batch_size / n
        )
    })
}

/// Why the loop stops before the next step, if it does: `train.steps` or `--max-steps` reached, a signal, or
/// no room in the time budget for one more step and the final checkpoint.
fn stop_before_next(
    opts: &TrainOptions,
    s: &Session,
    stop_at: u64,
    timing: &Timing,
    t0: Instant,
) -> Option<StopReason> {
    if s.step >= stop_at {
        return Some(if s.step >= s.cfg.train.steps {
            StopReason::Finished
        } else {
            StopReason::MaxSteps
        });
    }
    if opts.stop.is_set() {
        return Some(StopReason::Signal);
    }
    let over = opts
        .time_budget
        .is_some_and(|budget| !timing.room_for_step(&s.cfg, s.step + 1, t0.elapsed(), budget));
    over.then_some(StopReason::TimeBudget)
}

/// A new run at step 0: the seed's weights (or the fine-tuning's initial ones), a fresh Adam and EMA.
fn start(cfg: RunConfig, unet: &UnetConfig, opts: &TrainOptions) -> Result<Session, TrainError> {
    let mut model = AvdcUnet::new(unet, &opts.device.clone().autodiff(), cfg.train.seed)?;
    if let Some(bytes) = &opts.init_weights {
        model = state::load_model(model, bytes, "initial weights")?;
    }
    Ok(Session {
        ema: Ema::new(&model, cfg.train.ema.clone()),
        adam: Adam::new(cfg.train.optimizer.clone()),
        step: 0,
        cursor: Cursor::default(),
        rng: DiffusionRng::new(cfg.train.seed),
        checkpoint: None,
        model,
        cfg,
    })
}

/// Restores a run from its newest valid checkpoint, after checking that the checkpoint's config, videos and
/// text encoder are the ones `cfg` and `inputs` describe.
fn resume(
    ck: LoadedCheckpoint,
    cfg: RunConfig,
    unet: &UnetConfig,
    inputs: &Inputs,
    opts: &TrainOptions,
    log: &mut Vec<String>,
) -> Result<Session, TrainError> {
    for (p, why) in &ck.skipped {
        log.push(format!(
            "warning: skipped damaged checkpoint {}: {why}",
            p.display()
        ));
    }
    let bad = |reason: String| TrainError::BadState {
        path: ck.info.path.clone(),
        reason,
    };
    let st: TrainState =
        serde_json::from_value(ck.state.clone()).map_err(|e| bad(e.to_string()))?;
    // The checkpoint's own config is the authority: a hand edit of RUN/config.toml that changes a
    // shape-defining key is refused like a `--set` would be.
    if let Some(text) = ck.files.get("config.toml") {
        let what = ck.info.path.join("config.toml");
        let text = std::str::from_utf8(text).map_err(|e| bad(format!("config.toml: {e}")))?;
        RunConfig::parse_saved(text, &what)?.check_resume(&cfg, &opts.run)?;
    }
    // The loader position and the weights mean what they mean only on the same videos and the same text
    // features: the paths may move (they are resumable), the contents may not change.
    let mismatch = |what: String| TrainError::ResumeMismatch {
        run: opts.run.clone(),
        what,
    };
    if !st.dataset.is_empty() && st.dataset != inputs.dataset {
        return Err(mismatch(format!(
            "data.path {} holds other videos than the run was trained on (videos digest {} here, {} in {}); point data.path at the run's dataset, or fine-tune from this run with avdc-finetune",
            cfg.data.path.display(),
            super::short_digest(&inputs.dataset),
            super::short_digest(&st.dataset),
            ck.info.path.display()
        )));
    }
    if !st.text_encoder_id.is_empty() && st.text_encoder_id != inputs.text_id {
        return Err(mismatch(format!(
            "the text encoder is not the one the run was trained with ({} here, {} in {}): the contents of text.tokenizer, text.weights or text.config ({}) changed",
            inputs.text,
            st.text_encoder,
            ck.info.path.display(),
            cfg.text.tokenizer().display()
        )));
    }
    let file = |name: &str| {
        ck.files
            .get(name)
            .ok_or_else(|| bad(format!("{name} is missing")))
    };
    let what = |name: &str| ck.info.path.join(name).display().to_string();
    let ad = opts.device.clone().autodiff();
    let model = AvdcUnet::new(unet, &ad, cfg.train.seed)?;
    let model = state::load_model(model, file(MODEL_FILE)?, &what(MODEL_FILE))?;
    let mut adam = Adam::new(cfg.train.optimizer.clone());
    state::load_optimizer(
        &mut adam,
        &model,
        file(OPTIMIZER_FILE)?,
        &what(OPTIMIZER_FILE),
        &ad,
    )?;
    let ema_model = AvdcUnet::new(unet, &opts.device, cfg.train.seed)?;
    let ema_model = state::load_model(ema_model, file(EMA_FILE)?, &what(EMA_FILE))?;
    log.push(format!(
        "resumed {} at step {}",
        opts.run.display(),
        st.step
    ));
    Ok(Session {
        ema: Ema::from_parts(ema_model, st.ema, cfg.train.ema.clone()),
        model,
        adam,
        step: st.step,
        cursor: st.cursor,
        rng: DiffusionRng::from_state(st.rng),
        checkpoint: Some(ck.info.path.clone()),
        cfg,
    })
}

impl Session {
    /// One optimizer step: `train.grad_accum` micro-batches, their gradients summed in order, one clipped
    /// Adam step and one EMA update. Returns the session after it (by value: the model moves through the
    /// optimizer, so its weights can be updated in place) and the metrics row.
    fn train_step(
        mut self,
        loader: &mut Loader,
        embedder: &mut avdc_text::TextEmbedder,
        diffusion: &GaussianDiffusion,
        ad: &Device,
        devices: &[Device],
    ) -> Result<(Session, Row), TrainError> {
        let ts = Instant::now();
        let accum = self.cfg.train.grad_accum;
        let mut loss = 0.0f32;
        let mut grads = Vec::with_capacity(accum);
        let mut samples = 0usize;
        for _ in 0..accum {
            let batch: Batch = loader.next().ok_or(TrainError::LoaderEnded)??;
            self.cursor = batch.next;
            samples += batch.len();
            let tokens = embedder.embed_tensor(&batch.tasks, ad)?;
            let x = tensor4(batch.x, batch.x_shape, ad);
            let xc = tensor4(batch.x_cond, batch.x_cond_shape, ad);
            let part = step::loss_and_grads(
                &self.model,
                diffusion,
                x,
                xc,
                tokens,
                &mut self.rng,
                accum,
                devices,
            )?;
            loss += part.loss;
            grads.push(part.grads);
        }
        let grads = crate::parallel::sum_grads(&self.model, grads);
        if !loss.is_finite() {
            return Err(TrainError::NonFinite {
                step: self.step + 1,
                value: loss,
                last_checkpoint: self.checkpoint.clone(),
            });
        }
        let (updated, report) = self.adam.clip_and_step(self.model, grads)?;
        self.model = updated;
        self.step += 1;
        self.ema.update(&self.model)?;
        let secs = ts.elapsed().as_secs_f64();
        let row = Row {
            step: self.step,
            loss,
            grad_norm: report.total_norm,
            lr: self.cfg.train.optimizer.lr,
            samples_per_s: samples as f64 / secs.max(1e-9),
            seconds: secs,
            samples,
        };
        Ok((self, row))
    }

    /// Writes a checkpoint of the current step and applies the retention rule.
    fn save(
        &mut self,
        store: &CheckpointStore,
        inputs: &Inputs,
        opts: &TrainOptions,
    ) -> Result<(), TrainError> {
        let st = TrainState {
            step: self.step,
            cursor: self.cursor,
            rng: self.rng.state(),
            ema: self.ema.state(),
            config_hash: self.cfg.hash(),
            text_encoder: inputs.text.clone(),
            text_encoder_id: inputs.text_id.clone(),
            dataset: inputs.dataset.clone(),
            versions: state::versions(),
        };
        let files = [
            (MODEL_FILE, state::model_bytes(&self.model)?),
            (EMA_FILE, state::model_bytes(self.ema.model())?),
            (OPTIMIZER_FILE, state::optimizer_bytes(&self.adam)?),
            ("config.toml", self.cfg.to_toml()?.into_bytes()),
        ];
        let refs: Vec<(&str, &[u8])> = files.iter().map(|(n, b)| (*n, b.as_slice())).collect();
        let state_json = serde_json::to_value(&st).map_err(|e| TrainError::BadState {
            path: opts.run.clone(),
            reason: e.to_string(),
        })?;
        let info = store.save(self.step, &refs, &state_json)?;
        store.retain(Retention {
            keep_last: self.cfg.train.keep_last,
            keep_every: self.cfg.train.keep_every,
        })?;
        self.checkpoint = Some(info.path);
        Ok(())
    }
}

/// What the time budget needs to know: how long a step, a save and a milestone take.
struct Timing {
    /// Smoothed step time (unknown before the first step).
    step: Option<f64>,
    /// The longest save so far.
    save: f64,
    /// The longest milestone so far.
    milestone: f64,
}

impl Timing {
    fn new(model: &AvdcUnet) -> Timing {
        // Before the first save is timed, assume 400 MB/s for model + EMA + two Adam moments (f32).
        let param_bytes: usize = model
            .param_infos()
            .iter()
            .map(|p| p.shape.iter().product::<usize>() * 4)
            .sum();
        Timing {
            step: None,
            save: (4 * param_bytes) as f64 / 400e6,
            milestone: 0.0,
        }
    }

    fn stepped(&mut self, secs: f64) {
        self.step = Some(self.step.map_or(secs, |s| 0.8 * s + 0.2 * secs));
    }

    fn saved(&mut self, secs: f64) {
        self.save = self.save.max(secs);
    }

    fn sampled(&mut self, secs: f64) {
        self.milestone = self.milestone.max(secs);
    }

    /// Whether step `next`, its milestone if one is due, and the final checkpoint fit in what is left of
    /// `budget`, with a margin (before the first step only the final save is budgeted).
    fn room_for_step(
        &self,
        cfg: &RunConfig,
        next: u64,
        elapsed: Duration,
        budget: Duration,
    ) -> bool {
        let every = cfg.train.sample_every;
        let milestone_due = every > 0 && next.is_multiple_of(every);
        let need = elapsed.as_secs_f64()
            + self.step.map_or(0.0, |s| 1.5 * s)
            + if milestone_due { self.milestone } else { 0.0 }
            + 2.0 * self.save
            + 1.0;
        need <= budget.as_secs_f64()
    }
}
