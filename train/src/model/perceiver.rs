//! The Perceiver resampler that turns text tokens into the conditioning vector's 68 latents.
//!
//! `docs/reference.md#perceiver`; original: imagen-pytorch `imagen.py` — `PerceiverResampler` (321-372),
//! `PerceiverAttention` (254-319), `FeedForward` (1009-1017), `LayerNorm` (198-211), `l2norm`;
//! built by AVDC's `UNetModel` as `task_attnpool = Sequential(PerceiverResampler(dim=D, depth=2),
//! nn.Linear(D, 4·mc))` (guided_diffusion/unet.py). The text path:
//!
//! ```text
//! xp       = tokens + pos_emb[0:L]                                  [B, L, D]
//! pooled   = mean_L(tokens) → LayerNormNoBias → Linear(D → 4D) → [B, 4, D]
//! latents  = cat(pooled, latents0[64])                              [B, 68, D]
//! repeat depth (2): latents += PerceiverAttention(xp, latents); latents += FeedForward(latents)
//! ```
//! PerceiverAttention: `xn = LN(xp)`, `ln = LN(latents)`; q from ln; k, v from `cat(xn, ln)`;
//! 8 heads × 64; q and k L2-normalised (eps 1e-12) then scaled by learned per-dim `q_scale`,
//! `k_scale`; logits `8·q·kᵀ` (cosine-sim attention, no mask, softmax in fp32); merge heads;
//! `to_out = Linear(512 → D, no bias) → LayerNorm`. FeedForward: `LayerNormNoBias → Linear(D → 4D,
//! no bias) → GELU → LayerNormNoBias(4D) → Linear(4D → D, no bias)`.
//! The CLIP mask is not used: pad tokens are attended to like real ones, and the mean includes them.

use burn::module::{Module, Param};
use burn::tensor::Tensor;

use super::config::PerceiverConfig;
use super::init::ParamInit;
use super::layers::{Embedding, Gelu, LayerNorm, LayerNormNoBias, Linear, softmax_last_dim};

/// imagen `PerceiverAttention(dim, dim_head, heads, scale=8)`.
#[derive(Module, Debug)]
pub struct PerceiverAttention {
    /// `norm`: LayerNorm over the (positioned) text tokens.
    pub norm: LayerNorm,
    /// `norm_latents`: LayerNorm over the latents.
    pub norm_latents: LayerNorm,
    /// `to_q`: Linear(D → heads·dim_head), no bias.
    pub to_q: Linear,
    /// `to_kv`: Linear(D → 2·heads·dim_head), no bias; k is the first half.
    pub to_kv: Linear,
    /// `q_scale`: `[dim_head]`, init 1.
    pub q_scale: Param<Tensor<1>>,
    /// `k_scale`: `[dim_head]`, init 1.
    pub k_scale: Param<Tensor<1>>,
    /// `to_out.{0: Linear(heads·dim_head → D, no bias), 1: LayerNorm(D)}`.
    pub to_out: (Linear, LayerNorm),
    heads: usize,
    dim_head: usize,
    scale: f64,
}

impl PerceiverAttention {
    fn new(init: &ParamInit, name: &str, dim: usize, cfg: &PerceiverConfig) -> Self {
        let inner = cfg.heads * cfg.dim_head;
        Self {
            norm: LayerNorm::new(init, &format!("{name}.norm"), dim),
            norm_latents: LayerNorm::new(init, &format!("{name}.norm_latents"), dim),
            to_q: Linear::new(init, &format!("{name}.to_q"), dim, inner, false),
            to_kv: Linear::new(init, &format!("{name}.to_kv"), dim, 2 * inner, false),
            q_scale: init.constant(&format!("{name}.q_scale"), [cfg.dim_head], 1.0),
            k_scale: init.constant(&format!("{name}.k_scale"), [cfg.dim_head], 1.0),
            to_out: (
                Linear::new(init, &format!("{name}.to_out.0"), inner, dim, false),
                LayerNorm::new(init, &format!("{name}.to_out.1"), dim),
            ),
            heads: cfg.heads,
            dim_head: cfg.dim_head,
            scale: cfg.attn_scale,
        }
    }

    /// `x [B, L, D]` (positioned tokens), `latents [B, N, D]` → update `[B, N, D]` (before the
    /// residual).
    pub fn forward(&self, x: Tensor<3>, latents: Tensor<3>) -> Tensor<3> {
        let x = self.norm.forward(x);
        let latents = self.norm_latents.forward(latents);
        let [b, n, _] = latents.dims();
        let (h, d) = (self.heads, self.dim_head);
        let inner = h * d;

        let q = self.to_q.forward(latents.clone());
        let kv = self.to_kv.forward(Tensor::cat(vec![x, latents], 1));
        let m = kv.dims()[1];
        let k = kv.clone().narrow(2, 0, inner);
        let v = kv.narrow(2, inner, inner);
        // 'b n (h d) -> b h n d'
        let split = |t: Tensor<3>, len: usize| t.reshape([b, len, h, d]).swap_dims(1, 2);
        let q = l2norm(split(q, n)) * self.q_scale.val().reshape([1, 1, 1, d]);
        let k = l2norm(split(k, m)) * self.k_scale.val().reshape([1, 1, 1, d]);
        let v = split(v, m);

        let sim = q.matmul(k.swap_dims(2, 3)).mul_scalar(self.scale);
        let out = softmax_last_dim(sim).matmul(v); // [B, h, N, d]
        let out = out.swap_dims(1, 2).reshape([b, n, inner]);
        let (proj, norm) = &self.to_out;
        norm.forward(proj.forward(out))
    }
}

