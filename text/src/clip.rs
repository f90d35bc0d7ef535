//! CLIP's text transformer, as HF `transformers.CLIPTextModel` (Radford et al. 2021, "Learning Transferable
//! Visual Models From Natural Language Supervision"), the frozen text encoder of AVDC (paper §3.1 and E.2;
//! `docs/reference.md#clip`; original `flowdiffusion/train_mw.py` builds it with
//! `CLIPTextModel.from_pretrained("openai/clip-vit-base-patch32")`, `goal_diffusion.py:850-853` calls it).
//!
//! Follows `transformers/models/clip/modeling_clip.py` (4.34, AVDC's pin): `CLIPTextEmbeddings` (token + absolute
//! position embeddings), `CLIPEncoderLayer` (pre-LN: `x + attn(ln1(x))`, `x + mlp(ln2(x))`), `CLIPAttention`
//! (eager softmax with the causal mask and the padding mask), `CLIPMLP` (fc1 → quick_gelu → fc2), and
//! `final_layer_norm`. The struct tree mirrors the checkpoint keys `text_model.*`, so a missing key names the
//! exact tensor.

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TextError};
use crate::ops::{
    Activation, LayerNorm, Linear, MASKED, attention, check_batch, ids_tensor, merge_heads,
    split_heads, without_nulls,
};
use crate::tokenizer::TokenBatch;
use crate::weights::{Init, ParamSource, matrix};

/// `CLIPTextConfig`, as in the `text_config` section of openai/clip-vit-base-patch32's `config.json` (or a flat
/// `CLIPTextModel` config). Missing fields take HF's defaults, which are those of ViT-B/32.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ClipTextConfig {
    /// Vocabulary size (49408).
    pub vocab_size: usize,
    /// Width D (512).
    pub hidden_size: usize,
    /// MLP width (2048).
    pub intermediate_size: usize,
    /// Number of transformer blocks (12).
    pub num_hidden_layers: usize,
    /// Attention heads (8).
    pub num_attention_heads: usize,
    /// Position table size = longest input (77).
    pub max_position_embeddings: usize,
    /// MLP activation (`quick_gelu`).
    pub hidden_act: String,
    /// LayerNorm epsilon (1e-5).
    pub layer_norm_eps: f64,
    /// Begin-of-text id.
    pub bos_token_id: u32,
    /// End-of-text id; `2` selects HF's legacy pooling rule (argmax of the ids), see [`ClipTextModel::eos_index`].
    pub eos_token_id: u32,
    /// Padding id (informational; the tokenizer decides what pads are).
    pub pad_token_id: u32,
}

impl Default for ClipTextConfig {
    fn default() -> Self {
        Self::vit_base_patch32()
    }
}

impl ClipTextConfig {
    /// openai/clip-vit-base-patch32's text tower (63M parameters). Its hub `config.json` has `eos_token_id: 2`
    /// (the legacy value), so pooling takes the argmax of the ids, i.e. the first `<|endoftext|>` = 49407.
    pub fn vit_base_patch32() -> Self {
        Self {
            vocab_size: 49408,
            hidden_size: 512,
            intermediate_size: 2048,
            num_hidden_layers: 12,
            num_attention_heads: 8,
            max_position_embeddings: 77,
            hidden_act: "quick_gelu".into(),
            layer_norm_eps: 1e-5,
            bos_token_id: 0,
            eos_token_id: 2,
            pad_token_id: 1,
        }
    }

    /// A small config of the same architecture over the real CLIP vocabulary (for the random-init encoder used
    /// when no weights are downloaded).
    pub fn small(hidden_size: usize, layers: usize, heads: usize) -> Self {
        Self {
            hidden_size,
            intermediate_size: 4 * hidden_size,
            num_hidden_layers: layers,
            num_attention_heads: heads,
            ..Self::vit_base_patch32()
        }
    }

