//! The run config: one struct for `avdc-train`, `avdc-finetune`, `avdc-eval`, `avdc-sample` and `avdc-ablate`,
//! loaded from a preset TOML in `configs/` (the only place presets live), with `--set key=value` overrides
//! applied once, at the command line, and saved, resolved, in every run folder (`RUN/config.toml`) and in
//! every checkpoint.
//!
//! **One key per fact.** The clip length (`model.sample_per_seq`) and the frame size (`model.image_size`) are
//! stated once, in `[model]`; the sampler ([`RunConfig::sampler`]) and the preprocessing
//! ([`RunConfig::preprocess`], which ends in a resize to the frame size) take them from there. The width of the
//! text tokens is the text encoder's ([`TextConfig::token_width`]), and [`RunConfig::unet`] puts it into the
//! model's config. The sampling steps are `sample.steps` (`"ddpm"` = the diffusion's own `timesteps`).
//!
//! **Resume.** On `--resume` the run's own saved config is the base; only the keys in [`RESUMABLE_KEYS`] may
//! change (how long to train, how often to save and sample, where the data and the text encoder's files are);
//! any other change is refused with the key named, because it would change what the saved weights mean
//! (nanoGPT's rule: shapes come from the checkpoint). Paths are recorded as the user wrote them, so a run folder
//! can move: the trainer identifies the dataset and the text encoder by their contents, not their paths.
//!
//! **Versions.** A saved config outlives the code that wrote it, so [`RunConfig::version`] says which code's
//! meaning a file has, and reading an older one upgrades it to [`RunConfig::VERSION`] ([`upgrade`]). A saved
//! config (a run's `config.toml`, a checkpoint's; [`RunConfig::load_saved`]) without `version` is version 0;
//! a preset (`configs/*.toml`, a user's `--config`; [`RunConfig::load`]) without it is the current version. A
//! version newer than this code's is refused naming the file.

pub mod table;
mod upgrade;

use std::path::{Path, PathBuf};

use avdc_datasets::loader::LastBatch;
use avdc_datasets::sampler::{Sampler, SamplerKind};
use avdc_datasets::transform::{Preprocess, Size};
use serde::{Deserialize, Serialize};

use crate::checkpoint::WeightsChoice;
use crate::diffusion::DiffusionConfig;
use crate::ema::EmaConfig;
use crate::model::UnetConfig;
use crate::optim::AdamConfig;
pub use table::{ConfigError, Override};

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
    "text.tokenizer",
    "text.weights",
    "text.config",
    "sample",
];

/// Everything a run needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Which code's meaning the file has (module docs).
    #[serde(default)]
    pub version: u32,
    /// The network (UNet + Perceiver), with the clip length and frame size of the whole run.
    pub model: UnetConfig,
    /// The diffusion (schedule, CFG drop).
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
    /// Dataset folder written by `avdc-ingest`, as the user wrote it (relative paths resolve against the
    /// working directory).
    pub path: PathBuf,
    /// Clip sampler (`{kind = "adaptive"}`, `{kind = "frameskip", skip = 2}`, ...); clips are
    /// `model.sample_per_seq` frames long.
    pub sampler: SamplerKind,
    /// Crops before the final resize to `model.image_size`.
    #[serde(default)]
    pub preprocess: Crops,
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

/// The crops of the preprocessing, in order; the frames are then resized to `model.image_size` (a no-op when
/// the last crop already has that size). See `avdc_datasets::transform` for the steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Crops {
    /// Resize every stored frame to this size first (Meta-World's `Resize((240, 320))`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input_size: Option<Size>,
    /// Centred crop.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center_crop: Option<Size>,
    /// Clip-consistent random crop (centred when not training).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub random_crop: Option<Size>,
}

