//! T5's encoder, as HF `transformers.T5EncoderModel` (Raffel et al. 2020, "Exploring the Limits of Transfer
//! Learning with a Unified Text-to-Text Transformer"): the text encoder of AVDC's T5 ablation (paper E.2;
//! `docs/reference.md#t5`: the original repository has no T5 code, `imagen.py:21` is commented out).
//!
//! Follows `transformers/models/t5/modeling_t5.py` (4.34): `shared` embedding without scaling, `T5Block` =
//! `T5LayerSelfAttention` (`x + attn(rmsnorm(x))`) and `T5LayerFF` (`x + ff(rmsnorm(x))`), attention without the
//! 1/√d scaling and without biases, a bidirectional relative-position bias computed by block 0 and reused by every
//! block, the padding mask added as `finfo.min`, then `final_layer_norm`. The feed-forward is `DenseReluDense`
//! (t5-base) or `DenseGatedActDense` (v1.1, `feed_forward_proj = "gated-gelu"`, `gelu_new`).

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TextError};
use crate::ops::{
    Activation, Linear, RmsNorm, attention, check_batch, ids_tensor, key_padding_bias, merge_heads,
    split_heads, without_nulls,
};
use crate::tokenizer::TokenBatch;
use crate::weights::{Init, ParamSource, matrix};

/// `T5Config` fields the encoder uses, as in a HF `config.json`. Missing fields take HF's defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct T5Config {
    /// Vocabulary size (32128 for t5-base).
    pub vocab_size: usize,
    /// Width (768).
    pub d_model: usize,
    /// Per-head width (64); heads·d_kv may differ from d_model.
    pub d_kv: usize,
    /// Feed-forward width (3072).
    pub d_ff: usize,
    /// Encoder blocks (12).
    pub num_layers: usize,
    /// Attention heads (12).
    pub num_heads: usize,
    /// Relative-position buckets (32).
    pub relative_attention_num_buckets: usize,
    /// Distance beyond which buckets saturate (128).
    pub relative_attention_max_distance: usize,
    /// RMS norm epsilon (1e-6).
    pub layer_norm_epsilon: f64,
    /// `relu` (t5-base) or `gated-gelu` (v1.1), or `[gated-]ACT` in general.
    pub feed_forward_proj: String,
    /// Padding id (0).
    pub pad_token_id: u32,
    /// End-of-sequence id (1).
    pub eos_token_id: u32,
}

impl Default for T5Config {
    fn default() -> Self {
        Self::t5_base()
    }
}

impl T5Config {
    /// HF `t5-base` (the encoder has 110M parameters with the shared embedding).
    pub fn t5_base() -> Self {
        Self {
            vocab_size: 32128,
            d_model: 768,
            d_kv: 64,
            d_ff: 3072,
            num_layers: 12,
            num_heads: 12,
            relative_attention_num_buckets: 32,
            relative_attention_max_distance: 128,
            layer_norm_epsilon: 1e-6,
            feed_forward_proj: "relu".into(),
            pad_token_id: 0,
            eos_token_id: 1,
        }
    }

    /// HF `google/t5-v1_1-base`: gated-GELU feed-forward of width 2048.
    pub fn t5_v1_1_base() -> Self {
        Self {
            d_ff: 2048,
            feed_forward_proj: "gated-gelu".into(),
            ..Self::t5_base()
        }
    }

    /// Reads a HF `config.json`.
    pub fn from_json_file(path: &Path) -> Result<Self> {
        TextError::read_config(path, Self::from_json_str)
    }

    /// Parses config JSON text; the error is a message without the path.
    pub fn from_json_str(text: &str) -> std::result::Result<Self, String> {
        let value: serde_json::Value = serde_json::from_str(text).map_err(|e| e.to_string())?;
        let cfg: Self = serde_json::from_value(without_nulls(value)).map_err(|e| e.to_string())?;
        cfg.feed_forward()?;
        if cfg.d_model == 0 || cfg.d_kv == 0 || cfg.num_heads == 0 || cfg.num_layers == 0 {
            return Err("d_model, d_kv, num_heads and num_layers must be positive".into());
        }
        if cfg.relative_attention_num_buckets < 4 {
            return Err("relative_attention_num_buckets must be at least 4".into());
        }
        Ok(cfg)
    }

    /// HF's parsing of `feed_forward_proj`: `(activation, gated)`; `gated-gelu` maps to `gelu_new` as HF does.
    pub fn feed_forward(&self) -> std::result::Result<(Activation, bool), String> {
        let s = self.feed_forward_proj.as_str();
        let (name, gated) = match s.strip_prefix("gated-") {
            Some(rest) => (rest, true),
            None => (s, false),
        };
        let name = if name == "gelu" && gated {
            "gelu_new"
        } else {
            name
        };
        Activation::from_hf(name)
            .map(|a| (a, gated))
            .ok_or_else(|| format!("feed_forward_proj {s:?} is not supported"))
    }
}

