//! The video-in/video-out wrapper around the UNet: first-frame conditioning and the frame layout.
//!
//! `docs/reference.md#first-frame-conditioning`; original: `flowdiffusion/unet.py:39-66` (`UnetMW.forward`;
//! `UnetThor`/`UnetBridge`
//! are identical apart from `__init__`). The diffusion code calls the network on
//! `cat([x_t, x_cond], dim=1)`; the wrapper
//! 1. splits off the last 3 channels as `x_cond` (in [0, 1], never normalised),
//! 2. views the noisy part `[B, 3F, H, W]` frame-major (`'b (f c) h w -> b c f h w'`: channel 3f+c),
//! 3. `cat_c`: repeats `x_cond` over the F frames and concatenates on channels → `[B, 6, F, H, W]`;
//!    `cat_t` (ablation): puts `x_cond` before the noisy frames on the time axis → `[B, 3, F+1, H, W]`,
//! 4. runs the UNet and maps the output back to `[B, 3F, H, W]` (dropping frame 0 for `cat_t`).

use burn::module::Module;
use burn::tensor::{Device, Int, Tensor};

use super::config::{Conditioning, ConfigError, UnetConfig};
use super::init::ParamInit;
use super::unet::{Trace, UNetModel};

/// Inputs the model cannot take; names the tensor and both shapes.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShapeError {
    /// A tensor's shape does not fit the others or the config.
    #[error("input `{tensor}` has shape {found:?}, expected {expected}")]
    Mismatch {
        /// Which input.
        tensor: &'static str,
        /// Its shape.
        found: Vec<usize>,
        /// What was expected, in words.
        expected: String,
    },
}

/// The AVDC video diffusion network (`UnetMW`/`UnetThor`/`UnetBridge`): a [`UNetModel`] plus the
/// first-frame conditioning layout. Parameter names are those of the inner `unet` (the original
/// checkpoint prefixes them with `model.unet.`).
#[derive(Module, Debug)]
pub struct AvdcUnet {
    /// The UNet; its module tree is the state-dict key path.
    pub unet: UNetModel,
    #[module(skip)]
    conditioning: Conditioning,
    token_width: usize,
    max_text_len: usize,
    spatial_divisor: usize,
}

impl AvdcUnet {
    /// Builds the model of `cfg` on `device`; parameters initialise lazily (PyTorch's default
    /// distributions, see [`super::init`]) from `seed` when first used.
    pub fn new(cfg: &UnetConfig, device: &Device, seed: u64) -> Result<Self, ConfigError> {
        cfg.validate()?;
        let init = ParamInit::new(device, seed);
        Ok(Self {
            unet: UNetModel::new(cfg, &init),
            conditioning: cfg.conditioning,
            token_width: cfg.task_token_channels,
            max_text_len: cfg.perceiver.max_seq_len,
            spatial_divisor: 1 << (cfg.channel_mult.len() - 1),
        })
    }

    /// The first-frame conditioning mode.
    pub fn conditioning(&self) -> Conditioning {
        self.conditioning
    }

    /// Predicts v for every future frame.
    ///
    /// - `x_t`: `[B, 3F, H, W]`, noisy future frames in diffusion space, frame-major (channel 3f+c);
    /// - `x_cond`: `[B, 3, H, W]`, the clean first frame in [0, 1];
    /// - `t`: `[B]`, integer timesteps;
    /// - `tokens`: `[B, L, D]` text tokens (L ≤ 512, D = `task_token_channels`); zeros for the
    ///   classifier-free-guidance null condition;
    /// - returns `[B, 3F, H, W]`, same layout as `x_t`.
    pub fn forward(
        &self,
        x_t: Tensor<4>,
        x_cond: Tensor<4>,
        t: Tensor<1, Int>,
        tokens: Tensor<3>,
    ) -> Result<Tensor<4>, ShapeError> {
        self.forward_traced(x_t, x_cond, t, tokens, None)
    }

    /// The original call signature: `net_input = cat([x_t, x_cond], 1)` `[B, 3F+3, H, W]`, `t [B]`,
    /// `tokens [B, L, D]` → `[B, 3F, H, W]`.
    pub fn forward_net_input(
        &self,
        net_input: Tensor<4>,
        t: Tensor<1, Int>,
        tokens: Tensor<3>,
    ) -> Result<Tensor<4>, ShapeError> {
        let [_, c, _, _] = net_input.dims();
        if c < 6 || !c.is_multiple_of(3) {
            return Err(ShapeError::Mismatch {
                tensor: "net_input",
                found: net_input.dims().to_vec(),
                expected: "[B, 3F+3, H, W] with F ≥ 1".into(),
            });
        }
        let x_t = net_input.clone().narrow(1, 0, c - 3);
        let x_cond = net_input.narrow(1, c - 3, 3);
        self.forward(x_t, x_cond, t, tokens)
    }

    /// [`Self::forward`], recording `unet_input_5d`, `unet_output_5d`, `output` and the UNet's
    /// intermediates into `trace` when given.
    pub fn forward_traced(
        &self,
        x_t: Tensor<4>,
        x_cond: Tensor<4>,
        t: Tensor<1, Int>,
        tokens: Tensor<3>,
        mut trace: Option<&mut Trace>,
    ) -> Result<Tensor<4>, ShapeError> {
        self.check(&x_t, &x_cond, &t, &tokens)?;
        let task = self.unet.task_embedding(tokens, trace.as_deref_mut());
        Ok(self.body(x_t, x_cond, t, task, trace))
    }

