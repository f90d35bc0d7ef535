//! Generating videos from first frames and texts: shared by milestones, `avdc-eval` and `avdc-sample`.

use avdc_text::TextEmbedder;
use burn::tensor::{Device, Tensor, TensorData};

use super::CachedText;
use super::TrainError;
use crate::diffusion::{DiffusionRng, GaussianDiffusion};
use crate::model::AvdcUnet;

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
    let model = &crate::parallel::BatchSplit::new(b, || CachedText::new(model));
    let out = if steps >= diffusion.timesteps() {
        diffusion.p_sample_loop(model, shape, xc, tokens, guidance, &mut rng, false)?
    } else {
        let eta = diffusion.config().ddim_eta;
        diffusion.ddim_sample(
            model, shape, xc, tokens, guidance, steps, eta, &mut rng, false,
        )?
    };
    let v = out
        .out
        .clamp(0.0, 1.0)
        .into_data()
        .try_into_vec::<f32>()
        .map_err(|e| TrainError::Backend(format!("{e:?}")))?;
    Ok(v)
}

/// Mean squared error, in [0, 1] pixel units, between the last frame of each predicted video and of each
/// ground-truth video (`[B, 3F, H, W]` host layout): the paper's appendix-E metric. Returns one value per video.
pub fn last_frame_mse(pred: &[f32], truth: &[f32], shape: [usize; 4]) -> Vec<f64> {
    let [b, c, h, w] = shape;
    let frame = 3 * h * w;
    let per = c * h * w;
    (0..b)
        .map(|i| {
            let start = i * per + per - frame;
            let p = &pred[start..start + frame];
            let t = &truth[start..start + frame];
            p.iter()
                .zip(t)
                .map(|(a, b)| {
                    let d = (*a as f64).clamp(0.0, 1.0) - *b as f64;
                    d * d
                })
                .sum::<f64>()
                / frame as f64
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn last_frame_mse_uses_only_the_last_frame() {
        // B=1, F=2, 1x1 pixels: frame 0 differs wildly, frame 1 differs by 0.1 in every channel.
        let truth = [0.0, 0.0, 0.0, 0.5, 0.5, 0.5];
        let pred = [1.0, 1.0, 1.0, 0.6, 0.4, 0.6];
        let m = last_frame_mse(&pred, &truth, [1, 6, 1, 1]);
        // f32 inputs widened to f64: 0.6f32 is 0.6000000238..., so the tolerance is f32-sized.
        assert!((m[0] - 0.01).abs() < 1e-6, "{m:?}");
    }
}