    /// Reads a HF `config.json`: either a `CLIPModel` config (its `text_config` is used, vision ignored) or a
    /// `CLIPTextModel` config.
    pub fn from_json_file(path: &Path) -> Result<Self> {
        TextError::read_config(path, Self::from_json_str)
    }

    /// Parses config JSON text; the error is a message without the path.
    pub fn from_json_str(text: &str) -> std::result::Result<Self, String> {
        let value: serde_json::Value = serde_json::from_str(text).map_err(|e| e.to_string())?;
        let section = match value.get("text_config") {
            Some(tc) if tc.is_object() => tc.clone(),
            _ => value,
        };
        let cfg: Self =
            serde_json::from_value(without_nulls(section)).map_err(|e| e.to_string())?;
        cfg.validate()?;
        Ok(cfg)
    }

    fn validate(&self) -> std::result::Result<(), String> {
        if self.hidden_size == 0
            || self.num_attention_heads == 0
            || !self.hidden_size.is_multiple_of(self.num_attention_heads)
        {
            return Err(format!(
                "hidden_size {} is not a positive multiple of num_attention_heads {}",
                self.hidden_size, self.num_attention_heads
            ));
        }
        if self.num_hidden_layers == 0 || self.max_position_embeddings == 0 || self.vocab_size == 0
        {
            return Err(
                "num_hidden_layers, max_position_embeddings and vocab_size must be positive".into(),
            );
        }
        if Activation::from_hf(&self.hidden_act).is_none() {
            return Err(format!("hidden_act {:?} is not supported", self.hidden_act));
        }
        Ok(())
    }

    /// Number of parameters of the text tower.
    pub fn num_params(&self) -> usize {
        let (d, f) = (self.hidden_size, self.intermediate_size);
        let layer = 4 * (d * d + d) + 2 * 2 * d + (d * f + f) + (f * d + d);
        self.vocab_size * d
            + self.max_position_embeddings * d
            + self.num_hidden_layers * layer
            + 2 * d
    }
}

/// One `CLIPEncoderLayer`.
#[derive(Debug, Clone)]
struct ClipLayer {
    layer_norm1: LayerNorm,
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    out_proj: Linear,
    layer_norm2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
}

/// The frozen CLIP text transformer.
#[derive(Debug, Clone)]
pub struct ClipTextModel {
    config: ClipTextConfig,
    act: Activation,
    token_embedding: Tensor<2>,
    position_embedding: Tensor<2>,
    layers: Vec<ClipLayer>,
    final_layer_norm: LayerNorm,
    device: Device,
}

/// What [`ClipTextModel::forward`] returns.
#[derive(Debug, Clone)]
pub struct ClipTextOutput {
    /// `[B, L, D]` after the final LayerNorm, pad positions included (what AVDC feeds the Perceiver).
    pub last_hidden_state: Tensor<3>,
    /// `[B, D]`: `last_hidden_state` at each row's EOS position.
    pub pooler_output: Tensor<2>,
    /// The EOS position per row used for pooling.
    pub eos_index: Vec<usize>,
}