/// `F.normalize(t, dim=-1)`: `t / max(‖t‖₂, 1e-12)`.
fn l2norm(t: Tensor<4>) -> Tensor<4> {
    let norm = t.clone().square().sum_dim(3).sqrt().clamp_min(1e-12);
    t / norm
}

/// imagen `FeedForward(dim, mult)`: indices `0: LN, 1: Linear, 2: GELU, 3: LN, 4: Linear`.
pub type PerceiverFeedForward = (LayerNormNoBias, Linear, Gelu, LayerNormNoBias, Linear);

fn feed_forward(init: &ParamInit, name: &str, dim: usize, mult: usize) -> PerceiverFeedForward {
    let hidden = dim * mult;
    (
        LayerNormNoBias::new(init, &format!("{name}.0"), dim),
        Linear::new(init, &format!("{name}.1"), dim, hidden, false),
        Gelu,
        LayerNormNoBias::new(init, &format!("{name}.3"), hidden),
        Linear::new(init, &format!("{name}.4"), hidden, dim, false),
    )
}

fn feed_forward_apply(ff: &PerceiverFeedForward, x: Tensor<3>) -> Tensor<3> {
    let (ln0, lin1, act, ln3, lin4) = ff;
    lin4.forward(ln3.forward(act.forward(lin1.forward(ln0.forward(x)))))
}

/// imagen `PerceiverResampler(dim, depth, …)` (`task_attnpool.0`).
#[derive(Module, Debug)]
pub struct PerceiverResampler {
    /// `latents`: `[num_latents, D]`, init N(0, 1).
    pub latents: Param<Tensor<2>>,
    /// `pos_emb`: `nn.Embedding(max_seq_len, D)`.
    pub pos_emb: Embedding,
    /// `to_latents_from_mean_pooled_seq.{0: LayerNormNoBias, 1: Linear(D → n·D)}` (index 2 is the
    /// parameter-free `Rearrange('b (n d) -> b n d')`); absent when no pooled latents are used.
    pub to_latents_from_mean_pooled_seq: Option<(LayerNormNoBias, Linear)>,
    /// `layers.N.{0: PerceiverAttention, 1: FeedForward}`.
    pub layers: Vec<(PerceiverAttention, PerceiverFeedForward)>,
    num_latents_mean_pooled: usize,
    max_seq_len: usize,
}

impl PerceiverResampler {
    /// A resampler over `dim`-wide tokens, named `name` (AVDC: `task_attnpool.0`).
    pub fn new(init: &ParamInit, name: &str, dim: usize, cfg: &PerceiverConfig) -> Self {
        let pooled = cfg.num_latents_mean_pooled;
        Self {
            latents: init.normal(&format!("{name}.latents"), [cfg.num_latents, dim]),
            pos_emb: Embedding::new(init, &format!("{name}.pos_emb"), cfg.max_seq_len, dim),
            to_latents_from_mean_pooled_seq: (pooled > 0).then(|| {
                let prefix = format!("{name}.to_latents_from_mean_pooled_seq");
                (
                    LayerNormNoBias::new(init, &format!("{prefix}.0"), dim),
                    Linear::new(init, &format!("{prefix}.1"), dim, dim * pooled, true),
                )
            }),
            layers: (0..cfg.depth)
                .map(|i| {
                    (
                        PerceiverAttention::new(init, &format!("{name}.layers.{i}.0"), dim, cfg),
                        feed_forward(init, &format!("{name}.layers.{i}.1"), dim, cfg.ff_mult),
                    )
                })
                .collect(),
            num_latents_mean_pooled: pooled,
            max_seq_len: cfg.max_seq_len,
        }
    }

    /// The longest token sequence the positional table covers.
    pub fn max_seq_len(&self) -> usize {
        self.max_seq_len
    }

    /// `tokens [B, L, D]` (L ≤ max_seq_len, checked by the caller) → `[B, pooled + latents, D]`
    /// (`[B, 68, D]` with the defaults).
    pub fn forward(&self, tokens: Tensor<3>) -> Tensor<3> {
        let [b, l, d] = tokens.dims();
        let x_with_pos = tokens.clone() + self.pos_emb.first_rows(l).unsqueeze::<3>();

        let latents0 = self.latents.val();
        let n0 = latents0.dims()[0];
        let mut latents = latents0.unsqueeze::<3>().expand([b, n0, d]);
        if let Some((norm, proj)) = &self.to_latents_from_mean_pooled_seq {
            // masked_mean with an all-ones mask: the plain mean over the L un-positioned tokens.
            let pooled = proj.forward(norm.forward(tokens.mean_dim(1))); // [B, 1, n·D]
            let pooled = pooled.reshape([b, self.num_latents_mean_pooled, d]);
            latents = Tensor::cat(vec![pooled, latents], 1);
        }
        for (attn, ff) in &self.layers {
            latents = attn.forward(x_with_pos.clone(), latents.clone()) + latents;
            latents = feed_forward_apply(ff, latents.clone()) + latents;
        }
        latents
    }
}
