//! The guided-diffusion `ResBlock` with AVDC's factorized convs (no scale-shift, no up/down, no
//! zero-init).
//!
//! `docs/reference.md#resblock`; original: `flowdiffusion/guided_diffusion/guided_diffusion/unet.py:148-260`.
//!
//! ```text
//! h   = in_layers(x)            GroupNorm32 → SiLU → conv3×3
//! h  += emb_layers(emb)         SiLU → Linear(4·mc → c_out), broadcast over F, H, W
//! h   = out_layers(h)           GroupNorm32 → SiLU → Dropout(0) → conv3×3
//! out = skip_connection(x) + h  identity if c_in == c_out, else a 1×1 Conv2d
//! ```
//! The original's `zero_module` on the last conv was removed by AVDC, so every layer keeps
//! PyTorch's default init.

use burn::module::Module;
use burn::tensor::Tensor;

use super::conv::FactorizedConv;
use super::init::ParamInit;
use super::layers::{GroupNorm, Linear, NoDropout, Silu};

/// A residual block conditioned on the embedding vector `emb`.
#[derive(Module, Debug)]
pub struct ResBlock {
    /// `in_layers.{0: GroupNorm, 1: SiLU, 2: conv}`.
    pub in_layers: (GroupNorm, Silu, FactorizedConv),
    /// `emb_layers.{0: SiLU, 1: Linear}`.
    pub emb_layers: (Silu, Linear),
    /// `out_layers.{0: GroupNorm, 1: SiLU, 2: Dropout, 3: conv}`.
    pub out_layers: (GroupNorm, Silu, NoDropout, FactorizedConv),
    /// `skip_connection`: a 1×1 conv when the channel count changes.
    pub skip_connection: Option<FactorizedConv>,
}

impl ResBlock {
    /// `ResBlock(c_in, emb_channels, dropout=0, out_channels=c_out, dims=3)` named `name`.
    pub fn new(
        init: &ParamInit,
        name: &str,
        c_in: usize,
        emb_channels: usize,
        c_out: usize,
    ) -> Self {
        Self {
            in_layers: (
                GroupNorm::new(init, &format!("{name}.in_layers.0"), c_in),
                Silu,
                FactorizedConv::new(init, &format!("{name}.in_layers.2"), c_in, c_out, 3, 1),
            ),
            emb_layers: (
                Silu,
                Linear::new(
                    init,
                    &format!("{name}.emb_layers.1"),
                    emb_channels,
                    c_out,
                    true,
                ),
            ),
            out_layers: (
                GroupNorm::new(init, &format!("{name}.out_layers.0"), c_out),
                Silu,
                NoDropout,
                FactorizedConv::new(init, &format!("{name}.out_layers.3"), c_out, c_out, 3, 1),
            ),
            skip_connection: (c_in != c_out).then(|| {
                FactorizedConv::new(init, &format!("{name}.skip_connection"), c_in, c_out, 1, 1)
            }),
        }
    }

    /// `x [B, c_in, F, H, W]`, `emb [B, 4·mc]` → `[B, c_out, F, H, W]`.
    pub fn forward(&self, x: Tensor<5>, emb: Tensor<2>) -> Tensor<5> {
        let (norm, act, conv) = &self.in_layers;
        let h = conv.forward(act.forward(norm.forward(x.clone())));

        let (act, lin) = &self.emb_layers;
        let e = lin.forward(act.forward(emb));
        let [b, c] = e.dims();
        let h = h + e.reshape([b, c, 1, 1, 1]);

        let (norm, act, dropout, conv) = &self.out_layers;
        let h = conv.forward(dropout.forward(act.forward(norm.forward(h))));

        let skip = match &self.skip_connection {
            Some(proj) => proj.forward(x),
            None => x,
        };
        skip + h
    }
}