/// HF `T5Attention._relative_position_bucket` for the encoder (bidirectional): the bucket of `rel = key − query`.
///
/// Half of the buckets are for positive offsets; in each half the first `max_exact = buckets/4` distances are
/// exact and the rest are spaced logarithmically up to `max_distance`. The log branch is computed in f32 like
/// PyTorch's float32 ops, then truncated.
pub fn relative_position_bucket(rel: i64, num_buckets: usize, max_distance: usize) -> usize {
    let half = (num_buckets / 2) as i64;
    let mut bucket = if rel > 0 { half } else { 0 };
    let n = rel.abs();
    let max_exact = half / 2;
    if n < max_exact {
        bucket += n;
    } else {
        let scale = (max_distance as f64 / max_exact as f64).ln() as f32;
        let large = ((n as f32 / max_exact as f32).ln() / scale * (half - max_exact) as f32) as i64;
        bucket += (max_exact + large).min(half - 1);
    }
    bucket as usize
}

/// The feed-forward of one block: `wo(act(wi(x)))` (`DenseReluDense`), or with `wi_1` present
/// `wo(act(wi_0(x)) · wi_1(x))` (`DenseGatedActDense`, whose `wi_0` is stored in `wi`).
#[derive(Debug, Clone)]
struct FeedForward {
    wi: Linear,
    wi_1: Option<Linear>,
    wo: Linear,
}

/// One `T5Block` of the encoder.
#[derive(Debug, Clone)]
struct T5Block {
    attn_norm: RmsNorm,
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    ff_norm: RmsNorm,
    ff: FeedForward,
}

/// The frozen T5 encoder.
#[derive(Debug, Clone)]
pub struct T5EncoderModel {
    config: T5Config,
    act: Activation,
    shared: Tensor<2>,
    /// `[buckets, heads]`, from block 0.
    relative_attention_bias: Tensor<2>,
    blocks: Vec<T5Block>,
    final_layer_norm: RmsNorm,
    device: Device,
}

impl T5EncoderModel {
    /// Builds the encoder from a parameter source (HF names `shared.weight` — or its tied alias
    /// `encoder.embed_tokens.weight` — and `encoder.*`; decoder keys are ignored).
    pub fn from_source(
        config: T5Config,
        src: &mut dyn ParamSource,
        device: &Device,
    ) -> Result<Self> {
        let (act, gated) = config.feed_forward().map_err(|reason| TextError::Config {
            path: "<T5Config>".into(),
            reason,
        })?;
        let (d, dkv, h, f) = (config.d_model, config.d_kv, config.num_heads, config.d_ff);
        let inner = h * dkv;
        let eps = config.layer_norm_epsilon;
        // HF `T5PreTrainedModel._init_weights` (factor 1).
        let s = |n: usize| (n as f32).powf(-0.5);
        let shared = matrix(
            src,
            &["shared.weight", "encoder.embed_tokens.weight"],
            config.vocab_size,
            d,
            Init::Normal(1.0),
            device,
        )?;
        let relative_attention_bias = matrix(
            src,
            &["encoder.block.0.layer.0.SelfAttention.relative_attention_bias.weight"],
            config.relative_attention_num_buckets,
            h,
            Init::Normal(s(d)),
            device,
        )?;
        // T5 linears have no bias.
        let lin = |src: &mut dyn ParamSource, name: String, i: usize, o: usize, std: f32| {
            Linear::load(src, &name, i, o, false, std, device)
        };
        let mut blocks = Vec::with_capacity(config.num_layers);
        for i in 0..config.num_layers {
            let a = format!("encoder.block.{i}.layer.0");
            let m = format!("encoder.block.{i}.layer.1.DenseReluDense");
            let attn_norm = RmsNorm::load(src, &format!("{a}.layer_norm"), d, eps, device)?;
            let q = lin(src, format!("{a}.SelfAttention.q"), d, inner, s(d * dkv))?;
            let k = lin(src, format!("{a}.SelfAttention.k"), d, inner, s(d))?;
            let v = lin(src, format!("{a}.SelfAttention.v"), d, inner, s(d))?;
            let o = lin(src, format!("{a}.SelfAttention.o"), inner, d, s(inner))?;
            let ff_norm = RmsNorm::load(
                src,
                &format!("encoder.block.{i}.layer.1.layer_norm"),
                d,
                eps,
                device,
            )?;
            let ff = if gated {
                FeedForward {
                    wi: lin(src, format!("{m}.wi_0"), d, f, s(d))?,
                    wi_1: Some(lin(src, format!("{m}.wi_1"), d, f, s(d))?),
                    wo: lin(src, format!("{m}.wo"), f, d, s(f))?,
                }
            } else {
                FeedForward {
                    wi: lin(src, format!("{m}.wi"), d, f, s(d))?,
                    wi_1: None,
                    wo: lin(src, format!("{m}.wo"), f, d, s(f))?,
                }
            };
            blocks.push(T5Block {
                attn_norm,
                q,
                k,
                v,
                o,
                ff_norm,
                ff,
            });
        }
        let final_layer_norm = RmsNorm::load(src, "encoder.final_layer_norm", d, eps, device)?;
        Ok(Self {
            config,
            act,
            shared,
            relative_attention_bias,
            blocks,
            final_layer_norm,
            device: device.clone(),
        })
    }

