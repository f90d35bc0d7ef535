//! Sampling: the network abstraction, classifier-free guidance, DDPM ancestral sampling and DDIM.
//!
//! Follows `GoalGaussianDiffusion.model_predictions` (goal_diffusion.py:484-533, the `pred_v`
//! branch), `p_mean_variance` / `p_sample` / `p_sample_loop` and `ddim_sample`, step by step and in
//! f32 like the original. Why a trait: the golden fixtures drive these loops with a toy network,
//! the trainer with the AVDC UNet; [`Denoiser`] is all the loops need from either.
//!
//! Differences that do not change results: `clip_x_start` is never set by AVDC's callers, so
//! `maybe_clip` is omitted; DDIM with η = 0 multiplies a fresh `randn` by σ = 0, which is skipped
//! (no draw is taken from the noise source).

use std::convert::Infallible;

use burn::tensor::{Int, Tensor, TensorData};

use super::{DiffusionError, GaussianDiffusion, NoiseSource, schedule::ddim_time_pairs};

/// The network the diffusion calls: v-prediction from the noisy video, the timestep, the clean
/// first frame and the text tokens.
pub trait Denoiser {
    /// Why a forward pass can fail.
    type Error: std::error::Error + Send + Sync + 'static;

    /// `x_t` `[B, 3F, H, W]` (diffusion space), `t` `[B]` integer timesteps, `x_cond`
    /// `[B, 3, H, W]` in [0, 1], `tokens` `[B, L, D]` → predicted v `[B, 3F, H, W]`.
    fn predict_v(
        &self,
        x_t: Tensor<4>,
        t: Tensor<1, Int>,
        x_cond: Tensor<4>,
        tokens: Tensor<3>,
    ) -> Result<Tensor<4>, Self::Error>;
}

impl<F> Denoiser for F
where
    F: Fn(Tensor<4>, Tensor<1, Int>, Tensor<4>, Tensor<3>) -> Tensor<4>,
{
    type Error = Infallible;

    fn predict_v(
        &self,
        x_t: Tensor<4>,
        t: Tensor<1, Int>,
        x_cond: Tensor<4>,
        tokens: Tensor<3>,
    ) -> Result<Tensor<4>, Infallible> {
        Ok(self(x_t, t, x_cond, tokens))
    }
}

/// Calls `model` with host timesteps `t` (one per sample), checking the output shape.
pub(crate) fn call_model<M: Denoiser + ?Sized>(
    model: &M,
    x_t: Tensor<4>,
    t: &[usize],
    x_cond: Tensor<4>,
    tokens: Tensor<3>,
) -> Result<Tensor<4>, DiffusionError> {
    let shape = x_t.dims();
    let device = x_t.device();
    let t_vals: Vec<i64> = t.iter().map(|&v| v as i64).collect();
    let t_tensor = Tensor::<1, Int>::from_data(TensorData::new(t_vals, [t.len()]), &device);
    let out = model
        .predict_v(x_t, t_tensor, x_cond, tokens)
        .map_err(|e| DiffusionError::Model(Box::new(e)))?;
    if out.dims() != shape {
        return Err(DiffusionError::Shape {
            tensor: "denoiser output",
            found: out.dims().to_vec(),
            expected: format!("{shape:?} (the shape of x_t)"),
        });
    }
    Ok(out)
}

/// What `model_predictions` returns: the predicted noise and the predicted clean video.
#[derive(Debug, Clone)]
pub struct ModelPrediction {
    /// ε, `[B, C, H, W]` (the guided ε when the guidance weight is > 0).
    pub pred_noise: Tensor<4>,
    /// x0, `[B, C, H, W]` (not clamped).
    pub pred_x_start: Tensor<4>,
}

/// A sampling result.
#[derive(Debug, Clone)]
pub struct SampleOutput {
    /// The sample `(x + 1)/2`, `[B, 3F, H, W]`, not clamped.
    pub out: Tensor<4>,
    /// With `return_all`: every iterate, `(x + 1)/2`, `[B, steps + 1, 3F, H, W]`; index 0 is the
    /// initial noise.
    pub all: Option<Tensor<5>>,
}