/// The text section: which frozen encoder makes the task tokens, each kind with only its own keys.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TextConfig {
    /// Pretrained CLIP text model (HF `openai/clip-vit-base-patch32`: 512-wide tokens).
    Clip {
        /// `tokenizer.json`.
        tokenizer: PathBuf,
        /// `model.safetensors`.
        weights: PathBuf,
        /// `config.json` (its `hidden_size` is the token width).
        config: PathBuf,
    },
    /// Pretrained T5 encoder (HF `t5-base`: 768-wide tokens).
    T5 {
        /// `tokenizer.json`.
        tokenizer: PathBuf,
        /// `model.safetensors`.
        weights: PathBuf,
        /// `config.json` (its `d_model` is the token width).
        config: PathBuf,
    },
    /// A seeded, randomly initialised encoder of CLIP's architecture (no weights needed; **not** CLIP).
    RandomClip {
        /// `tokenizer.json` (CLIP's).
        tokenizer: PathBuf,
        /// Width of the tokens.
        #[serde(default = "default_random_width")]
        width: usize,
        /// Transformer layers.
        #[serde(default = "default_random_layers")]
        layers: usize,
        /// Attention heads.
        #[serde(default = "default_random_heads")]
        heads: usize,
        /// Seed of the weights.
        #[serde(default)]
        seed: u64,
    },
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

impl TextConfig {
    /// The random encoder with its defaults (what `kind = "random_clip"` with only a tokenizer means).
    pub fn random_clip(tokenizer: PathBuf) -> TextConfig {
        TextConfig::RandomClip {
            tokenizer,
            width: default_random_width(),
            layers: default_random_layers(),
            heads: default_random_heads(),
            seed: 0,
        }
    }

    /// The `kind` as written in the file.
    pub fn kind(&self) -> &'static str {
        match self {
            TextConfig::Clip { .. } => "clip",
            TextConfig::T5 { .. } => "t5",
            TextConfig::RandomClip { .. } => "random_clip",
        }
    }

    /// The tokenizer file.
    pub fn tokenizer(&self) -> &Path {
        match self {
            TextConfig::Clip { tokenizer, .. }
            | TextConfig::T5 { tokenizer, .. }
            | TextConfig::RandomClip { tokenizer, .. } => tokenizer,
        }
    }

    /// Width of the tokens this encoder produces: `width` of the random encoder, else read from the
    /// pretrained encoder's `config.json` (CLIP's `hidden_size`, T5's `d_model`).
    pub fn token_width(&self) -> Result<usize, RunConfigError> {
        let bad = |e: avdc_text::TextError| RunConfigError::Text {
            key: "text.config",
            reason: e.to_string(),
        };
        match self {
            TextConfig::RandomClip { width, .. } => Ok(*width),
            TextConfig::Clip { config, .. } => {
                Ok(avdc_text::ClipTextConfig::from_json_file(config)
                    .map_err(bad)?
                    .hidden_size)
            }
            TextConfig::T5 { config, .. } => Ok(avdc_text::T5Config::from_json_file(config)
                .map_err(bad)?
                .d_model),
        }
    }
}

impl TextConfig {
    /// [`TextConfig::token_width`], or, when a pretrained encoder's `config.json` cannot be read, the width
    /// of the Hugging Face model its kind is documented as (CLIP ViT-B/32: 512, T5-base: 768). For describing
    /// and benchmarking a preset's model without the encoder's files; training builds the encoder and uses its
    /// width.
    pub fn token_width_or_documented(&self) -> usize {
        self.token_width().unwrap_or_else(|_| match self {
            TextConfig::T5 { .. } => avdc_text::T5Config::t5_base().d_model,
            _ => avdc_text::ClipTextConfig::vit_base_patch32().hidden_size,
        })
    }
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
    /// Adam with the global gradient-norm clip (`[train.optimizer]`: `lr`, `beta1`, `beta2`, `eps`,
    /// `max_grad_norm`).
    #[serde(default)]
    pub optimizer: AdamConfig,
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
fn default_log_every() -> u64 {
    10
}
fn default_keep_last() -> usize {
    3
}

/// How many denoising steps a sample takes: the diffusion's own `timesteps` (ancestral DDPM, the original's
/// default) or fewer (DDIM). In TOML and on the command line: `"ddpm"` or a number (a number equal to
/// `diffusion.timesteps` is DDPM too, as in the original).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SamplingSteps {
    /// This many steps.
    Steps(usize),
    /// DDPM: every diffusion step.
    #[default]
    Ddpm,
}

