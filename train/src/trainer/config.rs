//! The training config: one struct for `avdc-train`, `avdc-finetune`, `avdc-eval`, `avdc-sample` and
//! `avdc-ablate`, loaded from a preset TOML in `configs/` with `--set key=value` overrides and saved, resolved,
//! in every run folder (`RUN/config.toml`) and hashed into every checkpoint.
//!
//! On `--resume` the run's own saved config is the base; only the keys in [`RESUMABLE_KEYS`] may be changed
//! (how long to train, how often to save, where the data lives); any other change is refused with the key named,
//! because it would change what the saved weights mean (nanoGPT's rule: shapes come from the checkpoint).
//!
//! Versions: a saved config outlives the code that wrote it, and a new key's default is chosen for new runs,
//! not for what old code did. So [`RunConfig::version`] says which code's meaning a file has, and reading an
//! older one upgrades it step by step to [`RunConfig::VERSION`] with the values that code used:
//!
//! - **0 → 1**: `data.last_batch` did not exist; the loader gave each epoch's last batch only the clips left,
//!   so version 0 reads as `last_batch = "short"` (new runs default to `carry`, full batches).
//!
//! A *saved* config (a run's `RUN/config.toml`, a checkpoint's `config.toml`; [`RunConfig::load_saved`])
//! without `version` is version 0: it was written before the key existed. A *preset* (`configs/*.toml`, a
//! user's `--config` file; [`RunConfig::load`]) without it is the current version, so its defaults are today's.
//! A version newer than this code's is refused naming the file, not guessed at.

use std::path::{Path, PathBuf};

use avdc_checkpoints::config as cfgload;
use avdc_datasets::loader::LastBatch;
use avdc_datasets::sampler::Sampler;
use avdc_datasets::transform::Preprocess;
use serde::{Deserialize, Serialize};

use crate::diffusion::DiffusionConfig;
use crate::ema::EmaConfig;
use crate::model::UnetConfig;

/// Settings that may differ between a run's saved config and a `--resume` (dotted prefixes).
pub const RESUMABLE_KEYS: &[&str] = &[
    "train.steps",
    "train.save_every",
    "train.sample_every",
    "train.log_every",
    "train.keep_last",
    "train.keep_every",
    "data.path",
    "data.threads",
    "data.prefetch",
    "data.cache_mb",
    "sample",
];

/// Everything a run needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Which code's meaning the file has (module docs); absent in configs saved before versions existed (0).
    #[serde(default)]
    pub version: u32,
    /// The network (UNet + Perceiver), see [`UnetConfig`] presets.
    pub model: UnetConfig,
    /// The diffusion (schedule, sampling, CFG drop).
    #[serde(default)]
    pub diffusion: DiffusionConfig,
    /// The dataset and how clips are drawn from it.
    pub data: DataConfig,
    /// The frozen text encoder.
    pub text: TextConfig,
    /// Optimisation, EMA, checkpointing.
    pub train: TrainConfig,
    /// Milestone / evaluation sampling.
    #[serde(default)]
    pub sample: SampleConfig,
    /// Where the initial weights came from (fine-tuning), recorded by `avdc-finetune`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<Provenance>,
}

/// The dataset section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// Dataset folder written by `avdc-ingest` (made absolute when a run is created).
    pub path: PathBuf,
    /// Clip sampler (`{kind = "adaptive", frames = 8}`, ...); `frames` must equal `model.sample_per_seq`.
    pub sampler: Sampler,
    /// Crop / resize preset; its output size must equal `model.image_size`.
    pub preprocess: Preprocess,
    /// Every `holdout_every`-th video (in the dataset's video order) is held out for evaluation and never
    /// trained on; 0 holds nothing out (evaluation then runs on training videos and says so).
    #[serde(default)]
    pub holdout_every: usize,
    /// What a training step does at the end of an epoch: `carry` (default) fills the batch from the next
    /// epoch's order so every batch has `train.batch_size` clips, `short` gives the epoch's last batch only the
    /// clips left (the original's `DataLoader`), `drop` leaves those clips out of that epoch. Evaluation clips
    /// do not depend on it. It changes which clips every later step sees, so a resume cannot change it.
    #[serde(default)]
    pub last_batch: LastBatch,
    /// Decode threads of the loader.
    #[serde(default = "default_threads")]
    pub threads: usize,
    /// Batches prepared ahead.
    #[serde(default = "default_prefetch")]
    pub prefetch: usize,
    /// Memory for the loader's clip cache, MiB (used only when every clip is deterministic, e.g. Bridge's
    /// uniform sampler without random crops; 0 disables it).
    #[serde(default = "default_cache_mb")]
    pub cache_mb: u64,
}

