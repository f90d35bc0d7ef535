//! The guided-diffusion `AttentionBlock` as AVDC uses it: spatial self-attention within each frame.
//!
//! `docs/reference.md#attention`; original: `flowdiffusion/guided_diffusion/guided_diffusion/unet.py:263-309`
//! (`AttentionBlock`) and `QKVAttentionLegacy` (same file, `use_new_attention_order=False`).
//!
//! 1. `[B, C, F, H, W]` → `[(B·F), C, H·W]` (tokens are pixels, row-major `h·W + w`); there is no
//!    temporal attention anywhere in the model.
//! 2. GroupNorm32 (so the statistics are per frame), then `qkv` = Conv1d(C → 3C, k = 1).
//! 3. Legacy head split: qkv → `[(B·F)·heads, 3·ch, L]` → q, k, v of ch channels each, i.e. the
//!    channel layout is head-major `[h0: q k v | h1: q k v | …]`.
//! 4. `w = softmax((q·ch^(−1/4))ᵀ (k·ch^(−1/4)))` over keys (fp32), `a = v·wᵀ`.
//! 5. `proj_out` = Conv1d(C → C, k = 1) (not zero-initialised in AVDC), plus the residual.
//!
//! The original always wraps this in gradient checkpointing; that only changes memory, not values.

use burn::module::Module;
use burn::tensor::Tensor;

use super::init::ParamInit;
use super::layers::{Conv1d, GroupNorm, softmax_last_dim};

/// Per-frame spatial multi-head self-attention with a residual connection.
#[derive(Module, Debug)]
pub struct AttentionBlock {
    /// `norm`: GroupNorm32 over `[(B·F), C, H·W]`.
    pub norm: GroupNorm,
    /// `qkv`: Conv1d(C → 3C, 1), weight `[3C, C, 1]`.
    pub qkv: Conv1d,
    /// `proj_out`: Conv1d(C → C, 1), weight `[C, C, 1]`.
    pub proj_out: Conv1d,
    num_heads: usize,
}

impl AttentionBlock {
    /// `AttentionBlock(channels, num_head_channels=head_channels)`: `channels / head_channels`
    /// heads (the config validation guarantees divisibility).
    pub fn new(init: &ParamInit, name: &str, channels: usize, head_channels: usize) -> Self {
        Self {
            norm: GroupNorm::new(init, &format!("{name}.norm"), channels),
            qkv: Conv1d::new(init, &format!("{name}.qkv"), channels, 3 * channels, 1),
            proj_out: Conv1d::new(init, &format!("{name}.proj_out"), channels, channels, 1),
            num_heads: channels / head_channels,
        }
    }

    /// Number of attention heads.
    pub fn num_heads(&self) -> usize {
        self.num_heads
    }

    /// `[B, C, F, H, W]` → `[B, C, F, H, W]`.
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        let [b, c, f, h, w] = x.dims();
        let len = h * w;
        let tokens = x.swap_dims(1, 2).reshape([b * f, c, len]);

        let qkv = self.qkv.forward(self.norm.forward(tokens.clone()));
        let heads = self.num_heads;
        let ch = c / heads;
        let qkv = qkv.reshape([b * f * heads, 3 * ch, len]);
        let scale = 1.0 / (ch as f64).sqrt().sqrt();
        let q = qkv.clone().narrow(1, 0, ch).mul_scalar(scale);
        let k = qkv.clone().narrow(1, ch, ch).mul_scalar(scale);
        let v = qkv.narrow(1, 2 * ch, ch);
        // weight[n, t, s] = Σ_c q[n, c, t]·k[n, c, s]; softmax over s (the keys).
        let weight = softmax_last_dim(q.swap_dims(1, 2).matmul(k));
        // a[n, c, t] = Σ_s weight[n, t, s]·v[n, c, s].
        let a = v.matmul(weight.swap_dims(1, 2)).reshape([b * f, c, len]);

        let out = tokens + self.proj_out.forward(a);
        out.reshape([b, f, c, h, w]).swap_dims(1, 2)
    }
}