impl GaussianDiffusion {
    /// `model_predictions` (`pred_v`): x0 = √ᾱ_t·x − √(1−ᾱ_t)·v and ε from x0. With guidance
    /// weight `w > 0` the network runs a second time on `tokens·0`, `ε = (1+w)·ε_c − w·ε_u` (each ε
    /// from its own x0; `1+w` and `w` cast to f32 as torch does with Python scalars), then
    /// x0 = √(1/ᾱ_t)·x − √(1/ᾱ_t − 1)·ε.
    #[allow(clippy::too_many_arguments)]
    pub fn model_predictions<M: Denoiser + ?Sized>(
        &self,
        model: &M,
        x: Tensor<4>,
        t: &[usize],
        x_cond: Tensor<4>,
        tokens: Tensor<3>,
        guidance_weight: f64,
    ) -> Result<ModelPrediction, DiffusionError> {
        self.check_timesteps(t)?;
        let v = call_model(model, x.clone(), t, x_cond.clone(), tokens.clone())?;
        let uncond_v = if guidance_weight > 0.0 {
            Some(call_model(
                model,
                x.clone(),
                t,
                x_cond,
                tokens.mul_scalar(0.0f32),
            )?)
        } else {
            None
        };
        let x_start = self.predict_start_from_v(x.clone(), t, v)?;
        let pred_noise = self.predict_noise_from_start(x.clone(), t, x_start.clone())?;
        match uncond_v {
            None => Ok(ModelPrediction {
                pred_noise,
                pred_x_start: x_start,
            }),
            Some(uv) => {
                let ux0 = self.predict_start_from_v(x.clone(), t, uv)?;
                let u_noise = self.predict_noise_from_start(x.clone(), t, ux0)?;
                let w = guidance_weight;
                let pred_noise =
                    pred_noise.mul_scalar((1.0 + w) as f32) - u_noise.mul_scalar(w as f32);
                let pred_x_start = self.predict_start_from_noise(x, t, pred_noise.clone())?;
                Ok(ModelPrediction {
                    pred_noise,
                    pred_x_start,
                })
            }
        }
    }

    /// One ancestral step `p_sample(x, t)`: x0 from the network, **clamped to [−1, 1]**, the
    /// posterior mean `coef1·x0 + coef2·x`, plus `exp(0.5·log_var)·z` with `z` from `noise`
    /// except at t = 0. `x` `[B, C, H, W]`. Returns `(x_{t−1}, x0)`.
    #[allow(clippy::too_many_arguments)]
    pub fn p_sample<M: Denoiser + ?Sized, N: NoiseSource + ?Sized>(
        &self,
        model: &M,
        x: Tensor<4>,
        t: usize,
        x_cond: Tensor<4>,
        tokens: Tensor<3>,
        guidance_weight: f64,
        noise: &mut N,
    ) -> Result<(Tensor<4>, Tensor<4>), DiffusionError> {
        let shape = x.dims();
        let tb = vec![t; shape[0]];
        let pred =
            self.model_predictions(model, x.clone(), &tb, x_cond, tokens, guidance_weight)?;
        let x_start = pred.pred_x_start.clamp(-1.0f32, 1.0f32);
        let post = self.q_posterior(x_start.clone(), x, &tb)?;
        let img = if t > 0 {
            let z = noise.normal(shape, &post.mean.device())?;
            post.mean + post.log_variance.mul_scalar(0.5f32).exp() * z
        } else {
            post.mean
        };
        Ok((img, x_start))
    }