fn default_cache_mb() -> u64 {
    1024
}

fn default_threads() -> usize {
    2
}
fn default_prefetch() -> usize {
    4
}

/// Which frozen text encoder produces the task tokens.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EncoderChoice {
    /// Pretrained CLIP text model from `weights` + `config` (HF `openai/clip-vit-base-patch32`).
    Clip,
    /// Pretrained T5 encoder from `weights` + `config` (HF `t5-base`).
    T5,
    /// A seeded, randomly initialised encoder of CLIP's architecture (no weights needed; **not** CLIP).
    RandomClip,
}

/// The text section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TextConfig {
    /// Encoder kind.
    pub encoder: EncoderChoice,
    /// `tokenizer.json` (made absolute when a run is created).
    pub tokenizer: PathBuf,
    /// `model.safetensors` of the pretrained encoder (`clip`, `t5`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<PathBuf>,
    /// `config.json` of the pretrained encoder (`clip`, `t5`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<PathBuf>,
    /// Width of the random encoder (`random_clip`); must equal `model.task_token_channels`.
    #[serde(default = "default_random_width")]
    pub random_width: usize,
    /// Layers of the random encoder.
    #[serde(default = "default_random_layers")]
    pub random_layers: usize,
    /// Heads of the random encoder.
    #[serde(default = "default_random_heads")]
    pub random_heads: usize,
    /// Seed of the random encoder.
    #[serde(default)]
    pub random_seed: u64,
}

fn default_random_width() -> usize {
    512
}
fn default_random_layers() -> usize {
    2
}
fn default_random_heads() -> usize {
    8
}

/// The optimisation section (AVDC's Trainer constants are the defaults, `docs/reference.md#trainer-constants`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Optimizer steps of the whole run.
    pub steps: u64,
    /// Samples per micro-batch.
    pub batch_size: usize,
    /// Micro-batches per optimizer step (each loss divided by this).
    #[serde(default = "one")]
    pub grad_accum: usize,
    /// Adam learning rate (constant, as the original).
    #[serde(default = "default_lr")]
    pub lr: f64,
    /// Adam betas.
    #[serde(default = "default_betas")]
    pub betas: [f64; 2],
    /// Adam epsilon (torch's 1e-8; burn's default would be 1e-5).
    #[serde(default = "default_eps")]
    pub eps: f64,
    /// Global gradient-norm clip (`None` to disable).
    #[serde(default = "default_clip")]
    pub grad_clip: Option<f64>,
    /// EMA settings (ema_pytorch 0.2.3 with AVDC's arguments).
    #[serde(default)]
    pub ema: EmaConfig,
    /// Checkpoint every this many steps (the original's `save_and_sample_every`).
    pub save_every: u64,
    /// Write EMA sample strips / GIFs every this many steps (0 = only at the end).
    #[serde(default)]
    pub sample_every: u64,
    /// Print a progress line every this many steps when stdout is not a terminal.
    #[serde(default = "default_log_every")]
    pub log_every: u64,
    /// The one seed of every random draw (init, data order, crops, t, noise, CFG drop).
    #[serde(default)]
    pub seed: u64,
    /// Keep the newest this many checkpoints.
    #[serde(default = "default_keep_last")]
    pub keep_last: usize,
    /// Also keep every checkpoint whose step is a multiple of this (0 = none).
    #[serde(default)]
    pub keep_every: u64,
}

fn one() -> usize {
    1
}
fn default_lr() -> f64 {
    1e-4
}
fn default_betas() -> [f64; 2] {
    [0.9, 0.99]
}
fn default_eps() -> f64 {
    1e-8
}
fn default_clip() -> Option<f64> {
    Some(1.0)
}
fn default_log_every() -> u64 {
    10
}
fn default_keep_last() -> usize {
    3
}

