//! AVDC's `UNetModel` (guided-diffusion with `dims=3`, task tokens through a Perceiver).
//!
//! Paper §3.2 / `docs/reference.md#unet-layout` (also `#presets`, `#text-conditioning`); original:
//! `flowdiffusion/guided_diffusion/guided_diffusion/unet.py` — `UNetModel.__init__` (≈ 420-640) and
//! `forward` (≈ 650-690), `Downsample`/`Upsample` (≈ 95-145), `timestep_embedding` (nn.py:171-189).
//!
//! Layout (the field names and indices are the state-dict keys):
//! - `time_embed.{0,2}`: Linear(C0 → 4C0) → SiLU → Linear(4C0 → 4C0) on the sinusoid of integer t.
//! - `task_attnpool.{0: Perceiver, 1: Linear(D → 4C0)}`, mean over the 68 latents, added to the time
//!   embedding: `emb`, the only way text enters (there is no cross-attention).
//! - `input_blocks.N.M`: the input conv (6 → C0), then per level `num_res_blocks` × [ResBlock
//!   (+ attention if the downsample factor is in `attention_resolutions`)] and a Downsample except
//!   after the last level.
//! - `middle_block.{0: ResBlock, 1: attention, 2: ResBlock}`.
//! - `output_blocks.N.M`: per level reversed, `num_res_blocks + 1` × [ResBlock on cat(h, skip)
//!   (+ attention)], an Upsample after the last block of every level but level 0.
//! - `out.{0: GroupNorm, 1: SiLU, 2: conv C0 → 3}`.

use std::collections::BTreeMap;

use burn::module::Module;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Int, Tensor, TensorData};

use super::attention::AttentionBlock;
use super::config::UnetConfig;
use super::conv::FactorizedConv;
use super::init::ParamInit;
use super::layers::{GroupNorm, Linear, Silu};
use super::perceiver::PerceiverResampler;
use super::resblock::ResBlock;

/// guided-diffusion `Downsample(dims=3)`: a factorized 3×3 conv with stride (1, 2, 2).
#[derive(Module, Debug)]
pub struct Downsample {
    /// `op`.
    pub op: FactorizedConv,
}

/// guided-diffusion `Upsample(dims=3)`: nearest ×2 in H and W (never in time), then a factorized
/// 3×3 conv.
#[derive(Module, Debug)]
pub struct Upsample {
    /// `conv`.
    pub conv: FactorizedConv,
}

impl Upsample {
    /// `[B, C, F, H, W]` → `[B, C, F, 2H, 2W]`.
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        let [b, c, f, h, w] = x.dims();
        // F.interpolate(x, (F, 2H, 2W), mode="nearest") = repeat every pixel 2×2, per frame: burn's 2-D
        // nearest interpolate over the B·C·F planes (source index ⌊o/2⌋, a copy; the backward sums each
        // 2×2 block). It is one gather loop each way, where `expand` + `reshape` copied element by element
        // through a strided iterator and summed the gradient in two reductions.
        let planes = x.reshape([b, c * f, h, w]);
        let up = interpolate(
            planes,
            InterpolateOptions::new(InterpolateMode::Nearest).with_output_size([2 * h, 2 * w]),
        );
        self.conv.forward(up.reshape([b, c, f, 2 * h, 2 * w]))
    }
}

/// One entry of a `TimestepEmbedSequential` (the enum adds no key segment).
// The variants hold their modules inline: a model has a few dozen of them, so the size spread
// costs nothing, and boxing would add an indirection to every forward.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum Layer {
    /// The input conv (`input_blocks.0.0`).
    Conv(FactorizedConv),
    /// A ResBlock (sees `emb`).
    Res(ResBlock),
    /// A per-frame spatial attention block.
    Attn(AttentionBlock),
    /// A spatial /2 downsample.
    Down(Downsample),
    /// A spatial ×2 upsample.
    Up(Upsample),
}

