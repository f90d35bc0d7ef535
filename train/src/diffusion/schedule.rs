//! The cosine noise schedule and the 13 buffers `GoalGaussianDiffusion` registers.
//!
//! Follows `flowdiffusion/goal_diffusion.py` (`cosine_beta_schedule`, lines 310-320, and the buffer
//! registration in `GoalGaussianDiffusion.__init__`, lines 339-420) and Nichol & Dhariwal (2021),
//! "Improved DDPM", §3.2. Why f64: the original computes every buffer in float64 and casts each one
//! to float32 only when it registers it, so doing the same here reproduces its buffers bit for bit
//! (`schedule.safetensors` in the golden folder), which in turn makes every sampling step match.

/// The names of the registered buffers, in registration order. AVDC checkpoints store them as
/// `ckpt['model'][name]` and `ckpt['ema']['ema_model.' + name]`.
pub const BUFFER_NAMES: [&str; 13] = [
    "betas",
    "alphas_cumprod",
    "alphas_cumprod_prev",
    "sqrt_alphas_cumprod",
    "sqrt_one_minus_alphas_cumprod",
    "log_one_minus_alphas_cumprod",
    "sqrt_recip_alphas_cumprod",
    "sqrt_recipm1_alphas_cumprod",
    "posterior_variance",
    "posterior_log_variance_clipped",
    "posterior_mean_coef1",
    "posterior_mean_coef2",
    "loss_weight",
];

/// The cosine schedule's offset `s` (`cosine_beta_schedule(timesteps, s = 0.008)`).
pub const COSINE_S: f64 = 0.008;
/// The clip applied to β (`torch.clip(betas, 0, 0.999)`).
pub const MAX_BETA: f64 = 0.999;

/// All schedule buffers of one element type, one value per timestep.
#[derive(Debug, Clone, PartialEq)]
pub struct ScheduleBuffers<T> {
    /// β_t.
    pub betas: Vec<T>,
    /// ᾱ_t = ∏_{i≤t} (1 − β_i).
    pub alphas_cumprod: Vec<T>,
    /// ᾱ_{t−1}, with ᾱ_{−1} = 1.
    pub alphas_cumprod_prev: Vec<T>,
    /// √ᾱ_t.
    pub sqrt_alphas_cumprod: Vec<T>,
    /// √(1 − ᾱ_t).
    pub sqrt_one_minus_alphas_cumprod: Vec<T>,
    /// ln(1 − ᾱ_t).
    pub log_one_minus_alphas_cumprod: Vec<T>,
    /// √(1/ᾱ_t).
    pub sqrt_recip_alphas_cumprod: Vec<T>,
    /// √(1/ᾱ_t − 1).
    pub sqrt_recipm1_alphas_cumprod: Vec<T>,
    /// β_t (1 − ᾱ_{t−1}) / (1 − ᾱ_t); 0 at t = 0.
    pub posterior_variance: Vec<T>,
    /// ln(max(posterior_variance, 1e-20)).
    pub posterior_log_variance_clipped: Vec<T>,
    /// β_t √ᾱ_{t−1} / (1 − ᾱ_t).
    pub posterior_mean_coef1: Vec<T>,
    /// (1 − ᾱ_{t−1}) √α_t / (1 − ᾱ_t).
    pub posterior_mean_coef2: Vec<T>,
    /// The min-SNR-γ weight for the v objective: min(SNR_t, γ) / (SNR_t + 1).
    pub loss_weight: Vec<T>,
}