/// Sampling settings for milestones, evaluation and `avdc-sample`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleConfig {
    /// Sampling steps of milestones, evaluation and `avdc-sample` (DDIM below `diffusion.timesteps`, ancestral
    /// DDPM at it). Absent: `diffusion.sampling_timesteps`, the original's `sampling_timesteps`, so that one
    /// key sets what the original's one argument does; this key exists to change it on `--resume`, where the
    /// diffusion section is fixed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<usize>,
    /// Classifier-free guidance weight (0 = off).
    pub guidance: f64,
    /// Validation clips rendered at each milestone.
    pub clips: usize,
    /// Enlargement of the strips and GIFs.
    pub scale: u32,
}

impl Default for SampleConfig {
    fn default() -> Self {
        SampleConfig {
            steps: None,
            guidance: 0.0,
            clips: 2,
            scale: 4,
        }
    }
}

/// Where a fine-tuned run's initial weights came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// Source run folder or checkpoint folder.
    pub source: PathBuf,
    /// Step of the source checkpoint.
    pub step: u64,
    /// `ema` or `online`.
    pub weights: String,
    /// sha256 of the source weights file.
    pub weights_sha256: String,
}

/// A config that cannot be used; names the key.
#[derive(Debug, thiserror::Error)]
pub enum RunConfigError {
    /// Loading / parsing failed.
    #[error(transparent)]
    Load(#[from] cfgload::ConfigError),
    /// Two settings contradict each other.
    #[error("config key `{key}`: {reason}")]
    Inconsistent {
        /// The key at fault.
        key: &'static str,
        /// Why.
        reason: String,
    },
    /// A config written by a newer avdc.
    #[error(
        "{path}: config version {found} is newer than this avdc's ({supported}); use the avdc that wrote it or a newer one"
    )]
    FutureVersion {
        /// The file (or, for a resume check, the run folder).
        path: PathBuf,
        /// The file's `version`.
        found: u32,
        /// [`RunConfig::VERSION`].
        supported: u32,
    },
    /// A resume tried to change a setting that defines the saved weights.
    #[error(
        "cannot change `{key}` when resuming run {run}: it defines the saved weights (start a new run, or fine-tune from this one with avdc-finetune)"
    )]
    ChangedOnResume {
        /// The key.
        key: String,
        /// The run folder.
        run: PathBuf,
    },
}

fn absolute(p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir()
            .map(|d| d.join(p))
            .unwrap_or_else(|_| p.to_path_buf())
    }
}

/// Upgrades a config table of version `from` to [`RunConfig::VERSION`] (module docs), in place.
fn upgrade_table(table: &mut toml::Table, from: u32) {
    if from < 1
        && let Some(toml::Value::Table(data)) = table.get_mut("data")
    {
        data.insert(
            "last_batch".into(),
            toml::Value::String(LastBatch::Short.as_str().into()),
        );
    }
    table.insert(
        "version".into(),
        toml::Value::Integer(i64::from(RunConfig::VERSION)),
    );
}

/// The `version` of a config table (`missing` when it has none); a newer one than this code's is an error.
fn table_version(table: &toml::Table, missing: u32, what: &Path) -> Result<u32, RunConfigError> {
    let version = match table.get("version") {
        None => missing,
        Some(toml::Value::Integer(v)) => u32::try_from(*v).map_err(|_| {
            RunConfigError::Load(cfgload::ConfigError::Invalid {
                what: what.display().to_string(),
                message: format!("`version` = {v} is not a version number"),
            })
        })?,
        Some(other) => {
            return Err(RunConfigError::Load(cfgload::ConfigError::Invalid {
                what: what.display().to_string(),
                message: format!("`version` must be an integer, not {other}"),
            }));
        }
    };
    if version > RunConfig::VERSION {
        return Err(RunConfigError::FutureVersion {
            path: what.to_path_buf(),
            found: version,
            supported: RunConfig::VERSION,
        });
    }
    Ok(version)
}

