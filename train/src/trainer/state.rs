//! What a checkpoint holds and how burn objects become files: `model.safetensors` (online weights, original
//! state-dict names), `ema.safetensors` (EMA weights, same names), `optimizer.safetensors` (Adam moments as
//! `exp_avg/<name>`, `exp_avg_sq/<name>` and the per-parameter step as `step/<name>`), and the JSON
//! [`TrainState`] (step, RNG, loader cursor, EMA counter, config hash, versions).

use std::collections::{BTreeMap, HashMap};

use avdc_checkpoints::tensors::{FileTensor, TensorData, TensorFile};
use avdc_datasets::loader::Cursor;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::diffusion::RngState;
use crate::ema::EmaState;
use crate::model::{AvdcUnet, HostTensor};
use crate::optim::{Adam, AdamParamRecord};

/// Checkpoint file names.
pub const MODEL_FILE: &str = "model.safetensors";
/// EMA weights file.
pub const EMA_FILE: &str = "ema.safetensors";
/// Optimizer file.
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";

/// The trainer's state saved in `state.json` beside the tensor files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainState {
    /// Optimizer steps done.
    pub step: u64,
    /// The loader's resume point.
    pub cursor: Cursor,
    /// The diffusion RNG (t, noise, CFG drop) after this step.
    pub rng: RngState,
    /// The EMA counter.
    pub ema: EmaState,
    /// sha256 of the resolved config.
    pub config_hash: String,
    /// Identity of the text encoder (says "random" when it is not a pretrained encoder).
    pub text_encoder: String,
    /// The text encoder's full id (sha256 over weights or recipe, tokenizer, padding rule, config); a resume
    /// with another is refused. Empty in imported checkpoints and those of older versions (not checked).
    #[serde(default)]
    pub text_encoder_id: String,
    /// [`avdc_datasets::Dataset::videos_digest`] of the training data; a resume whose `data.path` holds other
    /// videos is refused. Empty in imported checkpoints and those of older versions (not checked).
    #[serde(default)]
    pub dataset: String,
    /// avdc and burn versions.
    pub versions: BTreeMap<String, String>,
}

/// Errors converting between burn objects and checkpoint files.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    /// Model weights.
    #[error(transparent)]
    Weights(#[from] crate::model::WeightsError),
    /// Optimizer state.
    #[error(transparent)]
    Optim(#[from] crate::optim::OptimError),
    /// A tensor file.
    #[error(transparent)]
    Tensor(#[from] avdc_checkpoints::TensorError),
    /// A tensor of the wrong kind in a checkpoint file.
    #[error("{file}: tensor `{name}` {reason}")]
    Content {
        /// The file.
        file: String,
        /// The tensor.
        name: String,
        /// What is wrong.
        reason: String,
    },
}

/// Versions recorded in every checkpoint.
pub fn versions() -> BTreeMap<String, String> {
    BTreeMap::from([
        ("avdc".to_string(), env!("CARGO_PKG_VERSION").to_string()),
        ("burn".to_string(), "0.22.1".to_string()),
    ])
}

/// A model's weights as safetensors bytes (deterministic).
pub fn model_bytes(model: &AvdcUnet) -> Result<Vec<u8>, StateError> {
    let mut f = TensorFile::default();
    for (name, t) in model.export_tensors()? {
        f.insert_f32(&name, t.shape, t.data)?;
    }
    Ok(f.to_bytes())
}

/// Named f32 tensors of a safetensors file, for [`AvdcUnet::load_tensors`].
pub fn model_tensors(bytes: &[u8], what: &str) -> Result<HashMap<String, HostTensor>, StateError> {
    let f = TensorFile::from_bytes(bytes, what)?;
    f.tensors
        .into_iter()
        .map(|(name, t)| match t.data {
            TensorData::F32(data) => Ok((
                name,
                HostTensor {
                    shape: t.shape,
                    data,
                },
            )),
            TensorData::I64(_) => Err(StateError::Content {
                file: what.to_string(),
                name,
                reason: "is an integer tensor, expected f32 weights".into(),
            }),
        })
        .collect()
}

/// The text-token width a weights file was trained with: the input width of `task_attnpool.1` (the Linear
/// from the pooled text tokens to the time embedding). The checkpoint is the authority for the shapes, so a
/// model opened for evaluation or sampling needs no text-encoder files to be built.
pub fn token_width_of(bytes: &[u8], what: &str) -> Result<usize, StateError> {
    const NAME: &str = "task_attnpool.1.weight";
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes).map_err(|e| {
        avdc_checkpoints::TensorError::Format {
            path: what.to_string(),
            reason: e.to_string(),
        }
    })?;
    let shape = meta
        .tensors()
        .into_iter()
        .find(|(name, _)| name == NAME || name.ends_with(&format!(".{NAME}")))
        .map(|(_, info)| info.shape.clone());
    match shape.as_deref() {
        Some([_, width]) => Ok(*width),
        _ => Err(StateError::Content {
            file: what.to_string(),
            name: NAME.into(),
            reason: "is missing or not a matrix".into(),
        }),
    }
}

/// Loads weights saved by [`model_bytes`] into `model` (strict: every name and shape must match).
pub fn load_model(model: AvdcUnet, bytes: &[u8], what: &str) -> Result<AvdcUnet, StateError> {
    Ok(model.load_tensors(model_tensors(bytes, what)?, "")?)
}

/// Adam's state as safetensors bytes.
pub fn optimizer_bytes(adam: &Adam) -> Result<Vec<u8>, StateError> {
    let mut f = TensorFile::default();
    for (name, r) in adam.export_state()? {
        f.insert_f32(&format!("exp_avg/{name}"), r.exp_avg.shape, r.exp_avg.data)?;
        f.insert_f32(
            &format!("exp_avg_sq/{name}"),
            r.exp_avg_sq.shape,
            r.exp_avg_sq.data,
        )?;
        f.insert(
            &format!("step/{name}"),
            FileTensor {
                shape: vec![1],
                data: TensorData::I64(vec![r.step as i64]),
            },
        )?;
    }
    Ok(f.to_bytes())
}

/// Restores Adam's state saved by [`optimizer_bytes`], checked against `model`.
pub fn load_optimizer(
    adam: &mut Adam,
    model: &AvdcUnet,
    bytes: &[u8],
    what: &str,
    device: &Device,
) -> Result<(), StateError> {
    let f = TensorFile::from_bytes(bytes, what)?;
    let content = |name: &str, reason: &str| StateError::Content {
        file: what.to_string(),
        name: name.to_string(),
        reason: reason.to_string(),
    };
    let mut records = BTreeMap::new();
    for (key, t) in &f.tensors {
        let Some(name) = key.strip_prefix("step/") else {
            continue;
        };
        let step = match &t.data {
            TensorData::I64(v) if v.len() == 1 => v[0] as u64,
            _ => return Err(content(key, "must be one i64")),
        };
        let moment = |prefix: &str| -> Result<HostTensor, StateError> {
            let k = format!("{prefix}/{name}");
            let t = f.tensors.get(&k).ok_or_else(|| content(&k, "is missing"))?;
            let data = t
                .as_f32()
                .ok_or_else(|| content(&k, "must be f32"))?
                .to_vec();
            Ok(HostTensor {
                shape: t.shape.clone(),
                data,
            })
        };
        records.insert(
            name.to_string(),
            AdamParamRecord {
                step,
                exp_avg: moment("exp_avg")?,
                exp_avg_sq: moment("exp_avg_sq")?,
            },
        );
    }
    adam.import_state(model, records, device)?;
    Ok(())
}
