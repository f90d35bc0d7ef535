//! `avdc-train import-avdc`: a run folder from an original AVDC checkpoint (`model-24.pt` Meta-World,
//! `model-30.pt` iTHOR, `model-42.pt` Bridge, or any `Trainer.save` output), read with our pickle VM
//! ([`avdc_pickle::torch`]) that executes nothing.
//!
//! Mapping (golden/avdc-checkpoint/README.md): EMA weights `ema['ema_model.model.unet.' + name]`, online weights
//! `model['model.unet.' + name]`, Adam moments `opt['state'][i]` where `i` is the index of `name` among the
//! `model.unet.*` keys in `model`'s order, the EMA counter `ema['step']` and `ema['initted']`, the trainer step
//! `step`. Loading is strict: a missing, extra or mis-shaped tensor fails by name. The imported run resumes with
//! a fresh RNG and data cursor (the original saves neither).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use avdc_checkpoints::{CheckpointStore, RunLock};
use avdc_datasets::loader::Cursor;
use avdc_pickle::torch::TorchCheckpoint;
use avdc_pickle::value::Value;
use burn::tensor::Device;

use crate::diffusion::DiffusionRng;
use crate::ema::EmaState;
use crate::model::{AvdcUnet, HostTensor};
use crate::optim::{Adam, AdamParamRecord};
use crate::trainer::TrainError;
use crate::trainer::config::RunConfig;
use crate::trainer::run::save_config;
use crate::trainer::state::{self, EMA_FILE, MODEL_FILE, OPTIMIZER_FILE, TrainState};

/// What an import produced.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportReport {
    /// The original's trainer step.
    pub step: u64,
    /// UNet tensors imported (per weight set).
    pub tensors: usize,
    /// The checkpoint folder written.
    pub checkpoint: PathBuf,
}

fn bad(file: &Path, reason: String) -> TrainError {
    TrainError::BadState {
        path: file.to_path_buf(),
        reason,
    }
}

fn torch_err(file: &Path) -> impl Fn(avdc_pickle::torch::TorchError) -> TrainError + '_ {
    move |e| bad(file, e.to_string())
}

/// `prefix + name` tensors of the state dict `key`, prefix stripped, in file order.
fn unet_tensors(
    ck: &TorchCheckpoint,
    file: &Path,
    key: &str,
    prefix: &str,
) -> Result<Vec<(String, HostTensor)>, TrainError> {
    let mut out = Vec::new();
    for (name, t) in ck.state_dict(key).map_err(torch_err(file))? {
        let Some(short) = name.strip_prefix(prefix) else {
            continue;
        };
        let data = ck
            .read_f32(&t, &format!("{key}.{name}"))
            .map_err(torch_err(file))?;
        out.push((
            short.to_string(),
            HostTensor {
                shape: t.shape.iter().map(|&d| d as usize).collect(),
                data,
            },
        ));
    }
    if out.is_empty() {
        return Err(bad(file, format!("no `{prefix}*` tensors in `{key}`")));
    }
    Ok(out)
}

fn scalar_tensor(
    ck: &TorchCheckpoint,
    file: &Path,
    v: &Value,
    what: &str,
) -> Result<f64, TrainError> {
    if let Some(x) = v.as_f64() {
        return Ok(x);
    }
    let t = v
        .as_tensor()
        .ok_or_else(|| bad(file, format!("{what} is neither a number nor a tensor")))?;
    let x = if t.storage.dtype.is_float() {
        ck.read_f32(t, what)
            .map_err(torch_err(file))?
            .first()
            .map(|&x| x as f64)
    } else {
        ck.read_i64(t, what)
            .map_err(torch_err(file))?
            .first()
            .map(|&x| x as f64)
    };
    x.ok_or_else(|| bad(file, format!("{what} is empty")))
}