impl<T> ScheduleBuffers<T> {
    /// The buffers with their original names, in registration order ([`BUFFER_NAMES`]).
    pub fn named(&self) -> [(&'static str, &[T]); 13] {
        [
            (BUFFER_NAMES[0], &self.betas),
            (BUFFER_NAMES[1], &self.alphas_cumprod),
            (BUFFER_NAMES[2], &self.alphas_cumprod_prev),
            (BUFFER_NAMES[3], &self.sqrt_alphas_cumprod),
            (BUFFER_NAMES[4], &self.sqrt_one_minus_alphas_cumprod),
            (BUFFER_NAMES[5], &self.log_one_minus_alphas_cumprod),
            (BUFFER_NAMES[6], &self.sqrt_recip_alphas_cumprod),
            (BUFFER_NAMES[7], &self.sqrt_recipm1_alphas_cumprod),
            (BUFFER_NAMES[8], &self.posterior_variance),
            (BUFFER_NAMES[9], &self.posterior_log_variance_clipped),
            (BUFFER_NAMES[10], &self.posterior_mean_coef1),
            (BUFFER_NAMES[11], &self.posterior_mean_coef2),
            (BUFFER_NAMES[12], &self.loss_weight),
        ]
    }

    /// The buffer called `name` (one of [`BUFFER_NAMES`]), if any.
    pub fn get(&self, name: &str) -> Option<&[T]> {
        self.named()
            .into_iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| v)
    }

    /// Number of diffusion timesteps.
    pub fn len(&self) -> usize {
        self.betas.len()
    }

    /// True for a schedule with no timestep (never produced by [`Schedule::cosine`]).
    pub fn is_empty(&self) -> bool {
        self.betas.is_empty()
    }
}

/// The noise schedule: the f64 values the original computes and their f32 casts it registers.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    /// The buffers before the cast (what `schedule_f64.safetensors` holds).
    pub f64: ScheduleBuffers<f64>,
    /// The registered float32 buffers (what `schedule.safetensors` and AVDC checkpoints hold).
    pub f32: ScheduleBuffers<f32>,
    /// The min-SNR clip γ the loss weight was built with.
    pub min_snr_gamma: f64,
}

/// The cosine β schedule of `timesteps` steps, in float64 (`cosine_beta_schedule`):
/// `t_j = j/T`, `f = cos(((t + s)/(1 + s))·π·0.5)²`, `ᾱ = f/f[0]`,
/// `β_j = clip(1 − ᾱ_{j+1}/ᾱ_j, 0, 0.999)`.
pub fn cosine_betas(timesteps: usize) -> Vec<f64> {
    let steps = timesteps + 1;
    // torch.linspace(0, T, T + 1, dtype=float64) / T: the step is T/T = 1 exactly, so every
    // point is the exact integer j.
    let abar: Vec<f64> = (0..steps)
        .map(|j| {
            let t = j as f64 / timesteps as f64;
            let c = (((t + COSINE_S) / (1.0 + COSINE_S)) * std::f64::consts::PI * 0.5).cos();
            c * c
        })
        .collect();
    let f0 = abar[0];
    let abar: Vec<f64> = abar.iter().map(|a| a / f0).collect();
    abar.windows(2)
        .map(|w| (1.0 - w[1] / w[0]).clamp(0.0, MAX_BETA))
        .collect()
}

impl Schedule {
    /// AVDC's schedule: cosine betas over `timesteps` steps (100 in every AVDC config), the
    /// derived buffers in f64, then cast to f32; `min_snr_gamma` is 5 in AVDC.
    pub fn cosine(timesteps: usize, min_snr_gamma: f64) -> Self {
        Self::from_betas(&cosine_betas(timesteps.max(1)), min_snr_gamma)
    }