    /// The config the model was built with.
    pub fn config(&self) -> &T5Config {
        &self.config
    }

    /// The device its weights live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// HF `compute_bias(L, L)`: `[1, H, L, L]`, entry `[h, q, k]` = `relative_attention_bias[bucket(k − q), h]`.
    pub fn position_bias(&self, l: usize) -> Tensor<4> {
        let cfg = &self.config;
        let mut idx = Vec::with_capacity(l * l);
        for q in 0..l {
            for k in 0..l {
                let b = relative_position_bucket(
                    k as i64 - q as i64,
                    cfg.relative_attention_num_buckets,
                    cfg.relative_attention_max_distance,
                );
                idx.push(b as i64);
            }
        }
        let idx = Tensor::from_data(TensorData::new(idx, [l * l]), &self.device);
        let h = cfg.num_heads;
        self.relative_attention_bias
            .clone()
            .select(0, idx)
            .reshape([l, l, h])
            .swap_dims(0, 2)
            .swap_dims(1, 2)
            .unsqueeze_dim::<4>(0)
    }

    /// Encodes a padded batch.
    ///
    /// Shapes: ids and mask `[B, L]` → `last_hidden_state [B, L, d_model]`. Padding positions are masked as keys
    /// (HF adds `finfo.min` to the position bias) and computed as queries.
    pub fn forward(&self, batch: &TokenBatch) -> Result<Tensor<3>> {
        let cfg = &self.config;
        let (b, l) = check_batch(
            &batch.input_ids,
            &batch.attention_mask,
            cfg.vocab_size,
            usize::MAX,
        )?;
        let ids = ids_tensor(&batch.input_ids, &self.device);
        let mut x = self
            .shared
            .clone()
            .select(0, ids)
            .reshape([b, l, cfg.d_model]);
        // Position bias + padding mask, computed once (block 0) and shared by all blocks: [B, H, L, L].
        let bias = self.position_bias(l) + key_padding_bias(&batch.attention_mask, &self.device);
        let h = cfg.num_heads;
        for blk in &self.blocks {
            let n = blk.attn_norm.forward(x.clone());
            let q = split_heads(blk.q.forward(n.clone()), h);
            let k = split_heads(blk.k.forward(n.clone()), h);
            let v = split_heads(blk.v.forward(n), h);
            x = x + blk
                .o
                .forward(merge_heads(attention(q, k, v, None, bias.clone())));
            let n = blk.ff_norm.forward(x.clone());
            let ff = &blk.ff;
            let hidden = self.act.forward(ff.wi.forward(n.clone()));
            let hidden = match &ff.wi_1 {
                Some(wi_1) => hidden * wi_1.forward(n),
                None => hidden,
            };
            let y = ff.wo.forward(hidden);
            x = x + y;
        }
        Ok(self.final_layer_norm.forward(x))
    }
}

#[cfg(test)]
mod tests {
    use super::relative_position_bucket;

    #[test]
    fn buckets_match_hf_formula_at_known_points() {
        // HF, bidirectional, 32 buckets, max_distance 128: half = 16, max_exact = 8.
        // rel ≤ 0 → bucket = |rel| for |rel| < 8; rel > 0 → 16 + rel.
        assert_eq!(relative_position_bucket(0, 32, 128), 0);
        assert_eq!(relative_position_bucket(-3, 32, 128), 3);
        assert_eq!(relative_position_bucket(3, 32, 128), 19);
        // |rel| = 8 → 8 + floor(log(1)/log(16)·8) = 8; |rel| = 32 → 8 + floor(log(4)/log(16)·8) = 8 + 4 = 12.
        assert_eq!(relative_position_bucket(-8, 32, 128), 8);
        assert_eq!(relative_position_bucket(-32, 32, 128), 12);
        assert_eq!(relative_position_bucket(32, 32, 128), 28);
        // Saturation: far offsets land in the last bucket of their half.
        assert_eq!(relative_position_bucket(-1000, 32, 128), 15);
        assert_eq!(relative_position_bucket(1000, 32, 128), 31);
    }
}
