//! Fine-tuning: a new run whose weights start from another run's checkpoint (the paper's Bridge → 20 human
//! videos recipe, `configs/human-finetune.toml`).
//!
//! What differs from `avdc-train --config`: the initial weights (EMA by default, or online) come from the source
//! checkpoint, the optimizer starts fresh, the model section must equal the source's (the weights would not fit
//! otherwise; the mismatching key is named), and the new run's config records the provenance — source folder,
//! step, which weights, and the sha256 of the weights file — so a result can always be traced back.
#![deny(missing_docs)]

use std::path::PathBuf;

use avdc_train::trainer::config::Provenance;
use avdc_train::trainer::load::{WeightsChoice, open_checkpoint};
use avdc_train::trainer::{ConfigSource, RunConfig, TrainError, TrainOptions, TrainOutcome, train};
use sha2::{Digest, Sha256};

/// How to fine-tune.
#[derive(Debug, Clone)]
pub struct FinetuneOptions {
    /// Source run folder (newest valid checkpoint) or checkpoint folder.
    pub from: PathBuf,
    /// Which source weights start the new run.
    pub weights: WeightsChoice,
    /// The fine-tuning dataset.
    pub data: PathBuf,
    /// Preset of the new run (default: the source run's own config).
    pub config: Option<PathBuf>,
    /// Training options of the new run (`run`, `sets`, `resume`, budget, device, ...). Its `config` and
    /// `init_weights` are filled in here.
    pub train: TrainOptions,
    /// `train.steps` of the new run.
    pub steps: Option<u64>,
    /// Learning rate of the new run.
    pub lr: Option<f64>,
}

/// Why fine-tuning could not start.
#[derive(Debug, thiserror::Error)]
pub enum FinetuneError {
    /// Training (or opening the source) failed.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The new config's model differs from the source's.
    #[error(
        "the fine-tuning config changes `{key}` of the source model ({source_dir}); the source weights would not fit"
    )]
    ModelMismatch {
        /// The first differing key.
        key: String,
        /// The source.
        source_dir: PathBuf,
    },
    /// The preset does not load.
    #[error(transparent)]
    Config(#[from] avdc_train::trainer::RunConfigError),
}

/// Starts (or resumes) the fine-tuning run.
pub fn finetune(opts: FinetuneOptions) -> Result<TrainOutcome, FinetuneError> {
    let src = open_checkpoint(&opts.from, opts.weights, &burn::tensor::Device::flex())?;
    let mut cfg: RunConfig = match &opts.config {
        Some(p) => RunConfig::load(p, &[])?,
        None => src.config.clone(),
    };
    // The `--set` overrides are applied here too (train() applies them again, idempotently), so that a
    // model change made with `--set model.X=...` is refused naming the key before the run folder is created,
    // instead of failing later on a tensor shape with a half-made run left behind.
    let cfg_checked = cfg.with_overrides(&opts.train.sets)?;
    if cfg_checked.model != src.config.model {
        let key = changed_key(&src.config.model, &cfg_checked.model);
        return Err(FinetuneError::ModelMismatch {
            key,
            source_dir: src.checkpoint.clone(),
        });
    }
    if cfg.model != src.config.model {
        let key = changed_key(&src.config.model, &cfg.model);
        return Err(FinetuneError::ModelMismatch {
            key,
            source_dir: src.checkpoint.clone(),
        });
    }
    cfg.data.path = opts.data.clone();
    if let Some(s) = opts.steps {
        cfg.train.steps = s;
    }
    if let Some(lr) = opts.lr {
        cfg.train.lr = lr;
    }
    cfg.provenance = Some(Provenance {
        source: src.checkpoint.clone(),
        step: src.state.step,
        weights: match opts.weights {
            WeightsChoice::Ema => "ema".into(),
            WeightsChoice::Online => "online".into(),
        },
        weights_sha256: hex::encode(Sha256::digest(&src.weights_bytes)),
    });
    let mut t = opts.train;
    // Also as overrides, so that they apply when the fine-tuning run already exists (its saved config is then
    // the base; a changed learning rate is refused there like any shape- or optimisation-defining key).
    t.sets.push(format!("data.path={}", opts.data.display()));
    if let Some(s) = opts.steps {
        t.sets.push(format!("train.steps={s}"));
    }
    if let Some(lr) = opts.lr {
        t.sets.push(format!("train.lr={lr:e}"));
    }
    t.config = Some(ConfigSource::Resolved(Box::new(cfg)));
    t.init_weights = Some(src.weights_bytes);
    t.resume = true;
    Ok(train(&t)?)
}

fn changed_key(a: &avdc_train::model::UnetConfig, b: &avdc_train::model::UnetConfig) -> String {
    let (va, vb) = (toml::Value::try_from(a).ok(), toml::Value::try_from(b).ok());
    if let (Some(toml::Value::Table(x)), Some(toml::Value::Table(y))) = (va, vb) {
        for (k, v) in &x {
            if y.get(k) != Some(v) {
                return format!("model.{k}");
            }
        }
        for k in y.keys() {
            if !x.contains_key(k) {
                return format!("model.{k}");
            }
        }
    }
    "model".into()
}
