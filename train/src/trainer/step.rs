//! One training step's loss and gradients, the batch split over replicas ([`crate::parallel`]).
//!
//! The trainer and `avdc-train bench` both call [`loss_and_grads`], so the benchmark times the code that
//! trains. With one replica (one thread, or a batch of one) it is exactly the original's step: draws,
//! `p_losses`, `loss / grad_accum`, one backward. With more, the same draws are made for the whole batch
//! first and each replica differentiates its slice's share of the loss.

use burn::optim::GradientsParams;
use burn::tensor::{Tensor, TensorData};

use super::TrainError;
use crate::diffusion::{DiffusionError, DiffusionRng, GaussianDiffusion, apply_cfg_drop};
use crate::model::AvdcUnet;
use crate::optim::backward;
use crate::parallel::{Split, fresh_leaves, sum_grads};

/// What one (micro-)batch contributed.
pub struct StepGrads {
    /// The loss of the batch divided by `accum` (the share of the step's loss).
    pub loss: f32,
    /// Gradients of that share.
    pub grads: GradientsParams,
    /// Replicas the batch was split over.
    pub replicas: usize,
}

fn scalar(t: &Tensor<1>) -> f32 {
    t.clone()
        .into_data()
        .try_into_vec::<f32>()
        .ok()
        .and_then(|v| v.first().copied())
        .unwrap_or(f32::NAN)
}

/// The loss of `x` (`[B, 3F, H, W]` in [0, 1]) given first frames `x_cond` `[B, 3, H, W]` and text `tokens`
/// `[B, L, D]`, divided by `accum`, and its gradients with respect to `model`'s parameters. The random draws
/// come from `rng` in the original's order (CFG mask, timesteps, noise) whatever the split.
pub fn loss_and_grads(
    model: &AvdcUnet,
    diffusion: &GaussianDiffusion,
    x: Tensor<4>,
    x_cond: Tensor<4>,
    tokens: Tensor<3>,
    rng: &mut DiffusionRng,
    accum: usize,
) -> Result<StepGrads, TrainError> {
    let shape = x.dims();
    let b = shape[0];
    let split = Split::for_batch(b);
    if split.replicas() == 1 {
        let losses = diffusion.training_loss(model, x, x_cond, tokens, rng)?;
        let l = losses.loss / (accum as f32);
        let loss = scalar(&l);
        let grads = backward(&l, model);
        return Ok(StepGrads {
            loss,
            grads,
            replicas: 1,
        });
    }
    // The draws of `training_loss`, in its order, for the whole batch.
    let keep = rng.cfg_keep_mask(b, diffusion.config().cond_drop_prob);
    let tokens = apply_cfg_drop(tokens, &keep).map_err(DiffusionError::from)?;
    let t = rng.timesteps(b, diffusion.timesteps());
    let per: usize = shape[1..].iter().product();
    let noise = rng.normal_vec(b * per);
    let x_start = GaussianDiffusion::normalize(x);
    let device = x_start.device();
    let parts = split.run(|_, r| -> Result<(f32, GradientsParams), TrainError> {
        let n = r.len();
        let replica = fresh_leaves(model.clone());
        let noise = Tensor::<4>::from_data(
            TensorData::new(
                noise[r.start * per..r.end * per].to_vec(),
                [n, shape[1], shape[2], shape[3]],
            ),
            &device,
        );
        let losses = diffusion.p_losses(
            &replica,
            x_start.clone().narrow(0, r.start, n),
            x_cond.clone().narrow(0, r.start, n),
            tokens.clone().narrow(0, r.start, n),
            &t[r.clone()],
            noise,
        )?;
        let l = losses.loss.mul_scalar(n as f32 / (b * accum) as f32);
        let loss = scalar(&l);
        Ok((loss, backward(&l, &replica)))
    });
    let mut loss = 0.0f32;
    let mut grads = Vec::with_capacity(parts.len());
    for p in parts {
        let (l, g) = p?;
        loss += l;
        grads.push(g);
    }
    Ok(StepGrads {
        loss,
        grads: sum_grads(model, grads),
        replicas: split.replicas(),
    })
}