impl Serialize for SamplingSteps {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            SamplingSteps::Steps(n) => s.serialize_u64(*n as u64),
            SamplingSteps::Ddpm => s.serialize_str("ddpm"),
        }
    }
}

impl<'de> Deserialize<'de> for SamplingSteps {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = SamplingSteps;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("\"ddpm\" or a whole number of steps, 1 or more")
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<SamplingSteps, E> {
                self.visit_u64(u64::try_from(v).map_err(|_| E::custom(format!("{v} steps")))?)
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<SamplingSteps, E> {
                match usize::try_from(v) {
                    Ok(n) if n >= 1 => Ok(SamplingSteps::Steps(n)),
                    _ => Err(E::custom(format!(
                        "{v} steps (need 1 or more, or \"ddpm\")"
                    ))),
                }
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<SamplingSteps, E> {
                v.parse().map_err(E::custom)
            }
        }
        d.deserialize_any(V)
    }
}

impl SamplingSteps {
    /// The step count for a diffusion of `timesteps` steps.
    pub fn count(self, timesteps: usize) -> usize {
        match self {
            SamplingSteps::Steps(n) => n,
            SamplingSteps::Ddpm => timesteps,
        }
    }
}

impl std::str::FromStr for SamplingSteps {
    type Err = String;

    /// `ddpm`, or a whole number ≥ 1 (also `ddim:K`, the spelling of earlier versions).
    fn from_str(s: &str) -> Result<Self, String> {
        let s = s.trim();
        if s == "ddpm" {
            return Ok(SamplingSteps::Ddpm);
        }
        match s.strip_prefix("ddim:").unwrap_or(s).parse::<usize>() {
            Ok(n) if n >= 1 => Ok(SamplingSteps::Steps(n)),
            _ => Err(format!(
                "{s:?} is not a step count (valid: ddpm, or a whole number of DDIM steps, 1 or more)"
            )),
        }
    }
}

impl std::fmt::Display for SamplingSteps {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SamplingSteps::Steps(n) => write!(f, "{n}"),
            SamplingSteps::Ddpm => f.write_str("ddpm"),
        }
    }
}

/// Sampling settings for milestones, evaluation and `avdc-sample`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleConfig {
    /// Sampling steps (the original's `sampling_timesteps`); a resume may change it.
    #[serde(default)]
    pub steps: SamplingSteps,
    /// Classifier-free guidance weight (0 = off).
    #[serde(default)]
    pub guidance: f64,
    /// Validation clips rendered at each milestone.
    #[serde(default = "default_clips")]
    pub clips: usize,
    /// Enlargement of the strips and GIFs.
    #[serde(default = "default_scale")]
    pub scale: u32,
}

fn default_clips() -> usize {
    2
}
fn default_scale() -> u32 {
    4
}

