//! Generating videos from first frames and texts: shared by milestones, `avdc-eval` and `avdc-sample`.

use avdc_text::TextEmbedder;
use burn::tensor::{Device, Tensor, TensorData};

use crate::denoise::CachingDenoiser;
use crate::diffusion::{DiffusionRng, GaussianDiffusion};
use crate::model::AvdcUnet;
use crate::trainer::TrainError;

/// Samples `[B, 3F, H, W]` videos in [0, 1] (clipped) for the first frames `x_cond` (`[B, 3, H, W]` values in
/// [0, 1], host layout) and `texts`: DDIM with `steps` steps when `steps < T`, ancestral DDPM when `steps == T`,
/// classifier-free guidance `guidance` (0 = off), noise from `seed`.
#[allow(clippy::too_many_arguments)]
pub fn generate(
    model: &AvdcUnet,
    diffusion: &GaussianDiffusion,
    embedder: &mut TextEmbedder,
    x_cond: &[f32],
    cond_shape: [usize; 4],
    texts: &[String],
    frames: usize,
    steps: usize,
    guidance: f64,
    seed: u64,
    device: &Device,
) -> Result<Vec<f32>, TrainError> {
    let [b, _, h, w] = cond_shape;
    let xc = Tensor::<4>::from_data(TensorData::new(x_cond.to_vec(), cond_shape), device);
    let tokens = embedder.embed_tensor(texts, device)?;
    let mut rng = DiffusionRng::new(seed);
    let shape = [b, 3 * frames, h, w];
    // The text conditioning is computed once, not at every denoising step (same result); the batch is split
    // over replicas, one per thread (`crate::parallel`).
    let model = &crate::parallel::BatchSplit::new(b, device, || CachingDenoiser::new(model));
    let out = diffusion.sample(model, shape, xc, tokens, guidance, steps, &mut rng, false)?;
    let v = out
        .out
        .clamp(0.0, 1.0)
        .into_data()
        .try_into_vec::<f32>()
        .map_err(|e| TrainError::Backend(format!("{e:?}")))?;
    Ok(v)
}
