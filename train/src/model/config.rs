//! Model configuration: the UNet/Perceiver hyper-parameters.
//!
//! The paper's presets (the `UnetMW`/`UnetThor`/`UnetBridge` constructors of `flowdiffusion/unet.py`, the
//! paper's Table 4, `docs/reference.md#presets`) live only in `configs/*.toml`, whose parameter counts a test
//! checks; `docs/reference.md#perceiver` has the Perceiver defaults of imagen-pytorch's `PerceiverResampler`.
//! Fixed by the original and therefore not configurable: 3 output channels, dropout 0,
//! `use_scale_shift_norm=False`, `resblock_updown=False`, `conv_resample=True`, `dims=3`,
//! GroupNorm(32, eps 1e-5), legacy qkv order.

use serde::{Deserialize, Serialize};

/// How the clean first frame conditions the network (the paper's §4.4 ablation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Conditioning {
    /// The original ("cat.c"): the first frame, kept in [0, 1], is repeated over the F predicted
    /// frames and concatenated on channels: 6 input channels.
    #[default]
    CatC,
    /// The ablation baseline ("cat.t"): the first frame is placed before the F noisy frames on the
    /// time axis (3 input channels, F + 1 frames in) and the first output frame is dropped.
    CatT,
}

impl Conditioning {
    /// UNet input channels for this mode (`in_channels` of `UNetModel`).
    pub fn in_channels(self) -> usize {
        match self {
            Conditioning::CatC => 6,
            Conditioning::CatT => 3,
        }
    }
}

/// imagen-pytorch `PerceiverResampler(dim=token_width, depth=2)` defaults (imagen.py:321-372).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerceiverConfig {
    /// Number of (attention, feed-forward) layers: 2.
    pub depth: usize,
    /// Width of one attention head: 64 (inner width = heads·dim_head = 512 whatever the token width).
    pub dim_head: usize,
    /// Attention heads: 8.
    pub heads: usize,
    /// Learned latents: 64.
    pub num_latents: usize,
    /// Latents made from the mean-pooled tokens: 4 (so 68 output tokens).
    pub num_latents_mean_pooled: usize,
    /// Rows of the learned positional table: 512 (the longest accepted text).
    pub max_seq_len: usize,
    /// Feed-forward expansion: 4.
    pub ff_mult: usize,
    /// Fixed cosine-similarity logit scale: 8.
    pub attn_scale: f64,
}

impl Default for PerceiverConfig {
    fn default() -> Self {
        Self {
            depth: 2,
            dim_head: 64,
            heads: 8,
            num_latents: 64,
            num_latents_mean_pooled: 4,
            max_seq_len: 512,
            ff_mult: 4,
            attn_scale: 8.0,
        }
    }
}

/// The video UNet (`UNetModel(dims=3)` + Perceiver text path) and its data shapes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnetConfig {
    /// Frame size `[H, W]`.
    pub image_size: [usize; 2],
    /// T: frames per training clip *including* the conditioning first frame; the model predicts
    /// F = T − 1 frames (`sample_per_seq` of the original scripts).
    pub sample_per_seq: usize,
    /// Base width C0 (`model_channels`); the time-embedding width is 4·C0.
    pub model_channels: usize,
    /// Width multipliers per resolution level.
    pub channel_mult: Vec<usize>,
    /// ResBlocks per level in the encoder (the decoder has one more).
    pub num_res_blocks: usize,
    /// Downsample factors at which ResBlocks are followed by attention (the middle block always
    /// has attention).
    pub attention_resolutions: Vec<usize>,
    /// Channels per attention head (heads = C / num_head_channels).
    pub num_head_channels: usize,
    /// Width of the text tokens fed to the Perceiver (512 CLIP, 768 T5-base). Not a config key: it is the
    /// text encoder's width, which a run config states once, in `[text]`, and `RunConfig::unet` fills in.
    #[serde(skip)]
    pub task_token_channels: usize,
    /// First-frame conditioning mode.
    #[serde(default)]
    pub conditioning: Conditioning,
    /// Perceiver hyper-parameters (defaults of the original).
    #[serde(default)]
    pub perceiver: PerceiverConfig,
}

/// A configuration that cannot build a model; names the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// A field has an unusable value.
    #[error("model config field `{field}`: {reason}")]
    Invalid {
        /// The offending field.
        field: &'static str,
        /// Why it is unusable.
        reason: String,
    },
}

impl UnetConfig {
    /// F: the number of predicted frames (`sample_per_seq − 1`).
    pub fn future_frames(&self) -> usize {
        self.sample_per_seq.saturating_sub(1)
    }

    /// Width of the time embedding and of every ResBlock's `emb` input: 4·C0.
    pub fn time_embed_dim(&self) -> usize {
        4 * self.model_channels
    }

    /// Channel count of each level: `mult·C0`.
    pub fn level_channels(&self) -> Vec<usize> {
        self.channel_mult
            .iter()
            .map(|m| m * self.model_channels)
            .collect()
    }

    /// Checks every constraint the original asserts or silently relies on.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field, reason: String| Err(ConfigError::Invalid { field, reason });
        let [h, w] = self.image_size;
        let levels = self.channel_mult.len();
        if levels == 0 || self.channel_mult.contains(&0) {
            return bad("channel_mult", "needs at least one level, all > 0".into());
        }
        if self.model_channels == 0 || !self.model_channels.is_multiple_of(2) {
            return bad(
                "model_channels",
                format!("{} must be even and > 0", self.model_channels),
            );
        }
        // GroupNorm(32) runs on every level width and on every decoder concat width; all are sums
        // of level widths, so each level width being a multiple of 32 is necessary and sufficient.
        if let Some(c) = self
            .level_channels()
            .into_iter()
            .find(|c| !c.is_multiple_of(32))
        {
            return bad(
                "model_channels",
                format!("level width {c} is not a multiple of GroupNorm's 32 groups"),
            );
        }
        if self.num_res_blocks == 0 {
            return bad("num_res_blocks", "must be ≥ 1".into());
        }
        if self.num_head_channels == 0 {
            return bad("num_head_channels", "must be > 0".into());
        }
        for (level, c) in self.level_channels().into_iter().enumerate() {
            let ds = 1usize << level;
            let attends = self.attention_resolutions.contains(&ds) || level + 1 == levels;
            if attends && !c.is_multiple_of(self.num_head_channels) {
                return bad(
                    "num_head_channels",
                    format!(
                        "{} does not divide the {c} channels of an attention layer",
                        self.num_head_channels
                    ),
                );
            }
        }
        let div = 1usize << (levels - 1);
        if h == 0 || w == 0 || !h.is_multiple_of(div) || !w.is_multiple_of(div) {
            return bad(
                "image_size",
                format!("{h}×{w} must be divisible by 2^(levels−1) = {div}"),
            );
        }
        if self.sample_per_seq < 2 {
            return bad(
                "sample_per_seq",
                "needs the first frame plus ≥ 1 predicted frame".into(),
            );
        }
        if self.task_token_channels == 0 {
            return bad("task_token_channels", "must be > 0".into());
        }
        let p = &self.perceiver;
        if p.depth == 0 || p.heads == 0 || p.dim_head == 0 || p.ff_mult == 0 {
            return bad(
                "perceiver",
                "depth, heads, dim_head and ff_mult must be > 0".into(),
            );
        }
        if p.num_latents + p.num_latents_mean_pooled == 0 {
            return bad("perceiver.num_latents", "needs at least one latent".into());
        }
        Ok(())
    }
}