    /// `p_sample_loop`: x ~ N(0, I) of `shape` `[B, 3F, H, W]` (the first draw of `noise`), then
    /// [`Self::p_sample`] for t = T−1 … 0 (one draw per step with t > 0). Returns `(x + 1)/2`.
    #[allow(clippy::too_many_arguments)]
    pub fn p_sample_loop<M: Denoiser + ?Sized, N: NoiseSource + ?Sized>(
        &self,
        model: &M,
        shape: [usize; 4],
        x_cond: Tensor<4>,
        tokens: Tensor<3>,
        guidance_weight: f64,
        noise: &mut N,
        return_all: bool,
    ) -> Result<SampleOutput, DiffusionError> {
        let device = x_cond.device();
        let mut img = noise.normal(shape, &device)?;
        let mut all = return_all.then(|| vec![img.clone()]);
        for t in (0..self.timesteps()).rev() {
            let (next, _) = self.p_sample(
                model,
                img,
                t,
                x_cond.clone(),
                tokens.clone(),
                guidance_weight,
                noise,
            )?;
            img = next;
            if let Some(all) = all.as_mut() {
                all.push(img.clone());
            }
        }
        Ok(Self::finish(img, all))
    }

    /// One DDIM update from `time` to `time_next` given the step's predictions (x0 not clamped):
    /// `time_next < 0` → x0; otherwise σ = η·√((1 − ᾱ_t/ᾱ_n)(1 − ᾱ_n)/(1 − ᾱ_t)),
    /// c = √(1 − ᾱ_n − σ²), `x = x0·√ᾱ_n + c·ε + σ·z` (z drawn only when σ ≠ 0). The scalars are
    /// computed in f32 from the f32 buffers, like the original's 0-dim tensors.
    pub fn ddim_step<N: NoiseSource + ?Sized>(
        &self,
        pred: ModelPrediction,
        time: usize,
        time_next: i64,
        eta: f64,
        noise: &mut N,
    ) -> Result<Tensor<4>, DiffusionError> {
        self.check_timesteps(&[time])?;
        if time_next < 0 {
            return Ok(pred.pred_x_start);
        }
        let tn = time_next as usize;
        self.check_timesteps(&[tn])?;
        let ac = &self.schedule.f32.alphas_cumprod;
        let (alpha, alpha_next) = (ac[time], ac[tn]);
        let sigma =
            eta as f32 * ((1.0 - alpha / alpha_next) * (1.0 - alpha_next) / (1.0 - alpha)).sqrt();
        let c = (1.0 - alpha_next - sigma * sigma).sqrt();
        let shape = pred.pred_x_start.dims();
        let img = pred.pred_x_start.mul_scalar(alpha_next.sqrt()) + pred.pred_noise.mul_scalar(c);
        if sigma != 0.0 {
            let z = noise.normal(shape, &img.device())?;
            Ok(img + z.mul_scalar(sigma))
        } else {
            Ok(img)
        }
    }

    /// `ddim_sample` with `sampling_timesteps` steps (pairs from [`ddim_time_pairs`]) and η =
    /// `eta`: x ~ N(0, I) of `shape` (the first draw of `noise`), then per pair
    /// [`Self::model_predictions`] and [`Self::ddim_step`]. Returns `(x + 1)/2`.
    #[allow(clippy::too_many_arguments)]
    pub fn ddim_sample<M: Denoiser + ?Sized, N: NoiseSource + ?Sized>(
        &self,
        model: &M,
        shape: [usize; 4],
        x_cond: Tensor<4>,
        tokens: Tensor<3>,
        guidance_weight: f64,
        sampling_timesteps: usize,
        eta: f64,
        noise: &mut N,
        return_all: bool,
    ) -> Result<SampleOutput, DiffusionError> {
        if sampling_timesteps == 0 || sampling_timesteps > self.timesteps() {
            return Err(DiffusionError::Config {
                key: "sampling steps (sample.steps, --steps)",
                value: sampling_timesteps.to_string(),
                reason: "must be in 1..=timesteps",
            });
        }
        let device = x_cond.device();
        let mut img = noise.normal(shape, &device)?;
        let mut all = return_all.then(|| vec![img.clone()]);
        for (time, time_next) in ddim_time_pairs(self.timesteps(), sampling_timesteps) {
            let time = time as usize;
            let tb = vec![time; shape[0]];
            let pred = self.model_predictions(
                model,
                img,
                &tb,
                x_cond.clone(),
                tokens.clone(),
                guidance_weight,
            )?;
            img = self.ddim_step(pred, time, time_next, eta, noise)?;
            if let Some(all) = all.as_mut() {
                all.push(img.clone());
            }
        }
        Ok(Self::finish(img, all))
    }

