//! `GoalGaussianDiffusion`: cosine schedule, v-prediction, min-SNR loss, DDPM and DDIM sampling with
//! classifier-free guidance (paper §3.1 and Appendix A; `flowdiffusion/goal_diffusion.py:339-692`).
//!
//! Why it is written this way: the point of the port is numerical parity with the original, so
//! every operation is the original's, in the original's order and precision — the schedule in f64
//! cast to f32 ([`schedule`]), each formula as one f32 tensor expression with per-sample
//! coefficients broadcast as `[B, 1, 1, 1]` (the original's `extract`), and randomness injected
//! through [`noise::NoiseSource`] so the golden tests can replay the original's draws. The network
//! is abstract ([`sampling::Denoiser`]), so the same code drives the toy models of the fixtures and
//! the AVDC UNet.
//!
//! Tensor contract (`docs/reference.md#tensor-contract`): video `[B, 3F, H, W]` frame-major (channel `3f + c`); the
//! data is in
//! [0, 1] and the diffusion space is `x_start = 2x − 1` (only the target: `x_cond` `[B, 3, H, W]`
//! stays in [0, 1]); text tokens `[B, L, D]`; timesteps are integers in `0..T`.

pub mod noise;
pub mod sampling;
pub mod schedule;

pub use noise::{DiffusionRng, NoiseError, NoiseSource, RngState, StoredNoise, apply_cfg_drop};
pub use sampling::{Denoiser, ModelPrediction, SampleOutput};
pub use schedule::{BUFFER_NAMES, Schedule, ScheduleBuffers, cosine_betas, ddim_time_pairs};

use burn::tensor::{Device, Tensor, TensorData};

/// The diffusion settings; the defaults are those of `train_mw.py` / `train_thor.py` /
/// `train_bridge.py` (`docs/reference.md#diffusion`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DiffusionConfig {
    /// Diffusion steps T (`timesteps=100`).
    pub timesteps: usize,
    /// DDIM η (`ddim_sampling_eta=0`).
    pub ddim_eta: f64,
    /// The min-SNR clip γ of the loss weight (`min_snr_gamma=5`).
    pub min_snr_gamma: f64,
    /// Classifier-free-guidance drop probability in training (`cond_drop_chance=0.1`).
    pub cond_drop_prob: f64,
}

impl Default for DiffusionConfig {
    fn default() -> Self {
        Self {
            timesteps: 100,
            ddim_eta: 0.0,
            min_snr_gamma: 5.0,
            cond_drop_prob: 0.1,
        }
    }
}