impl ClipTextModel {
    /// Builds the model from a parameter source (HF names `text_model.*`; HF's init rules for random sources).
    pub fn from_source(
        config: ClipTextConfig,
        src: &mut dyn ParamSource,
        device: &Device,
    ) -> Result<Self> {
        config.validate().map_err(|reason| TextError::Config {
            path: "<ClipTextConfig>".into(),
            reason,
        })?;
        let act = Activation::from_hf(&config.hidden_act).unwrap_or(Activation::QuickGelu);
        let (d, f, n) = (
            config.hidden_size,
            config.intermediate_size,
            config.num_hidden_layers,
        );
        // HF `CLIPPreTrainedModel._init_weights` (factor 1).
        let in_std = (d as f32).powf(-0.5) * ((2 * n) as f32).powf(-0.5);
        let out_std = (d as f32).powf(-0.5);
        let fc_std = ((2 * d) as f32).powf(-0.5);
        let p = "text_model";
        let token_embedding = matrix(
            src,
            &[&format!("{p}.embeddings.token_embedding.weight")],
            config.vocab_size,
            d,
            Init::Normal(0.02),
            device,
        )?;
        let position_embedding = matrix(
            src,
            &[&format!("{p}.embeddings.position_embedding.weight")],
            config.max_position_embeddings,
            d,
            Init::Normal(0.02),
            device,
        )?;
        let eps = config.layer_norm_eps;
        let mut layers = Vec::with_capacity(n);
        for i in 0..n {
            let l = format!("{p}.encoder.layers.{i}");
            layers.push(ClipLayer {
                layer_norm1: LayerNorm::load(src, &format!("{l}.layer_norm1"), d, eps, device)?,
                q_proj: Linear::load(
                    src,
                    &format!("{l}.self_attn.q_proj"),
                    d,
                    d,
                    true,
                    in_std,
                    device,
                )?,
                k_proj: Linear::load(
                    src,
                    &format!("{l}.self_attn.k_proj"),
                    d,
                    d,
                    true,
                    in_std,
                    device,
                )?,
                v_proj: Linear::load(
                    src,
                    &format!("{l}.self_attn.v_proj"),
                    d,
                    d,
                    true,
                    in_std,
                    device,
                )?,
                out_proj: Linear::load(
                    src,
                    &format!("{l}.self_attn.out_proj"),
                    d,
                    d,
                    true,
                    out_std,
                    device,
                )?,
                layer_norm2: LayerNorm::load(src, &format!("{l}.layer_norm2"), d, eps, device)?,
                fc1: Linear::load(src, &format!("{l}.mlp.fc1"), d, f, true, fc_std, device)?,
                fc2: Linear::load(src, &format!("{l}.mlp.fc2"), f, d, true, in_std, device)?,
            });
        }
        let final_layer_norm =
            LayerNorm::load(src, &format!("{p}.final_layer_norm"), d, eps, device)?;
        Ok(Self {
            config,
            act,
            token_embedding,
            position_embedding,
            layers,
            final_layer_norm,
            device: device.clone(),
        })
    }

    /// The config the model was built with.
    pub fn config(&self) -> &ClipTextConfig {
        &self.config
    }

    /// The device its weights live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// HF's pooling position (`CLIPTextTransformer.forward`, since transformers PR #24773, same in 4.34 and 5.x):
    /// with the legacy `eos_token_id == 2` it is `argmax(input_ids)` (the first maximum, i.e. the first 49407 in
    /// the CLIP vocabulary); otherwise the first position whose id equals `eos_token_id` (0 when there is none,
    /// as `argmax` of an all-false row gives).
    pub fn eos_index(&self, ids: &[u32]) -> usize {
        if self.config.eos_token_id == 2 {
            let mut best = 0;
            for (i, &t) in ids.iter().enumerate() {
                if t > ids[best] {
                    best = i;
                }
            }
            best
        } else {
            ids.iter()
                .position(|&t| t == self.config.eos_token_id)
                .unwrap_or(0)
        }
    }