/// Imports `file` as a new run in `out` with config `cfg` (the preset the checkpoint was trained with).
pub fn import_avdc(file: &Path, cfg: RunConfig, out: &Path) -> Result<ImportReport, TrainError> {
    let _lock = RunLock::acquire(out, "avdc-train import-avdc")?;
    if out.join("config.toml").exists() {
        return Err(TrainError::RunExists(out.to_path_buf()));
    }
    let ck = avdc_pickle::torch::load(file).map_err(torch_err(file))?;
    let step = ck
        .root
        .get("step")
        .and_then(Value::as_i64)
        .ok_or_else(|| bad(file, "no integer `step`".into()))? as u64;
    let device = Device::flex();
    let online = unet_tensors(&ck, file, "model", "model.unet.")?;
    let ema = unet_tensors(&ck, file, "ema", "ema_model.model.unet.")?;
    let n = online.len();
    let order: Vec<String> = online.iter().map(|(k, _)| k.clone()).collect();
    let shapes: HashMap<String, Vec<usize>> = online
        .iter()
        .map(|(k, t)| (k.clone(), t.shape.clone()))
        .collect();
    // The new run's text encoder defines the token width; a checkpoint trained with another is refused by
    // the strict shape check of the load.
    let unet = cfg.unet(cfg.text.token_width()?);
    let model = AvdcUnet::new(&unet, &device, cfg.train.seed)?
        .load_tensors(online.into_iter().collect(), "")
        .map_err(state::StateError::from)?;
    let ema_model = AvdcUnet::new(&unet, &device, cfg.train.seed)?
        .load_tensors(ema.into_iter().collect(), "")
        .map_err(state::StateError::from)?;

    // EMA counter.
    let ema_dict = ck
        .root
        .get("ema")
        .ok_or_else(|| bad(file, "no `ema`".into()))?;
    let ema_step = match ema_dict.get("step") {
        Some(v) => scalar_tensor(&ck, file, v, "ema.step")? as u64,
        None => 0,
    };
    let initted = match ema_dict.get("initted") {
        Some(v) => scalar_tensor(&ck, file, v, "ema.initted")? > 0.5,
        None => false,
    };

    // Adam moments by parameter index.
    let mut records = BTreeMap::new();
    if let Some(st) = ck
        .root
        .get("opt")
        .and_then(|o| o.get("state"))
        .and_then(Value::as_dict)
    {
        for (k, v) in st {
            let i = k
                .as_i64()
                .ok_or_else(|| bad(file, "opt.state key is not an integer".into()))?
                as usize;
            let name = order.get(i).ok_or_else(|| {
                bad(
                    file,
                    format!("opt.state[{i}] but the model has only {n} parameters"),
                )
            })?;
            let moment = |field: &str| -> Result<HostTensor, TrainError> {
                let what = format!("opt.state[{i}].{field}");
                let t = v
                    .get(field)
                    .and_then(Value::as_tensor)
                    .ok_or_else(|| bad(file, format!("{what} is missing")))?;
                Ok(HostTensor {
                    shape: t.shape.iter().map(|&d| d as usize).collect(),
                    data: ck.read_f32(t, &what).map_err(torch_err(file))?,
                })
            };
            let exp_avg = moment("exp_avg")?;
            if Some(&exp_avg.shape) != shapes.get(name) {
                return Err(bad(
                    file,
                    format!(
                        "opt.state[{i}].exp_avg has shape {:?}, parameter `{name}` has {:?}",
                        exp_avg.shape,
                        shapes.get(name)
                    ),
                ));
            }
            let step_v = v
                .get("step")
                .ok_or_else(|| bad(file, format!("opt.state[{i}].step is missing")))?;
            // Adam's state is keyed by the parameter paths of `AvdcUnet`, whose UNet sits in the field `unet`
            // (the trainer's optimizer.safetensors says `exp_avg/unet.input_blocks...`).
            records.insert(
                format!("unet.{name}"),
                AdamParamRecord {
                    step: scalar_tensor(&ck, file, step_v, &format!("opt.state[{i}].step"))? as u64,
                    exp_avg,
                    exp_avg_sq: moment("exp_avg_sq")?,
                },
            );
        }
    }
    let mut adam = Adam::new(cfg.train.optimizer.clone());
    adam.import_state(&model, records, &device)?;

    save_config(out, &cfg)?;
    let st = TrainState {
        step,
        cursor: Cursor::default(),
        rng: DiffusionRng::new(cfg.train.seed).state(),
        ema: EmaState {
            step: ema_step,
            initted,
        },
        config_hash: cfg.hash(),
        text_encoder: format!("imported from {}", file.display()),
        text_encoder_id: String::new(),
        dataset: String::new(),
        versions: state::versions(),
    };
    let files = [
        (MODEL_FILE, state::model_bytes(&model)?),
        (EMA_FILE, state::model_bytes(&ema_model)?),
        (OPTIMIZER_FILE, state::optimizer_bytes(&adam)?),
        ("config.toml", cfg.to_toml()?.into_bytes()),
    ];
    let refs: Vec<(&str, &[u8])> = files.iter().map(|(n, b)| (*n, b.as_slice())).collect();
    let store = CheckpointStore::open(out)?;
    let info = store.save(
        step,
        &refs,
        &serde_json::to_value(&st).map_err(|e| bad(out, e.to_string()))?,
    )?;
    Ok(ImportReport {
        step,
        tensors: n,
        checkpoint: info.path,
    })
}