/// Why a diffusion operation could not run.
#[derive(Debug, thiserror::Error)]
pub enum DiffusionError {
    /// A configuration value is out of range.
    #[error("diffusion config `{key}` = {value}: {reason}")]
    Config {
        /// The config key.
        key: &'static str,
        /// Its value.
        value: String,
        /// What is allowed.
        reason: &'static str,
    },
    /// A timestep is not in `0..T`.
    #[error("timestep {t} (sample {index}) is outside 0..{timesteps}")]
    Timestep {
        /// The offending value.
        t: i64,
        /// Its position in the batch.
        index: usize,
        /// T.
        timesteps: usize,
    },
    /// A tensor has the wrong shape.
    #[error("tensor `{tensor}` has shape {found:?}, expected {expected}")]
    Shape {
        /// Which argument.
        tensor: &'static str,
        /// Its shape.
        found: Vec<usize>,
        /// What was expected.
        expected: String,
    },
    /// A noise draw failed.
    #[error(transparent)]
    Noise(#[from] NoiseError),
    /// The network failed.
    #[error("denoiser failed: {0}")]
    Model(#[source] Box<dyn std::error::Error + Send + Sync>),
}

/// The losses of one batch ([`GaussianDiffusion::loss_from_output`]).
#[derive(Debug, Clone)]
pub struct Losses {
    /// The scalar training loss `[1]` (what `p_losses` returns).
    pub loss: Tensor<1>,
    /// `mean_CHW((out − v)²) · w_t` per sample, `[B]`.
    pub per_sample: Tensor<1>,
}

/// The posterior q(x_{t−1} | x_t, x_0) ([`GaussianDiffusion::q_posterior`]).
#[derive(Debug, Clone)]
pub struct Posterior {
    /// `coef1_t·x0 + coef2_t·x_t`, `[B, C, H, W]`.
    pub mean: Tensor<4>,
    /// `posterior_variance[t]`, `[B, 1, 1, 1]`.
    pub variance: Tensor<4>,
    /// `posterior_log_variance_clipped[t]`, `[B, 1, 1, 1]`.
    pub log_variance: Tensor<4>,
}

/// AVDC's `GoalGaussianDiffusion` without its network: the schedule and every formula that uses it.
#[derive(Debug, Clone)]
pub struct GaussianDiffusion {
    config: DiffusionConfig,
    schedule: Schedule,
}

impl GaussianDiffusion {
    /// Builds the schedule of `config` (cosine, s = 0.008, f64 then f32).
    pub fn new(config: DiffusionConfig) -> Result<Self, DiffusionError> {
        let bad = |key, value: String, reason| Err(DiffusionError::Config { key, value, reason });
        if config.timesteps == 0 {
            return bad("timesteps", "0".into(), "must be at least 1");
        }
        if !(0.0..=1.0).contains(&config.cond_drop_prob) {
            return bad(
                "cond_drop_prob",
                config.cond_drop_prob.to_string(),
                "must be in [0, 1]",
            );
        }
        if !config.ddim_eta.is_finite() || config.ddim_eta < 0.0 {
            return bad("ddim_eta", config.ddim_eta.to_string(), "must be ≥ 0");
        }
        if config.min_snr_gamma.is_nan() || config.min_snr_gamma <= 0.0 {
            return bad(
                "min_snr_gamma",
                config.min_snr_gamma.to_string(),
                "must be > 0",
            );
        }
        let schedule = Schedule::cosine(config.timesteps, config.min_snr_gamma);
        Ok(Self { config, schedule })
    }

    /// The settings.
    pub fn config(&self) -> &DiffusionConfig {
        &self.config
    }

    /// The schedule buffers (f64 and the registered f32).
    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// T.
    pub fn timesteps(&self) -> usize {
        self.config.timesteps
    }

    /// Checks that every `t` is in `0..T`.
    pub fn check_timesteps(&self, t: &[usize]) -> Result<(), DiffusionError> {
        match t.iter().position(|&v| v >= self.timesteps()) {
            Some(index) => Err(DiffusionError::Timestep {
                t: t[index] as i64,
                index,
                timesteps: self.timesteps(),
            }),
            None => Ok(()),
        }
    }

    /// `extract(buf, t, x.shape)`: `buf[t_b]` as a `[B, 1, 1, 1]` tensor on `device`.
    /// Timesteps must have been checked ([`Self::check_timesteps`]).
    fn extract(buf: &[f32], t: &[usize], device: &Device) -> Tensor<4> {
        let vals: Vec<f32> = t.iter().map(|&i| buf[i]).collect();
        Tensor::from_data(TensorData::new(vals, [t.len(), 1, 1, 1]), device)
    }

    fn checked(
        &self,
        x: &Tensor<4>,
        name: &'static str,
        t: &[usize],
    ) -> Result<(), DiffusionError> {
        self.check_timesteps(t)?;
        if x.dims()[0] != t.len() {
            return Err(DiffusionError::Shape {
                tensor: name,
                found: x.dims().to_vec(),
                expected: format!("batch {} (one timestep per sample)", t.len()),
            });
        }
        Ok(())
    }

    /// `normalize_to_neg_one_to_one`: `x·2 − 1`.
    pub fn normalize(x: Tensor<4>) -> Tensor<4> {
        x.mul_scalar(2.0f32).sub_scalar(1.0f32)
    }

    /// `unnormalize_to_zero_to_one`: `(x + 1)·0.5` (not clamped).
    pub fn unnormalize<const D: usize>(x: Tensor<D>) -> Tensor<D> {
        x.add_scalar(1.0f32).mul_scalar(0.5f32)
    }

    /// `q_sample`: `x_t = √ᾱ_t·x_start + √(1−ᾱ_t)·noise`. All `[B, C, H, W]`.
    pub fn q_sample(
        &self,
        x_start: Tensor<4>,
        t: &[usize],
        noise: Tensor<4>,
    ) -> Result<Tensor<4>, DiffusionError> {
        self.checked(&x_start, "x_start", t)?;
        let b = &self.schedule.f32;
        let d = x_start.device();
        Ok(Self::extract(&b.sqrt_alphas_cumprod, t, &d) * x_start
            + Self::extract(&b.sqrt_one_minus_alphas_cumprod, t, &d) * noise)
    }

    /// `predict_v`, the training target: `v = √ᾱ_t·noise − √(1−ᾱ_t)·x_start`.
    pub fn predict_v(
        &self,
        x_start: Tensor<4>,
        t: &[usize],
        noise: Tensor<4>,
    ) -> Result<Tensor<4>, DiffusionError> {
        self.checked(&x_start, "x_start", t)?;
        let b = &self.schedule.f32;
        let d = x_start.device();
        Ok(Self::extract(&b.sqrt_alphas_cumprod, t, &d) * noise
            - Self::extract(&b.sqrt_one_minus_alphas_cumprod, t, &d) * x_start)
    }

    /// `predict_start_from_v`: `x0 = √ᾱ_t·x_t − √(1−ᾱ_t)·v`.
    pub fn predict_start_from_v(
        &self,
        x_t: Tensor<4>,
        t: &[usize],
        v: Tensor<4>,
    ) -> Result<Tensor<4>, DiffusionError> {
        self.checked(&x_t, "x_t", t)?;
        let b = &self.schedule.f32;
        let d = x_t.device();
        Ok(Self::extract(&b.sqrt_alphas_cumprod, t, &d) * x_t
            - Self::extract(&b.sqrt_one_minus_alphas_cumprod, t, &d) * v)
    }

    /// `predict_noise_from_start`: `ε = (√(1/ᾱ_t)·x_t − x0) / √(1/ᾱ_t − 1)`.
    pub fn predict_noise_from_start(
        &self,
        x_t: Tensor<4>,
        t: &[usize],
        x0: Tensor<4>,
    ) -> Result<Tensor<4>, DiffusionError> {
        self.checked(&x_t, "x_t", t)?;
        let b = &self.schedule.f32;
        let d = x_t.device();
        Ok(
            (Self::extract(&b.sqrt_recip_alphas_cumprod, t, &d) * x_t - x0)
                / Self::extract(&b.sqrt_recipm1_alphas_cumprod, t, &d),
        )
    }

    /// `predict_start_from_noise`: `x0 = √(1/ᾱ_t)·x_t − √(1/ᾱ_t − 1)·ε`.
    pub fn predict_start_from_noise(
        &self,
        x_t: Tensor<4>,
        t: &[usize],
        eps: Tensor<4>,
    ) -> Result<Tensor<4>, DiffusionError> {
        self.checked(&x_t, "x_t", t)?;
        let b = &self.schedule.f32;
        let d = x_t.device();
        Ok(Self::extract(&b.sqrt_recip_alphas_cumprod, t, &d) * x_t
            - Self::extract(&b.sqrt_recipm1_alphas_cumprod, t, &d) * eps)
    }

    /// `q_posterior`: mean `coef1_t·x0 + coef2_t·x_t`, variance and clipped log-variance at t.
    pub fn q_posterior(
        &self,
        x_start: Tensor<4>,
        x_t: Tensor<4>,
        t: &[usize],
    ) -> Result<Posterior, DiffusionError> {
        self.checked(&x_t, "x_t", t)?;
        let b = &self.schedule.f32;
        let d = x_t.device();
        Ok(Posterior {
            mean: Self::extract(&b.posterior_mean_coef1, t, &d) * x_start
                + Self::extract(&b.posterior_mean_coef2, t, &d) * x_t,
            variance: Self::extract(&b.posterior_variance, t, &d),
            log_variance: Self::extract(&b.posterior_log_variance_clipped, t, &d),
        })
    }

    /// The min-SNR-γ weights `loss_weight[t]`, `[B]`.
    pub fn loss_weights(&self, t: &[usize], device: &Device) -> Result<Tensor<1>, DiffusionError> {
        self.check_timesteps(t)?;
        let w: Vec<f32> = t
            .iter()
            .map(|&i| self.schedule.f32.loss_weight[i])
            .collect();
        Ok(Tensor::from_data(TensorData::new(w, [t.len()]), device))
    }

    /// The loss of `p_losses` given the network output and the target, both `[B, C, H, W]`:
    /// `mean_{B,C,H,W}((out − target)² · w_t)` — the original's `reduce(…, 'b ... -> b (...)',
    /// 'mean')` is a no-op reshape, and with equal sample sizes this is the per-sample mean then
    /// the batch mean.
    pub fn loss_from_output(
        &self,
        model_out: Tensor<4>,
        target: Tensor<4>,
        t: &[usize],
    ) -> Result<Losses, DiffusionError> {
        self.checked(&target, "target", t)?;
        if model_out.dims() != target.dims() {
            return Err(DiffusionError::Shape {
                tensor: "model_out",
                found: model_out.dims().to_vec(),
                expected: format!("{:?} (the target's shape)", target.dims()),
            });
        }
        let d = target.device();
        let w = Self::extract(&self.schedule.f32.loss_weight, t, &d);
        let weighted = (model_out - target).square() * w;
        let bsz = t.len();
        let per_sample = weighted
            .clone()
            .reshape([bsz as i32, -1])
            .mean_dim(1)
            .reshape([bsz]);
        Ok(Losses {
            loss: weighted.mean().reshape([1]),
            per_sample,
        })
    }

    /// `p_losses` on data in diffusion space: `x_t = q_sample(x_start, t, noise)`, `out =
    /// model(x_t, t, x_cond, tokens)`, loss against `v = predict_v(x_start, t, noise)`.
    /// `x_start`/`noise` `[B, 3F, H, W]`, `x_cond` `[B, 3, H, W]` in [0, 1], `tokens` `[B, L, D]`
    /// (already CFG-dropped).
    pub fn p_losses<M: Denoiser + ?Sized>(
        &self,
        model: &M,
        x_start: Tensor<4>,
        x_cond: Tensor<4>,
        tokens: Tensor<3>,
        t: &[usize],
        noise: Tensor<4>,
    ) -> Result<Losses, DiffusionError> {
        let x_t = self.q_sample(x_start.clone(), t, noise.clone())?;
        let target = self.predict_v(x_start, t, noise)?;
        let out = sampling::call_model(model, x_t, t, x_cond, tokens)?;
        self.loss_from_output(out, target, t)
    }

    /// One training loss as the original's Trainer step + `forward`: the tokens CFG-dropped with
    /// probability `cond_drop_prob`, `t ~ U{0..T−1}` per sample, `noise ~ N(0, I)` (drawn from
    /// `rng` in that order, like the original), `x_start = 2·x_video − 1`, then
    /// [`Self::p_losses`]. `x_video` `[B, 3F, H, W]` in [0, 1].
    pub fn training_loss<M: Denoiser + ?Sized>(
        &self,
        model: &M,
        x_video: Tensor<4>,
        x_cond: Tensor<4>,
        tokens: Tensor<3>,
        rng: &mut DiffusionRng,
    ) -> Result<Losses, DiffusionError> {
        let shape = x_video.dims();
        let device = x_video.device();
        let keep = rng.cfg_keep_mask(shape[0], self.config.cond_drop_prob);
        let tokens = apply_cfg_drop(tokens, &keep)?;
        let t = rng.timesteps(shape[0], self.timesteps());
        let noise = rng.normal(shape, &device)?;
        self.p_losses(model, Self::normalize(x_video), x_cond, tokens, &t, noise)
    }
}