    /// The sampler [`Self::sample`] runs for `steps` steps: `ddpm` at the diffusion's timesteps, `ddim` below.
    pub fn sampler_kind(&self, steps: usize) -> &'static str {
        if steps < self.timesteps() {
            "ddim"
        } else {
            "ddpm"
        }
    }

    /// `sample` with `steps` sampling steps (the original's `sampling_timesteps`): ancestral DDPM when
    /// `steps == T`, DDIM (η from the config) below. `x_cond` `[B, 3, H, W]`, `tokens` `[B, L, D]`, `shape`
    /// `[B, 3F, H, W]`.
    #[allow(clippy::too_many_arguments)]
    pub fn sample<M: Denoiser + ?Sized, N: NoiseSource + ?Sized>(
        &self,
        model: &M,
        shape: [usize; 4],
        x_cond: Tensor<4>,
        tokens: Tensor<3>,
        guidance_weight: f64,
        steps: usize,
        noise: &mut N,
        return_all: bool,
    ) -> Result<SampleOutput, DiffusionError> {
        let s = steps;
        if s < self.timesteps() {
            let eta = self.config().ddim_eta;
            self.ddim_sample(
                model,
                shape,
                x_cond,
                tokens,
                guidance_weight,
                s,
                eta,
                noise,
                return_all,
            )
        } else {
            self.p_sample_loop(
                model,
                shape,
                x_cond,
                tokens,
                guidance_weight,
                noise,
                return_all,
            )
        }
    }

    fn finish(img: Tensor<4>, all: Option<Vec<Tensor<4>>>) -> SampleOutput {
        SampleOutput {
            out: Self::unnormalize(img),
            all: all.map(|v| Self::unnormalize(Tensor::stack(v, 1))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::diffusion::{DiffusionConfig, StoredNoise};
    use burn::tensor::Device;

    /// η > 0 (not covered by the fixtures, which use η = 0): one draw per step with
    /// `time_next ≥ 0`, σ = η·√((1 − ᾱ_t/ᾱ_n)(1 − ᾱ_n)/(1 − ᾱ_t)), c = √(1 − ᾱ_n − σ²),
    /// `x = √ᾱ_n·x0 + c·ε + σ·z`, computed here by hand in f32.
    #[test]
    fn ddim_eta_draws_and_formula() {
        let dev = Device::flex();
        let d = GaussianDiffusion::new(DiffusionConfig::default()).unwrap();
        let x0 = Tensor::<4>::full([1, 3, 1, 1], 0.5, &dev);
        let eps = Tensor::<4>::full([1, 3, 1, 1], -0.25, &dev);
        let z = Tensor::<4>::full([1, 3, 1, 1], 2.0, &dev);
        let pred = ModelPrediction {
            pred_noise: eps,
            pred_x_start: x0,
        };
        let mut noise = StoredNoise::new(vec![z]);
        let out = d.ddim_step(pred.clone(), 65, 32, 1.0, &mut noise).unwrap();
        assert_eq!(noise.used(), 1);
        let ac = &d.schedule().f32.alphas_cumprod;
        let (a, an) = (ac[65], ac[32]);
        let sigma = ((1.0 - a / an) * (1.0 - an) / (1.0 - a)).sqrt();
        let c = (1.0 - an - sigma * sigma).sqrt();
        let want = 0.5 * an.sqrt() + c * -0.25 + sigma * 2.0;
        let got = out.into_data().try_into_vec_as::<f32>().unwrap();
        assert!(
            got.iter().all(|g| (g - want).abs() < 1e-6),
            "{got:?} vs {want}"
        );
        // The last step returns x0 and draws nothing.
        let mut none = StoredNoise::new(vec![]);
        let last = d.ddim_step(pred, 32, -1, 1.0, &mut none).unwrap();
        assert_eq!(none.used(), 0);
        assert_eq!(
            last.into_data().try_into_vec_as::<f32>().unwrap(),
            vec![0.5; 3]
        );
    }
}