    /// Encodes a padded batch.
    ///
    /// Shapes: ids and mask `[B, L]` with `L ≤ max_position_embeddings` → `last_hidden_state [B, L, D]`,
    /// `pooler_output [B, D]`. The mask is the tokenizer's (1 = real token): masked positions are hidden from every
    /// query as keys, but are computed as queries (they see the real tokens before them), exactly as HF does.
    pub fn forward(&self, batch: &TokenBatch) -> Result<ClipTextOutput> {
        let cfg = &self.config;
        let (b, l) = check_batch(
            &batch.input_ids,
            &batch.attention_mask,
            cfg.vocab_size,
            cfg.max_position_embeddings,
        )?;
        let d = cfg.hidden_size;
        let ids = ids_tensor(&batch.input_ids, &self.device);
        let tok = self
            .token_embedding
            .clone()
            .select(0, ids)
            .reshape([b, l, d]);
        let pos = self
            .position_embedding
            .clone()
            .narrow(0, 0, l)
            .unsqueeze_dim::<3>(0);
        let mut x = tok + pos;
        let bias = causal_padding_bias(&batch.attention_mask, &self.device);
        let heads = cfg.num_attention_heads;
        let scale = ((d / heads) as f64).powf(-0.5);
        for layer in &self.layers {
            let h = layer.layer_norm1.forward(x.clone());
            let q = split_heads(layer.q_proj.forward(h.clone()), heads);
            let k = split_heads(layer.k_proj.forward(h.clone()), heads);
            let v = split_heads(layer.v_proj.forward(h), heads);
            let a = merge_heads(attention(q, k, v, Some(scale), bias.clone()));
            x = x + layer.out_proj.forward(a);
            let h = layer.layer_norm2.forward(x.clone());
            x = x + layer.fc2.forward(self.act.forward(layer.fc1.forward(h)));
        }
        let last_hidden_state = self.final_layer_norm.forward(x);
        let eos_index: Vec<usize> = batch
            .input_ids
            .iter()
            .map(|row| self.eos_index(row))
            .collect();
        let rows: Vec<i64> = eos_index
            .iter()
            .enumerate()
            .map(|(r, &e)| (r * l + e) as i64)
            .collect();
        let rows = Tensor::from_data(TensorData::new(rows, [b]), &self.device);
        let pooler_output = last_hidden_state
            .clone()
            .reshape([b * l, d])
            .select(0, rows);
        Ok(ClipTextOutput {
            last_hidden_state,
            pooler_output,
            eos_index,
        })
    }
}

/// Additive attention bias `[B, 1, L, L]`: [`MASKED`] where the key is in the future (causal) or is padding.
/// Built once on the host so both masks are combined without adding `finfo.min` twice.
fn causal_padding_bias(mask: &[Vec<u32>], device: &Device) -> Tensor<4> {
    let b = mask.len();
    let l = mask[0].len();
    let mut v = vec![0.0f32; b * l * l];
    for (r, m) in mask.iter().enumerate() {
        for q in 0..l {
            for k in 0..l {
                if k > q || m[k] == 0 {
                    v[(r * l + q) * l + k] = MASKED;
                }
            }
        }
    }
    Tensor::from_data(TensorData::new(v, [b, 1, l, l]), device)
}

#[cfg(test)]
mod tests {
    use super::ClipTextConfig;

    #[test]
    fn clip_model_config_uses_its_text_section() {
        // Layout of a `CLIPModel` config.json: text and vision sections, nulls for unset fields.
        let json = r#"{
            "architectures": ["CLIPModel"], "model_type": "clip", "projection_dim": 512,
            "text_config": {"hidden_size": 512, "intermediate_size": 2048, "num_hidden_layers": 12,
                            "num_attention_heads": 8, "max_position_embeddings": 77, "vocab_size": 49408,
                            "hidden_act": "quick_gelu", "bos_token_id": 0, "eos_token_id": 2,
                            "pad_token_id": 1, "layer_norm_eps": 1e-05, "projection_dim": null},
            "text_config_dict": null,
            "vision_config": {"hidden_size": 768, "patch_size": 32}
        }"#;
        let cfg = ClipTextConfig::from_json_str(json).unwrap();
        assert_eq!(cfg, ClipTextConfig::vit_base_patch32());
        // HF: 63,165,952 parameters in CLIPTextModel for ViT-B/32 (token 49408·512 + position 77·512 + 12 blocks
        // of 3,152,384 + final LayerNorm 1,024).
        assert_eq!(
            cfg.num_params(),
            49408 * 512 + 77 * 512 + 12 * 3_152_384 + 1024
        );
        let bad = r#"{"hidden_size": 100, "num_attention_heads": 8}"#;
        assert!(
            ClipTextConfig::from_json_str(bad)
                .unwrap_err()
                .contains("multiple")
        );
    }
}