    /// The text conditioning `[B, 4·mc]` of `tokens [B, L, D]` (Perceiver → projection → mean);
    /// the part of the forward pass that a sampler can compute once per text.
    pub fn task_embedding(&self, tokens: Tensor<3>) -> Result<Tensor<2>, ShapeError> {
        self.check_tokens(&tokens, None)?;
        Ok(self.unet.task_embedding(tokens, None))
    }

    /// [`Self::forward`] with the text conditioning already computed by
    /// [`Self::task_embedding`] (`task [B, 4·mc]`). Same result as `forward` with its tokens.
    pub fn forward_with_task(
        &self,
        x_t: Tensor<4>,
        x_cond: Tensor<4>,
        t: Tensor<1, Int>,
        task: Tensor<2>,
    ) -> Result<Tensor<4>, ShapeError> {
        self.check_frames(&x_t, &x_cond, &t)?;
        let b = x_t.dims()[0];
        let [tb, td] = task.dims();
        let want = self.unet.emb_channels();
        if tb != b || td != want {
            return Err(ShapeError::Mismatch {
                tensor: "task",
                found: task.dims().to_vec(),
                expected: format!("[{b}, {want}]"),
            });
        }
        Ok(self.body(x_t, x_cond, t, task, None))
    }

    /// Everything after the text conditioning: first-frame conditioning, time embedding, UNet.
    fn body(
        &self,
        x_t: Tensor<4>,
        x_cond: Tensor<4>,
        t: Tensor<1, Int>,
        task: Tensor<2>,
        mut trace: Option<&mut Trace>,
    ) -> Tensor<4> {
        let [b, c3f, h, w] = x_t.dims();
        let f = c3f / 3;
        let x5 = x_t.reshape([b, f, 3, h, w]).swap_dims(1, 2); // 'b (f c) h w -> b c f h w'
        let cond = x_cond.reshape([b, 3, 1, h, w]);
        let input = match self.conditioning {
            Conditioning::CatC => Tensor::cat(vec![x5, cond.expand([b, 3, f, h, w])], 1),
            Conditioning::CatT => Tensor::cat(vec![cond, x5], 2),
        };
        Trace::record(&mut trace, "unet_input_5d", &input);
        let t_emb = self.unet.time_embedding(t, trace.as_deref_mut());
        let out = self
            .unet
            .forward_with_task(input, t_emb, task, trace.as_deref_mut());
        let out = match self.conditioning {
            Conditioning::CatC => out,
            Conditioning::CatT => out.narrow(2, 1, f),
        };
        Trace::record(&mut trace, "unet_output_5d", &out);
        let v = out.swap_dims(1, 2).reshape([b, 3 * f, h, w]);
        Trace::record(&mut trace, "output", &v);
        v
    }

    fn check(
        &self,
        x_t: &Tensor<4>,
        x_cond: &Tensor<4>,
        t: &Tensor<1, Int>,
        tokens: &Tensor<3>,
    ) -> Result<(), ShapeError> {
        self.check_frames(x_t, x_cond, t)?;
        self.check_tokens(tokens, Some(x_t.dims()[0]))
    }

    fn check_frames(
        &self,
        x_t: &Tensor<4>,
        x_cond: &Tensor<4>,
        t: &Tensor<1, Int>,
    ) -> Result<(), ShapeError> {
        let [b, c, h, w] = x_t.dims();
        let d = self.spatial_divisor;
        if b == 0
            || c == 0
            || !c.is_multiple_of(3)
            || !h.is_multiple_of(d)
            || !w.is_multiple_of(d)
            || h == 0
            || w == 0
        {
            return Err(ShapeError::Mismatch {
                tensor: "x_t",
                found: x_t.dims().to_vec(),
                expected: format!("[B ≥ 1, 3F, H, W] with F ≥ 1 and H, W multiples of {d}"),
            });
        }
        if x_cond.dims() != [b, 3, h, w] {
            return Err(ShapeError::Mismatch {
                tensor: "x_cond",
                found: x_cond.dims().to_vec(),
                expected: format!("[{b}, 3, {h}, {w}]"),
            });
        }
        if t.dims() != [b] {
            return Err(ShapeError::Mismatch {
                tensor: "t",
                found: t.dims().to_vec(),
                expected: format!("[{b}]"),
            });
        }
        Ok(())
    }

    /// `tokens [B, L, D]` with 1 ≤ L ≤ the Perceiver's positions and D the token width; `B` must
    /// equal `batch` when given.
    fn check_tokens(&self, tokens: &Tensor<3>, batch: Option<usize>) -> Result<(), ShapeError> {
        let [tb, tl, td] = tokens.dims();
        let b_ok = batch.is_none_or(|b| b == tb);
        if !b_ok || tb == 0 || tl == 0 || tl > self.max_text_len || td != self.token_width {
            let b = batch.map_or("B".to_string(), |b| b.to_string());
            return Err(ShapeError::Mismatch {
                tensor: "tokens",
                found: tokens.dims().to_vec(),
                expected: format!(
                    "[{b}, L, {}] with 1 ≤ L ≤ {}",
                    self.token_width, self.max_text_len
                ),
            });
        }
        Ok(())
    }
}