impl Layer {
    fn forward(&self, x: Tensor<5>, emb: &Tensor<2>) -> Tensor<5> {
        match self {
            Layer::Conv(conv) => conv.forward(x),
            Layer::Res(res) => res.forward(x, emb.clone()),
            Layer::Attn(attn) => attn.forward(x),
            Layer::Down(down) => down.op.forward(x),
            Layer::Up(up) => up.forward(x),
        }
    }
}

/// `TimestepEmbedSequential.forward`: the layers in order, ResBlocks also receive `emb`.
fn run_block(block: &[Layer], mut x: Tensor<5>, emb: &Tensor<2>) -> Tensor<5> {
    for layer in block {
        x = layer.forward(x, emb);
    }
    x
}

/// Named intermediate tensors of one forward pass (for parity tests and debugging).
///
/// Keys follow the golden fixture: `timestep_sinusoid`, `time_embed`, `perceiver_out`,
/// `task_proj_tokens`, `task_mean`, `emb`, `input_blocks.N`, `middle_block`, `output_blocks.N`,
/// and (from the wrapper) `unet_input_5d`, `unet_output_5d`.
#[derive(Debug, Default)]
pub struct Trace {
    /// Tensor values by name, read back to the host.
    pub tensors: BTreeMap<String, TensorData>,
}

impl Trace {
    pub(crate) fn record<const D: usize>(
        trace: &mut Option<&mut Trace>,
        name: &str,
        t: &Tensor<D>,
    ) {
        if let Some(trace) = trace {
            // Copied out of the read's buffer at once: on burn's wgpu backend a `TensorData` that is kept
            // while later reads run can come to hold another tensor's values (docs/gpu.md).
            let data = t.to_data();
            let values = data.try_to_vec::<f32>().expect("the model computes in f32");
            trace.tensors.insert(
                name.to_string(),
                TensorData::new(values, data.shape().clone()),
            );
        }
    }
}

/// The UNet proper: `[B, in_ch, F, H, W]` video, integer timesteps and text tokens → `[B, 3, F, H, W]`.
#[derive(Module, Debug)]
pub struct UNetModel {
    /// `time_embed.{0: Linear, 1: SiLU, 2: Linear}`.
    pub time_embed: (Linear, Silu, Linear),
    /// `task_attnpool.{0: PerceiverResampler, 1: Linear(D → 4C0)}`.
    pub task_attnpool: (PerceiverResampler, Linear),
    /// `input_blocks.N.M`.
    pub input_blocks: Vec<Vec<Layer>>,
    /// `middle_block.{0,1,2}`.
    pub middle_block: Vec<Layer>,
    /// `output_blocks.N.M`.
    pub output_blocks: Vec<Vec<Layer>>,
    /// `out.{0: GroupNorm, 1: SiLU, 2: conv}`.
    pub out: (GroupNorm, Silu, FactorizedConv),
    model_channels: usize,
}