    /// Derives every buffer from β in f64 exactly as `GoalGaussianDiffusion.__init__` does
    /// (objective `pred_v`, `min_snr_loss_weight=True`), then casts each to f32.
    pub fn from_betas(betas: &[f64], min_snr_gamma: f64) -> Self {
        let n = betas.len();
        let alphas: Vec<f64> = betas.iter().map(|b| 1.0 - b).collect();
        let mut ac = Vec::with_capacity(n);
        let mut prod = 1.0f64;
        for a in &alphas {
            prod *= a; // torch.cumprod: sequential product
            ac.push(prod);
        }
        let mut ac_prev = Vec::with_capacity(n);
        ac_prev.push(1.0);
        ac_prev.extend_from_slice(&ac[..n.saturating_sub(1)]);
        let map = |f: &dyn Fn(usize) -> f64| -> Vec<f64> { (0..n).map(f).collect() };
        let posterior_variance = map(&|i| betas[i] * (1.0 - ac_prev[i]) / (1.0 - ac[i]));
        let b = ScheduleBuffers {
            betas: betas.to_vec(),
            sqrt_alphas_cumprod: map(&|i| ac[i].sqrt()),
            sqrt_one_minus_alphas_cumprod: map(&|i| (1.0 - ac[i]).sqrt()),
            log_one_minus_alphas_cumprod: map(&|i| (1.0 - ac[i]).ln()),
            sqrt_recip_alphas_cumprod: map(&|i| (1.0 / ac[i]).sqrt()),
            sqrt_recipm1_alphas_cumprod: map(&|i| (1.0 / ac[i] - 1.0).sqrt()),
            posterior_log_variance_clipped: posterior_variance
                .iter()
                .map(|v| v.max(1e-20).ln())
                .collect(),
            posterior_mean_coef1: map(&|i| betas[i] * ac_prev[i].sqrt() / (1.0 - ac[i])),
            posterior_mean_coef2: map(&|i| (1.0 - ac_prev[i]) * alphas[i].sqrt() / (1.0 - ac[i])),
            loss_weight: map(&|i| {
                let snr = ac[i] / (1.0 - ac[i]);
                snr.min(min_snr_gamma) / (snr + 1.0)
            }),
            posterior_variance,
            alphas_cumprod: ac,
            alphas_cumprod_prev: ac_prev,
        };
        let cast = |v: &Vec<f64>| -> Vec<f32> { v.iter().map(|x| *x as f32).collect() };
        let f32 = ScheduleBuffers {
            betas: cast(&b.betas),
            alphas_cumprod: cast(&b.alphas_cumprod),
            alphas_cumprod_prev: cast(&b.alphas_cumprod_prev),
            sqrt_alphas_cumprod: cast(&b.sqrt_alphas_cumprod),
            sqrt_one_minus_alphas_cumprod: cast(&b.sqrt_one_minus_alphas_cumprod),
            log_one_minus_alphas_cumprod: cast(&b.log_one_minus_alphas_cumprod),
            sqrt_recip_alphas_cumprod: cast(&b.sqrt_recip_alphas_cumprod),
            sqrt_recipm1_alphas_cumprod: cast(&b.sqrt_recipm1_alphas_cumprod),
            posterior_variance: cast(&b.posterior_variance),
            posterior_log_variance_clipped: cast(&b.posterior_log_variance_clipped),
            posterior_mean_coef1: cast(&b.posterior_mean_coef1),
            posterior_mean_coef2: cast(&b.posterior_mean_coef2),
            loss_weight: cast(&b.loss_weight),
        };
        Self {
            f64: b,
            f32,
            min_snr_gamma,
        }
    }

    /// Number of diffusion timesteps T.
    pub fn timesteps(&self) -> usize {
        self.f32.len()
    }
}

/// DDIM `(time, time_next)` pairs exactly as `ddim_sample` builds them:
/// `torch.linspace(-1, T-1, S+1)` in float32, `.int()` (truncation toward zero), reversed, then
/// consecutive pairs. `time_next = -1` means "return x0". For T=100: S=10 gives
/// (99,89), …, (9,−1); S=99 skips 98 (99, 97, 96, …).
pub fn ddim_time_pairs(total_timesteps: usize, sampling_timesteps: usize) -> Vec<(i64, i64)> {
    let steps = sampling_timesteps + 1;
    let start = -1.0f32;
    let end = total_timesteps as f32 - 1.0;
    // ATen's CPU linspace kernel: step = (end - start)/(steps - 1) in the output type, the first
    // half counted from `start`, the second half from `end`.
    let step = (end - start) / (steps.saturating_sub(1).max(1)) as f32;
    let halfway = steps / 2;
    let mut times: Vec<i64> = (0..steps)
        .map(|i| {
            let v = if steps == 1 {
                start
            } else if i < halfway {
                start + step * i as f32
            } else {
                end - step * (steps - i - 1) as f32
            };
            v.trunc() as i64
        })
        .collect();
    times.reverse();
    times.windows(2).map(|w| (w[0], w[1])).collect()
}