impl RunConfig {
    /// The config version this code writes (module docs).
    pub const VERSION: u32 = 1;

    /// Loads a preset file (`configs/*.toml`, a user's `--config`) with overrides and checks it. Without
    /// `version` it is a file for this code: today's defaults apply.
    pub fn load(path: &Path, sets: &[String]) -> Result<RunConfig, RunConfigError> {
        Self::load_versioned(path, sets, Self::VERSION)
    }

    /// Loads a saved config (a run folder's or a checkpoint's `config.toml`) with overrides and checks it.
    /// Without `version` it was written before versions existed (version 0) and is upgraded with what that
    /// code did (module docs) before the overrides apply.
    pub fn load_saved(path: &Path, sets: &[String]) -> Result<RunConfig, RunConfigError> {
        Self::load_versioned(path, sets, 0)
    }

    /// [`RunConfig::load_saved`] of a saved config's text (a checkpoint's `config.toml` read from memory);
    /// `what` names it in errors.
    pub fn parse_saved(text: &str, what: &Path) -> Result<RunConfig, RunConfigError> {
        let table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            RunConfigError::Load(cfgload::ConfigError::Invalid {
                what: what.display().to_string(),
                message: e.to_string(),
            })
        })?;
        Self::from_versioned_table(table, &[], 0, what)
    }

    fn load_versioned(
        path: &Path,
        sets: &[String],
        missing: u32,
    ) -> Result<RunConfig, RunConfigError> {
        let table = cfgload::read_table(path)?;
        Self::from_versioned_table(table, sets, missing, path)
    }

    fn from_versioned_table(
        mut table: toml::Table,
        sets: &[String],
        missing: u32,
        what: &Path,
    ) -> Result<RunConfig, RunConfigError> {
        let version = table_version(&table, missing, what)?;
        upgrade_table(&mut table, version);
        cfgload::apply_overrides(&mut table, sets)?;
        let c: RunConfig = cfgload::from_table(table, &what.display().to_string())?;
        c.validate()?;
        Ok(c)
    }

    /// This config brought to [`RunConfig::VERSION`]: a config deserialised without the version upgrade (its
    /// `version` is then what the file said, 0 when it said nothing) means what its version's code did. The
    /// caller has refused a newer version.
    fn upgraded(&self) -> Result<RunConfig, RunConfigError> {
        if self.version >= Self::VERSION {
            return Ok(self.clone());
        }
        let mut table = match toml::Value::try_from(self) {
            Ok(toml::Value::Table(t)) => t,
            Ok(_) => toml::Table::new(),
            Err(e) => {
                return Err(RunConfigError::Load(cfgload::ConfigError::Invalid {
                    what: "resolved config".into(),
                    message: e.to_string(),
                }));
            }
        };
        upgrade_table(&mut table, self.version);
        Ok(cfgload::from_table(table, "resolved config")?)
    }

    /// This config with `key=value` overrides applied (and checked).
    pub fn with_overrides(&self, sets: &[String]) -> Result<RunConfig, RunConfigError> {
        if sets.is_empty() {
            return Ok(self.clone());
        }
        let text = self.to_toml()?;
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            RunConfigError::Load(cfgload::ConfigError::Invalid {
                what: "resolved config".into(),
                message: e.to_string(),
            })
        })?;
        cfgload::apply_overrides(&mut table, sets)?;
        let c: RunConfig = cfgload::from_table(table, "--set")?;
        c.validate()?;
        Ok(c)
    }

    /// Makes every path absolute (a run is later resumed from any working directory, e.g. by cron).
    pub fn absolutize(&mut self) {
        self.data.path = absolute(&self.data.path);
        self.text.tokenizer = absolute(&self.text.tokenizer);
        self.text.weights = self.text.weights.as_deref().map(absolute);
        self.text.config = self.text.config.as_deref().map(absolute);
    }

    /// Sampling steps of milestones, evaluation and `avdc-sample`: `sample.steps`, else
    /// `diffusion.sampling_timesteps`.
    pub fn sample_steps(&self) -> usize {
        self.sample
            .steps
            .unwrap_or(self.diffusion.sampling_timesteps)
    }

    /// Checks that the sections agree with each other.
    pub fn validate(&self) -> Result<(), RunConfigError> {
        if self.version != Self::VERSION {
            return Err(RunConfigError::Inconsistent {
                key: "version",
                reason: format!(
                    "{} but this avdc reads configs of version {} (older saved ones are upgraded when read)",
                    self.version,
                    Self::VERSION
                ),
            });
        }
        let frames = self.data.sampler.frames();
        if frames != self.model.sample_per_seq {
            return Err(RunConfigError::Inconsistent {
                key: "data.sampler.frames",
                reason: format!(
                    "{frames} frames per clip but model.sample_per_seq = {}",
                    self.model.sample_per_seq
                ),
            });
        }
        let out = self
            .data
            .preprocess
            .resize
            .or(self.data.preprocess.random_crop)
            .or(self.data.preprocess.center_crop);
        match out {
            Some(s) if [s.height as usize, s.width as usize] == self.model.image_size => {}
            Some(s) => {
                return Err(RunConfigError::Inconsistent {
                    key: "data.preprocess",
                    reason: format!(
                        "produces {}x{} (WxH) frames but model.image_size = {:?} (HxW)",
                        s.width, s.height, self.model.image_size
                    ),
                });
            }
            None => {
                return Err(RunConfigError::Inconsistent {
                    key: "data.preprocess",
                    reason: "needs a resize or crop to the model's image_size".into(),
                });
            }
        }
        if self.text.encoder == EncoderChoice::RandomClip
            && self.text.random_width != self.model.task_token_channels
        {
            return Err(RunConfigError::Inconsistent {
                key: "text.random_width",
                reason: format!(
                    "{} but model.task_token_channels = {}",
                    self.text.random_width, self.model.task_token_channels
                ),
            });
        }
        if self.train.batch_size == 0 || self.train.grad_accum == 0 {
            return Err(RunConfigError::Inconsistent {
                key: "train.batch_size",
                reason: "batch_size and grad_accum must be at least 1".into(),
            });
        }
        if let Some(steps) = self.sample.steps
            && !(1..=self.diffusion.timesteps).contains(&steps)
        {
            return Err(RunConfigError::Inconsistent {
                key: "sample.steps",
                reason: format!(
                    "{steps} is not in 1..={} (diffusion.timesteps)",
                    self.diffusion.timesteps
                ),
            });
        }
        if self.train.save_every == 0 {
            return Err(RunConfigError::Inconsistent {
                key: "train.save_every",
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }

    /// Checks a resume: `self` is the saved config, `new` the saved config with the resume's overrides. Both
    /// are compared at [`RunConfig::VERSION`] ([`RunConfig::upgraded`]), so a checkpoint's config saved by older
    /// code, read without the upgrade, matches the run's upgraded one.
    pub fn check_resume(&self, new: &RunConfig, run: &Path) -> Result<(), RunConfigError> {
        let future = |c: &RunConfig| RunConfigError::FutureVersion {
            path: run.to_path_buf(),
            found: c.version,
            supported: Self::VERSION,
        };
        for c in [self, new] {
            if c.version > Self::VERSION {
                return Err(future(c));
            }
        }
        let (old, new) = (self.upgraded()?, new.upgraded()?);
        for key in cfgload::changed_keys(&old, &new) {
            let allowed = RESUMABLE_KEYS
                .iter()
                .any(|k| key == *k || key.starts_with(&format!("{k}.")));
            if !allowed {
                return Err(RunConfigError::ChangedOnResume {
                    key,
                    run: run.to_path_buf(),
                });
            }
        }
        Ok(())
    }

    /// sha256 of the resolved config, as this code serialises it (so with its `version`): what a checkpoint
    /// records as `config_hash` beside the `config.toml` it holds. Nothing refuses a resume on it; the resume
    /// rule is [`RunConfig::check_resume`], on the configs themselves.
    pub fn hash(&self) -> String {
        cfgload::hash(self)
    }

    /// The config as TOML.
    pub fn to_toml(&self) -> Result<String, RunConfigError> {
        Ok(cfgload::to_toml(self)?)
    }
}
