//! The unet-tiny fixture's model for the train-step and DDIM golden tests: its `UNetModel` kwargs
//! (meta.json `unet_config`, `data`) as our config, and the model with `weights.safetensors`.
#![allow(dead_code)]

use avdc_train::model::{AvdcUnet, PerceiverConfig, UnetConfig};
use burn::tensor::Device;
use serde_json::Value;

use crate::diffusion_fixtures::fixture_path;

pub fn meta() -> Value {
    let path = fixture_path("unet-tiny/meta.json");
    serde_json::from_slice(&std::fs::read(&path).expect("read meta.json"))
        .expect("meta.json is JSON")
}

/// A JSON array of integers.
pub fn usizes(v: &Value) -> Vec<usize> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_u64().expect("integer") as usize)
        .collect()
}

/// `UNetModel(image_size, in_channels=6, model_channels, out_channels=3, num_res_blocks,
/// attention_resolutions, channel_mult, dims=3, task_tokens=True, task_token_channels,
/// num_head_channels)` + `PerceiverResampler(dim, depth, …)` from meta.json.
pub fn config(meta: &Value) -> UnetConfig {
    let c = &meta["unet_config"];
    let p = &c["perceiver"];
    assert_eq!(c["in_channels"], 6, "fixture uses cat_c conditioning");
    assert_eq!(c["out_channels"], 3);
    assert_eq!(c["dims"], 3);
    assert_eq!(c["use_scale_shift_norm"], false);
    assert_eq!(c["resblock_updown"], false);
    assert_eq!(c["use_new_attention_order"], false);
    assert_eq!(p["dim"], c["task_token_channels"]);
    let n = |v: &Value| v.as_u64().expect("integer") as usize;
    let size = usizes(&c["image_size"]);
    UnetConfig {
        image_size: [size[0], size[1]],
        sample_per_seq: n(&meta["data"]["F"]) + 1,
        model_channels: n(&c["model_channels"]),
        channel_mult: usizes(&c["channel_mult"]),
        num_res_blocks: n(&c["num_res_blocks"]),
        attention_resolutions: usizes(&c["attention_resolutions"]),
        num_head_channels: n(&c["num_head_channels"]),
        task_token_channels: n(&c["task_token_channels"]),
        conditioning: Default::default(),
        perceiver: PerceiverConfig {
            depth: n(&p["depth"]),
            dim_head: n(&p["dim_head"]),
            heads: n(&p["heads"]),
            num_latents: n(&p["num_latents"]),
            num_latents_mean_pooled: n(&p["num_latents_mean_pooled"]),
            max_seq_len: n(&p["max_seq_len"]),
            ff_mult: n(&p["ff_mult"]),
            ..PerceiverConfig::default()
        },
    }
}

/// The fixture model on `device` with `weights.safetensors` loaded by state-dict name.
pub fn model(device: &Device) -> AvdcUnet {
    let cfg = config(&meta());
    AvdcUnet::new(&cfg, device, 0)
        .expect("fixture config is valid")
        .load_safetensors(&fixture_path("unet-tiny/weights.safetensors"), "")
        .expect("weights.safetensors loads by name")
}

/// The `GoalGaussianDiffusion` the unet-tiny fixture ran under. Its README and meta.json do not record the
/// diffusion kwargs (T, schedule, objective); the generator is train_mw.py's, the same as `diffusion/`'s, so
/// they come from `diffusion/meta.json` `config`. meta.json `ddim.pairs` (the DDIM pairs of `ddim.S`) must then
/// be `ddim_time_pairs(T, S)`, which ties T to this fixture.
pub fn diffusion_config(meta: &Value) -> avdc_train::diffusion::DiffusionConfig {
    let cfg = crate::diffusion_fixtures::diffusion_config();
    let s = meta["ddim"]["S"].as_u64().expect("meta.json ddim.S") as usize;
    let pairs: Vec<(i64, i64)> = meta["ddim"]["pairs"]
        .as_array()
        .expect("meta.json ddim.pairs")
        .iter()
        .map(|p| {
            (
                p[0].as_i64().expect("pair time"),
                p[1].as_i64().expect("pair time_next"),
            )
        })
        .collect();
    assert_eq!(
        pairs,
        avdc_train::diffusion::ddim_time_pairs(cfg.timesteps, s),
        "meta.json ddim.pairs vs T = {} (diffusion/meta.json), S = {s}",
        cfg.timesteps
    );
    cfg
}

/// meta.json `adam` (`torch.optim.Adam(lr, betas, eps, weight_decay=0)`) as our optimizer config; the clip
/// norm 1.0 is the README's `clip_grad_norm_(params, 1.0)` (AVDC's Trainer), which meta.json does not record.
pub fn adam_config(meta: &Value) -> avdc_train::optim::AdamConfig {
    let a = &meta["adam"];
    let f = |v: &Value, what: &str| {
        v.as_f64()
            .unwrap_or_else(|| panic!("meta.json adam.{what}"))
    };
    assert_eq!(
        f(&a["weight_decay"], "weight_decay"),
        0.0,
        "meta.json adam.weight_decay"
    );
    assert_eq!(a["amsgrad"], false, "meta.json adam.amsgrad");
    avdc_train::optim::AdamConfig {
        lr: f(&a["lr"], "lr"),
        beta1: f(&a["betas"][0], "betas[0]"),
        beta2: f(&a["betas"][1], "betas[1]"),
        eps: f(&a["eps"], "eps"),
        max_grad_norm: Some(1.0),
    }
}
