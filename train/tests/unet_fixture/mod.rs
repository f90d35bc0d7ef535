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
        text_len: n(&meta["data"]["L"]),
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
