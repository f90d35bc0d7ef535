//! Opening a trained model for evaluation and sampling: from a run folder (its newest valid checkpoint) or a
//! checkpoint folder; EMA weights (what the original samples with) or the online weights.

use std::path::{Path, PathBuf};

use avdc_checkpoints::CheckpointStore;
use burn::tensor::Device;

use crate::model::AvdcUnet;
use crate::trainer::TrainError;
use crate::trainer::config::RunConfig;
use crate::trainer::state::{self, EMA_FILE, MODEL_FILE, TrainState};

/// Which weights of a checkpoint to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum WeightsChoice {
    /// The EMA weights (`ema.ema_model`, the original's inference weights; default).
    Ema,
    /// The online weights.
    Online,
}

impl WeightsChoice {
    /// `EMA` or `online`, for reports.
    pub fn label(self) -> &'static str {
        match self {
            WeightsChoice::Ema => "EMA",
            WeightsChoice::Online => "online",
        }
    }

    /// The checkpoint file holding these weights.
    pub fn file(self) -> &'static str {
        match self {
            WeightsChoice::Ema => EMA_FILE,
            WeightsChoice::Online => MODEL_FILE,
        }
    }
}

/// Which trained model to sample, and how: what an evaluation and `avdc-sample` share.
#[derive(Debug, Clone)]
pub struct ModelSampling {
    /// A run folder (its newest valid checkpoint) or a checkpoint folder.
    pub checkpoint: PathBuf,
    /// EMA or online weights.
    pub weights: WeightsChoice,
    /// The command line's overrides of the run's saved config (what a resume may change: paths, `sample.*`).
    pub sets: Vec<crate::trainer::config::Override>,
    /// Sampling steps (default: the run's `sample.steps`; `ddpm` is the run's own `diffusion.timesteps`).
    pub steps: Option<crate::trainer::config::SamplingSteps>,
    /// Guidance weight (default: the run's `sample.guidance`).
    pub guidance: Option<f64>,
    /// The device.
    pub device: Device,
}

impl ModelSampling {
    /// The EMA weights of `checkpoint` with the run's own sampling settings, on `device`.
    pub fn new(checkpoint: PathBuf, device: Device) -> ModelSampling {
        ModelSampling {
            checkpoint,
            weights: WeightsChoice::Ema,
            sets: Vec::new(),
            steps: None,
            guidance: None,
            device,
        }
    }

    /// Opens the model ([`open_checkpoint`]).
    pub fn open(&self) -> Result<LoadedModel, TrainError> {
        open_checkpoint(&self.checkpoint, self.weights, &self.sets, &self.device)
    }
}

/// A model loaded from a checkpoint, with the config it was trained with.
#[derive(Debug)]
pub struct LoadedModel {
    /// The network (no autodiff).
    pub model: AvdcUnet,
    /// The checkpoint's config.
    pub config: RunConfig,
    /// The checkpoint's trainer state.
    pub state: TrainState,
    /// The checkpoint folder.
    pub checkpoint: PathBuf,
    /// The weight file's bytes (for provenance hashes).
    pub weights_bytes: Vec<u8>,
    /// Newer checkpoints of the run that were damaged and skipped, with the reason (to tell the user).
    pub skipped: Vec<(PathBuf, String)>,
}

/// Opens `path`: a run folder (newest valid checkpoint) or a checkpoint folder (has `state.json`). `sets` are
/// the command line's overrides of the checkpoint's config, limited to what a resume may change (where the
/// data and the text encoder's files are now, `sample.*`), so a run folder that moved can still be evaluated.
pub fn open_checkpoint(
    path: &Path,
    weights: WeightsChoice,
    sets: &[crate::trainer::config::Override],
    device: &Device,
) -> Result<LoadedModel, TrainError> {
    let ck = if path.join("state.json").is_file() {
        avdc_checkpoints::store::verify_folder(path)?
    } else {
        if !path.join("checkpoints").is_dir() {
            return Err(TrainError::BadState {
                path: path.to_path_buf(),
                reason:
                    "not a run folder (no checkpoints/) nor a checkpoint folder (no state.json)"
                        .into(),
            });
        }
        let store = CheckpointStore::open(path)?;
        store.load_latest()?.ok_or_else(|| TrainError::BadState {
            path: path.to_path_buf(),
            reason: "this run has no checkpoint yet".into(),
        })?
    };
    let bad = |reason: String| TrainError::BadState {
        path: ck.info.path.clone(),
        reason,
    };
    let cfg_text = ck
        .files
        .get("config.toml")
        .ok_or_else(|| bad("config.toml is missing".into()))?;
    // A saved config: one written before config versions is upgraded to what its code did.
    let text = std::str::from_utf8(cfg_text).map_err(|e| bad(format!("config.toml: {e}")))?;
    let saved = RunConfig::parse_saved(text, &ck.info.path.join("config.toml"))
        .map_err(|e| bad(e.to_string()))?;
    let config = saved.with_overrides(sets)?;
    saved.check_resume(&config, path)?;
    let state: TrainState =
        serde_json::from_value(ck.state.clone()).map_err(|e| bad(format!("state: {e}")))?;
    let bytes = ck
        .files
        .get(weights.file())
        .ok_or_else(|| bad(format!("{} is missing", weights.file())))?
        .clone();
    let what = ck.info.path.join(weights.file()).display().to_string();
    let unet = config.unet(state::token_width_of(&bytes, &what)?);
    let model = AvdcUnet::new(&unet, device, config.train.seed)?;
    let model = state::load_model(model, &bytes, &what)?;
    Ok(LoadedModel {
        model,
        config,
        state,
        checkpoint: ck.info.path.clone(),
        weights_bytes: bytes,
        skipped: ck.skipped.clone(),
    })
}