impl UNetModel {
    /// Builds the layout of `cfg` (validate it first); parameters are created lazily by `init`.
    pub fn new(cfg: &UnetConfig, init: &ParamInit) -> Self {
        let mc = cfg.model_channels;
        let emb_dim = cfg.time_embed_dim();
        let heads_ch = cfg.num_head_channels;
        let d_tok = cfg.task_token_channels;

        let time_embed = (
            Linear::new(init, "time_embed.0", mc, emb_dim, true),
            Silu,
            Linear::new(init, "time_embed.2", emb_dim, emb_dim, true),
        );
        let task_attnpool = (
            PerceiverResampler::new(init, "task_attnpool.0", d_tok, &cfg.perceiver),
            Linear::new(init, "task_attnpool.1", d_tok, emb_dim, true),
        );

        let in_ch = cfg.conditioning.in_channels();
        let mut ch = cfg.channel_mult[0] * mc;
        let mut input_blocks = vec![vec![Layer::Conv(FactorizedConv::new(
            init,
            "input_blocks.0.0",
            in_ch,
            ch,
            3,
            1,
        ))]];
        let mut skip_chans = vec![ch];
        let mut ds = 1;
        let levels = cfg.channel_mult.len();
        for (level, mult) in cfg.channel_mult.iter().enumerate() {
            for _ in 0..cfg.num_res_blocks {
                let name = format!("input_blocks.{}", input_blocks.len());
                let out_ch = mult * mc;
                let mut block = vec![Layer::Res(ResBlock::new(
                    init,
                    &format!("{name}.0"),
                    ch,
                    emb_dim,
                    out_ch,
                ))];
                ch = out_ch;
                if cfg.attention_resolutions.contains(&ds) {
                    block.push(Layer::Attn(AttentionBlock::new(
                        init,
                        &format!("{name}.1"),
                        ch,
                        heads_ch,
                    )));
                }
                input_blocks.push(block);
                skip_chans.push(ch);
            }
            if level + 1 != levels {
                let name = format!("input_blocks.{}.0.op", input_blocks.len());
                input_blocks.push(vec![Layer::Down(Downsample {
                    op: FactorizedConv::new(init, &name, ch, ch, 3, 2),
                })]);
                skip_chans.push(ch);
                ds *= 2;
            }
        }

        let middle_block = vec![
            Layer::Res(ResBlock::new(init, "middle_block.0", ch, emb_dim, ch)),
            Layer::Attn(AttentionBlock::new(init, "middle_block.1", ch, heads_ch)),
            Layer::Res(ResBlock::new(init, "middle_block.2", ch, emb_dim, ch)),
        ];

        let mut output_blocks = Vec::new();
        for (level, mult) in cfg.channel_mult.iter().enumerate().rev() {
            for i in 0..=cfg.num_res_blocks {
                let name = format!("output_blocks.{}", output_blocks.len());
                // The encoder pushed exactly one skip per decoder block, so the stack is non-empty.
                let skip = skip_chans.pop().unwrap_or(0);
                let out_ch = mult * mc;
                let mut block = vec![Layer::Res(ResBlock::new(
                    init,
                    &format!("{name}.0"),
                    ch + skip,
                    emb_dim,
                    out_ch,
                ))];
                ch = out_ch;
                if cfg.attention_resolutions.contains(&ds) {
                    let idx = block.len();
                    block.push(Layer::Attn(AttentionBlock::new(
                        init,
                        &format!("{name}.{idx}"),
                        ch,
                        heads_ch,
                    )));
                }
                if level > 0 && i == cfg.num_res_blocks {
                    let idx = block.len();
                    block.push(Layer::Up(Upsample {
                        conv: FactorizedConv::new(
                            init,
                            &format!("{name}.{idx}.conv"),
                            ch,
                            ch,
                            3,
                            1,
                        ),
                    }));
                    ds /= 2;
                }
                output_blocks.push(block);
            }
        }

        let c0 = cfg.channel_mult[0] * mc;
        let out = (
            GroupNorm::new(init, "out.0", ch),
            Silu,
            FactorizedConv::new(init, "out.2", c0, 3, 3, 1),
        );

        Self {
            time_embed,
            task_attnpool,
            input_blocks,
            middle_block,
            output_blocks,
            out,
            model_channels: mc,
        }
    }

    /// `timestep_embedding(t, C0)`: `[cos(t·f_i), sin(t·f_i)]`, `f_i = exp(−ln(10⁴)·i/half)`,
    /// i < half = C0/2 (cos first). `t [B]` (integer) → `[B, C0]`.
    pub fn timestep_embedding(&self, t: Tensor<1, Int>) -> Tensor<2> {
        let half = self.model_channels / 2;
        // Same f32 operation order as the original: (−ln(max_period)·arange(half)) / half, exp.
        let freqs: Vec<f32> = (0..half)
            .map(|i| ((-(10000f64.ln()) as f32) * i as f32 / half as f32).exp())
            .collect();
        let device = t.device();
        let freqs = Tensor::<1>::from_data(TensorData::new(freqs, [half]), &device);
        let [b] = t.dims();
        let args = t.float().reshape([b, 1]) * freqs.reshape([1, half]);
        Tensor::cat(vec![args.clone().cos(), args.sin()], 1)
    }

