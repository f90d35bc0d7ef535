//! Fine-tuning: a new run whose weights start from another run's checkpoint (the paper's Bridge → 20 human
//! videos recipe, `configs/human-finetune.toml`).
//!
//! What differs from `avdc-train --config`: the initial weights (EMA by default, or online) come from the source
//! checkpoint, the optimizer starts fresh, the model section must equal the source's (the weights would not fit
//! otherwise; the mismatching key is named), and the new run's config records the provenance — source folder,
//! step, which weights, and the sha256 of the weights file — so a result can always be traced back.
#![deny(missing_docs)]

use std::path::PathBuf;

use avdc_train::checkpoint::{WeightsChoice, open_checkpoint};
use avdc_train::trainer::config::{Override, Provenance};
use avdc_train::trainer::{
    RunConfig, RunConfigError, TrainError, TrainOptions, TrainOutcome, train,
};
use sha2::{Digest, Sha256};

/// How to fine-tune.
#[derive(Debug, Clone)]
pub struct FinetuneOptions {
    /// Source run folder (newest valid checkpoint) or checkpoint folder.
    pub from: PathBuf,
    /// Which source weights start the new run.
    pub weights: WeightsChoice,
    /// The config of the new run when it is new (a preset); its model section must equal the source's.
    /// `None`: the source's own config.
    pub config: Option<RunConfig>,
    /// The command line's overrides of that config (a resumed fine-tuning run gets them as `train.resume_sets`).
    pub sets: Vec<Override>,
    /// Learning rate of the new run (`train.optimizer.lr`; a resume refuses a change, like any optimisation
    /// setting).
    pub lr: Option<f64>,
    /// Training options of the new run: `run`, `data` (the fine-tuning dataset), `steps`, `resume_sets`,
    /// budget, device, ... Its `config`, `init_weights` and `resume` are filled in here.
    pub train: TrainOptions,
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
    /// The preset does not load, or a resume would change a setting.
    #[error(transparent)]
    Config(#[from] RunConfigError),
}

/// Starts (or resumes) the fine-tuning run.
pub fn finetune(opts: FinetuneOptions) -> Result<TrainOutcome, FinetuneError> {
    let src = open_checkpoint(&opts.from, opts.weights, &[], &burn::tensor::Device::flex())?;
    let mut cfg = opts
        .config
        .unwrap_or_else(|| src.config.clone())
        .with_overrides(&opts.sets)?;
    if cfg.model != src.config.model {
        return Err(FinetuneError::ModelMismatch {
            key: changed_key(&src.config.model, &cfg.model),
            source_dir: src.checkpoint.clone(),
        });
    }
    let mut t = opts.train;
    if let Some(lr) = opts.lr {
        cfg.train.optimizer.lr = lr;
        // On a resume the learning rate is an override of the saved config like any other, and the resume
        // rule refuses a change of it.
        let set = format!("train.optimizer.lr={lr:e}");
        t.resume_sets.push(set.parse().map_err(|message| {
            RunConfigError::Load(avdc_train::trainer::config::ConfigError::BadOverride {
                arg: set.clone(),
                message,
            })
        })?);
    }
    cfg.provenance = Some(Provenance {
        source: src.checkpoint.clone(),
        step: src.state.step,
        weights: opts.weights,
        weights_sha256: hex::encode(Sha256::digest(&src.weights_bytes)),
    });
    t.config = Some(cfg);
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
