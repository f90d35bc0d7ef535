//! One training step's loss and gradients, the batch split over replicas ([`crate::parallel`]).
//!
//! The trainer and `avdc-train bench` both call [`loss_and_grads`], so the benchmark times the code that
//! trains. With one replica (one thread, or a batch of one) it is exactly the original's step: draws,
//! `p_losses`, `loss / grad_accum`, one backward. With more, the same draws are made for the whole batch
//! first and each replica differentiates its slice's share of the loss.
//!
//! Data parallel (`--devices`): one replica per device, each on an equal slice. The draws are still made for
//! the whole batch, from the run's one RNG, before the split, so they do not depend on the device count: the
//! N-device step computes the 1-device step's loss, up to the order of the float sums. Each replica is the
//! step's model forked to its device (so every replica has the same weights by construction: the one model
//! the optimizer updates, copied out at each step); its inputs and noise are moved there, and its gradients
//! come back to the first device, where [`sum_grads`] adds them in device order before the one clipped Adam
//! step. Per step and extra device that moves the parameters out and the gradients back, 2 × 4 bytes per
//! parameter; nothing of it overlaps the backward passes.

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};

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
/// come from `rng` in the original's order (CFG mask, timesteps, noise) whatever the split. `devices` are the
/// data-parallel replicas' devices (without autodiff; `b` a multiple of their count), empty or one for the
/// model's own device, whose batch is split over the calling pool's threads.
#[allow(clippy::too_many_arguments)]
pub fn loss_and_grads(
    model: &AvdcUnet,
    diffusion: &GaussianDiffusion,
    x: Tensor<4>,
    x_cond: Tensor<4>,
    tokens: Tensor<3>,
    rng: &mut DiffusionRng,
    accum: usize,
    devices: &[Device],
) -> Result<StepGrads, TrainError> {
    let shape = x.dims();
    let b = shape[0];
    let parallel = devices.len() > 1;
    let split = if parallel {
        Split::over_devices(b, devices.len())
    } else {
        Split::for_batch(b, &x.device())
    };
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
    let parts = split.run(|i, r| -> Result<(f32, GradientsParams), TrainError> {
        let n = r.len();
        let (replica, device) = if parallel {
            let device = devices[i].clone().autodiff();
            (fresh_leaves(model.clone().fork(&device)), device)
        } else {
            (fresh_leaves(model.clone()), device.clone())
        };
        let noise = Tensor::<4>::from_data(
            TensorData::new(
                noise[r.start * per..r.end * per].to_vec(),
                [n, shape[1], shape[2], shape[3]],
            ),
            &device,
        );
        let slice = |t: &Tensor<4>| t.clone().narrow(0, r.start, n).to_device(&device);
        let losses = diffusion.p_losses(
            &replica,
            slice(&x_start),
            slice(&x_cond),
            tokens.clone().narrow(0, r.start, n).to_device(&device),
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