    /// `x [B, in_ch, F, H, W]`, `t [B]` integer timesteps (0..T), `tokens [B, L, D]` → `[B, 3, F, H, W]`.
    ///
    /// Shapes are not checked here; the wrapper ([`super::AvdcUnet`]) validates them.
    pub fn forward(&self, x: Tensor<5>, t: Tensor<1, Int>, tokens: Tensor<3>) -> Tensor<5> {
        self.forward_traced(x, t, tokens, None)
    }

    /// [`Self::forward`], recording the named intermediates into `trace` when given.
    pub fn forward_traced(
        &self,
        x: Tensor<5>,
        t: Tensor<1, Int>,
        tokens: Tensor<3>,
        mut trace: Option<&mut Trace>,
    ) -> Tensor<5> {
        let t_emb = self.time_embedding(t, trace.as_deref_mut());
        let task_mean = self.task_embedding(tokens, trace.as_deref_mut());
        self.forward_with_task(x, t_emb, task_mean, trace)
    }

    /// The text conditioning `[B, 4·mc]`: Perceiver over `tokens [B, L, D]`, the projection, the
    /// mean over latents. It depends on the text only, so a sampler can compute it once for all
    /// its denoising steps ([`crate::denoise::CachingDenoiser`]).
    pub fn task_embedding(&self, tokens: Tensor<3>, mut trace: Option<&mut Trace>) -> Tensor<2> {
        let (perceiver, proj) = &self.task_attnpool;
        let latents = perceiver.forward(tokens);
        Trace::record(&mut trace, "perceiver_out", &latents);
        let task_tokens = proj.forward(latents);
        Trace::record(&mut trace, "task_proj_tokens", &task_tokens);
        let task_mean = task_tokens.mean_dim(1).squeeze_dim::<2>(1);
        Trace::record(&mut trace, "task_mean", &task_mean);
        task_mean
    }

    /// Width of the time and text embeddings (`4·model_channels`).
    pub fn emb_channels(&self) -> usize {
        4 * self.model_channels
    }

    /// The time embedding `[B, 4·mc]` of integer timesteps `t [B]` (sinusoid, then the MLP).
    pub fn time_embedding(&self, t: Tensor<1, Int>, mut trace: Option<&mut Trace>) -> Tensor<2> {
        let sinusoid = self.timestep_embedding(t);
        Trace::record(&mut trace, "timestep_sinusoid", &sinusoid);
        let (l0, act, l2) = &self.time_embed;
        let t_emb = l2.forward(act.forward(l0.forward(sinusoid)));
        Trace::record(&mut trace, "time_embed", &t_emb);
        t_emb
    }

    /// The UNet body given the time embedding `t_emb` and the text conditioning `task_mean`
    /// (both `[B, 4·mc]`): `x [B, C_in, F', H, W]` → `[B, 3, F', H, W]`.
    pub fn forward_with_task(
        &self,
        x: Tensor<5>,
        t_emb: Tensor<2>,
        task_mean: Tensor<2>,
        mut trace: Option<&mut Trace>,
    ) -> Tensor<5> {
        let emb = t_emb + task_mean;
        Trace::record(&mut trace, "emb", &emb);

        let mut hs = Vec::with_capacity(self.input_blocks.len());
        let mut h = x;
        for (i, block) in self.input_blocks.iter().enumerate() {
            h = run_block(block, h, &emb);
            Trace::record(&mut trace, &format!("input_blocks.{i}"), &h);
            hs.push(h.clone());
        }
        h = run_block(&self.middle_block, h, &emb);
        Trace::record(&mut trace, "middle_block", &h);
        for (i, block) in self.output_blocks.iter().enumerate() {
            if let Some(skip) = hs.pop() {
                h = Tensor::cat(vec![h, skip], 1);
            }
            h = run_block(block, h, &emb);
            Trace::record(&mut trace, &format!("output_blocks.{i}"), &h);
        }
        let (norm, act, conv) = &self.out;
        conv.forward(act.forward(norm.forward(h)))
    }
}