impl Default for SampleConfig {
    fn default() -> Self {
        SampleConfig {
            steps: SamplingSteps::Ddpm,
            guidance: 0.0,
            clips: default_clips(),
            scale: default_scale(),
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
    /// Which of its weights.
    pub weights: WeightsChoice,
    /// sha256 of the source weights file.
    pub weights_sha256: String,
}

/// A config that cannot be used; names the key.
#[derive(Debug, thiserror::Error)]
pub enum RunConfigError {
    /// Loading / parsing failed.
    #[error(transparent)]
    Load(#[from] ConfigError),
    /// A value, or two settings together, cannot work.
    #[error("config key `{key}`: {reason}")]
    Inconsistent {
        /// The key at fault.
        key: &'static str,
        /// Why.
        reason: String,
    },
    /// The text encoder's files cannot say what the config needs from them.
    #[error("config key `{key}`: {reason}")]
    Text {
        /// The key naming the file.
        key: &'static str,
        /// Why (names the file).
        reason: String,
    },
    /// The command line's `--set` overrides made an otherwise good config unusable.
    #[error("--set {sets}: {source}")]
    Override {
        /// The overrides, as given.
        sets: String,
        /// What is wrong (names the key).
        source: Box<RunConfigError>,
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

/// The overrides as the user typed them, for messages.
fn join(sets: &[Override]) -> String {
    sets.iter()
        .map(Override::to_string)
        .collect::<Vec<_>>()
        .join(" ")
}

impl RunConfig {
    /// The config version this code writes (module docs).
    pub const VERSION: u32 = 2;

    /// Loads a preset file (`configs/*.toml`, a user's `--config`) with the command line's overrides and checks
    /// it. Without `version` it is a file for this code: today's defaults apply.
    pub fn load(path: &Path, sets: &[Override]) -> Result<RunConfig, RunConfigError> {
        let table = table::read_table(path)?;
        Self::from_table(table, sets, Self::VERSION, path)
    }

    /// Loads a saved config (a run folder's or a checkpoint's `config.toml`) with the command line's overrides
    /// and checks it. Without `version` it was written before versions existed (version 0); an old one is
    /// upgraded ([`upgrade`]) before the overrides apply, so they use today's keys.
    pub fn load_saved(path: &Path, sets: &[Override]) -> Result<RunConfig, RunConfigError> {
        let table = table::read_table(path)?;
        Self::from_table(table, sets, 0, path)
    }

    /// A preset or a run's saved config, for the tools that take either (`avdc-data eval-set`, `sample`,
    /// `embed-text`): a `config.toml` beside a `checkpoints/` folder is a run's, read with
    /// [`RunConfig::load_saved`] (so an old run's is upgraded), anything else with [`RunConfig::load`].
    pub fn load_any(path: &Path, sets: &[Override]) -> Result<RunConfig, RunConfigError> {
        let in_run = path.file_name().is_some_and(|n| n == "config.toml")
            && path
                .parent()
                .is_some_and(|d| d.join("checkpoints").is_dir());
        if in_run {
            Self::load_saved(path, sets)
        } else {
            Self::load(path, sets)
        }
    }

    /// [`RunConfig::load_saved`] of a saved config's text (a checkpoint's `config.toml` read from memory);
    /// `what` names it in errors.
    pub fn parse_saved(text: &str, what: &Path) -> Result<RunConfig, RunConfigError> {
        let table = table::parse_table(text, &what.display().to_string())?;
        Self::from_table(table, &[], 0, what)
    }

    fn from_table(
        mut table: toml::Table,
        sets: &[Override],
        missing: u32,
        what: &Path,
    ) -> Result<RunConfig, RunConfigError> {
        upgrade::to_current(&mut table, missing, what)?;
        let file: RunConfig = table::from_table(table, &what.display().to_string())?;
        let file_ok = file.validate();
        if sets.is_empty() {
            file_ok?;
            return Ok(file);
        }
        // Errors are blamed on what caused them: an inconsistency the file already had stays the file's.
        file.with_overrides(sets).map_err(|e| match e {
            RunConfigError::Override { source, .. }
                if file_ok.is_err() && matches!(*source, RunConfigError::Inconsistent { .. }) =>
            {
                *source
            }
            e => e,
        })
    }

    /// This config with the command line's `key=value` overrides applied (and checked). Code changes typed
    /// fields instead; this is for the `--set` of a tool whose base config is not a file (`avdc-finetune`).
    pub fn with_overrides(&self, sets: &[Override]) -> Result<RunConfig, RunConfigError> {
        if sets.is_empty() {
            return Ok(self.clone());
        }
        let blame = |e: RunConfigError| RunConfigError::Override {
            sets: join(sets),
            source: Box::new(e),
        };
        let mut table = table::to_table(self)?;
        table::apply_overrides(&mut table, sets).map_err(|e| blame(e.into()))?;
        let c: RunConfig =
            table::from_table(table, "the overridden config").map_err(|e| blame(e.into()))?;
        c.validate().map_err(blame)?;
        Ok(c)
    }

    /// The model's full config: `[model]` with the text encoder's token width.
    pub fn unet(&self, token_width: usize) -> UnetConfig {
        UnetConfig {
            task_token_channels: token_width,
            ..self.model.clone()
        }
    }

    /// The clip sampler: `data.sampler` drawing `model.sample_per_seq` frames.
    pub fn sampler(&self) -> Result<Sampler, RunConfigError> {
        self.data
            .sampler
            .with_frames(self.model.sample_per_seq)
            .map_err(|e| RunConfigError::Inconsistent {
                key: "data.sampler",
                reason: e.to_string(),
            })
    }

    /// The preprocessing: `data.preprocess`'s crops, then a resize to `model.image_size`.
    pub fn preprocess(&self) -> Preprocess {
        let [h, w] = self.model.image_size;
        let Crops {
            input_size,
            center_crop,
            random_crop,
        } = self.data.preprocess;
        Preprocess {
            input_size,
            center_crop,
            random_crop,
            resize: Some(Size::new(w as u32, h as u32)),
        }
    }

    /// Sampling steps of milestones, evaluation and `avdc-sample`.
    pub fn sample_steps(&self) -> usize {
        self.sample.steps.count(self.diffusion.timesteps)
    }

    /// Checks each section and that they agree with each other (no files are read).
    pub fn validate(&self) -> Result<(), RunConfigError> {
        let bad = |key, reason: String| Err(RunConfigError::Inconsistent { key, reason });
        if self.version != Self::VERSION {
            return bad(
                "version",
                format!(
                    "{} but this avdc reads configs of version {} (older saved ones are upgraded when read)",
                    self.version,
                    Self::VERSION
                ),
            );
        }
        // The token width is checked where the encoder is built; any positive one stands in for it here.
        if let Err(e) = self.unet(1).validate() {
            return bad("model", e.to_string());
        }
        self.sampler()?;
        for (key, size) in [
            (
                "data.preprocess.input_size",
                self.data.preprocess.input_size,
            ),
            (
                "data.preprocess.center_crop",
                self.data.preprocess.center_crop,
            ),
            (
                "data.preprocess.random_crop",
                self.data.preprocess.random_crop,
            ),
        ] {
            if size.is_some_and(|s| s.width == 0 || s.height == 0) {
                return bad(key, "width and height must be at least 1".into());
            }
        }
        if let TextConfig::RandomClip { width, heads, .. } = &self.text
            && (*width == 0 || *heads == 0 || !width.is_multiple_of(*heads))
        {
            return bad(
                "text.width",
                format!("{width} must be a positive multiple of text.heads = {heads}"),
            );
        }
        if self.train.batch_size == 0 || self.train.grad_accum == 0 {
            return bad(
                "train.batch_size",
                "batch_size and grad_accum must be at least 1".into(),
            );
        }
        if let SamplingSteps::Steps(steps) = self.sample.steps
            && !(1..=self.diffusion.timesteps).contains(&steps)
        {
            return bad(
                "sample.steps",
                format!(
                    "{steps} is not in 1..={} (diffusion.timesteps), or \"ddpm\"",
                    self.diffusion.timesteps
                ),
            );
        }
        if self.train.save_every == 0 {
            return bad("train.save_every", "must be at least 1".into());
        }
        Ok(())
    }

    /// Checks a resume: `self` is the saved config, `new` the saved config with the resume's overrides.
    pub fn check_resume(&self, new: &RunConfig, run: &Path) -> Result<(), RunConfigError> {
        for key in table::changed_keys(self, new) {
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

    /// sha256 of the resolved config, as this code serialises it: what a checkpoint records as `config_hash`
    /// beside the `config.toml` it holds. The resume rule is [`RunConfig::check_resume`], on the configs.
    pub fn hash(&self) -> String {
        table::hash(self)
    }

    /// The config as TOML.
    pub fn to_toml(&self) -> Result<String, RunConfigError> {
        Ok(table::to_toml(self)?)
    }
}
