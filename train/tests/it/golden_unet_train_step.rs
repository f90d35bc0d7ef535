//! The training step of AVDC on the unet-tiny fixture (`$AVDC_GOLDEN_DIR/unet-tiny`, README
//! "train_step.safetensors"): `p_losses` with the stored t / noise (keep-mask 1, no CFG drop), the
//! gradients of the named parameters, the global grad-norm clip and two torch Adam steps.
//!
//! Reference (README):
//! ```python
//! x_start = 2*x_video - 1; x_noisy = sqrt_ac[t]*x_start + sqrt_1m_ac[t]*noise
//! model_out = net(cat([x_noisy, x_cond]), t, tokens); v_target = sqrt_ac[t]*noise - sqrt_1m_ac[t]*x_start
//! loss_mean = mean((model_out - v_target)**2 * loss_weight[t])          # p_losses
//! loss_mean.backward(); grad_norm = clip_grad_norm_(params, 1.0)        # grad_clipped = grad*clip_coef
//! torch.optim.Adam(params, lr=1e-4, betas=(0.9, 0.99), eps=1e-8).step()  # adam1.* (meta.json adam)
//! zero_grad(); same batch again → loss_mean_step2, grad_norm_step2, adam2.*
//! ```
//! The parameter names, their count and the Adam settings are meta.json `grad_names`, `param_shapes`,
//! `adam`; T comes from `unet_fixture::diffusion_config`.
//! Tolerances (README): model output abs 1e-4·max(1, max|want|); loss rel 1e-5; grads 1e-4 of
//! max |grad|; Adam parameters abs 1e-6.

use crate::diffusion_fixtures;
use crate::unet_fixture;

use std::collections::BTreeMap;

use avdc_train::diffusion::{GaussianDiffusion, apply_cfg_drop};
use avdc_train::model::HostTensor;
use avdc_train::optim::{Adam, backward, clip_grad_norm, named_grads};
use diffusion_fixtures::{Fixture, assert_close, assert_rel, vals};

/// Max abs error ≤ 1e-4·max|want| (the README's grad tolerance).
fn assert_grad(name: &str, got: &HostTensor, want: &[f32], want_shape: &[usize]) {
    assert_eq!(got.shape, want_shape, "{name}: shape");
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    let err = diffusion_fixtures::max_abs(name, &got.data, want);
    eprintln!(
        "{name}: max abs err {err:e}, max |grad| {scale:e}, ratio {:e}",
        err / scale
    );
    assert!(
        err <= crate::test_device::tol(1e-4) * scale,
        "{name}: max abs err {err:e} > {:e} · {scale:e}",
        crate::test_device::tol(1e-4)
    );
}

/// README: "Adam parameters: abs 1e-6 on values ~0.1 (updates are 1e-4)" and "the elements with
/// |g| ≲ 1e-6 flip or shrink their ≈lr-sized update" — at step 1 the update is
/// `−lr·g/(|g| + ε)` with ε = 1e-8, so for those elements it follows the f32 rounding of a gradient
/// that is itself 1e-5 of max |grad|. So: abs 1e-6 where the reference clipped grad has
/// |g| ≥ 1e-6; elsewhere the difference is bounded by the update size (≤ 1.5·lr per step), and such
/// elements must be rare (< 5 %). The optimizer arithmetic alone is checked to 1e-6 everywhere by
/// `golden_unet_adam_step_on_stored_grads`.
fn assert_adam_params(
    key: &str,
    got: &[f32],
    want: &[f32],
    grad_ref: &[f32],
    step: usize,
    lr: f32,
) {
    assert_eq!(got.len(), want.len(), "{key}: length");
    let (mut worst, mut tiny, mut worst_tiny) = (0f32, 0usize, 0f32);
    for i in 0..got.len() {
        let e = (got[i] - want[i]).abs();
        if grad_ref[i].abs() >= 1e-6 {
            assert!(
                e <= crate::test_device::tol(1e-6),
                "{key}[{i}]: got {}, want {} (|g| = {:e})",
                got[i],
                want[i],
                grad_ref[i].abs()
            );
            worst = worst.max(e);
        } else {
            tiny += 1;
            worst_tiny = worst_tiny.max(e);
            assert!(
                e <= 1.5 * lr * step as f32,
                "{key}[{i}]: got {}, want {} (tiny |g|)",
                got[i],
                want[i]
            );
        }
    }
    assert!(
        tiny * 20 < got.len(),
        "{key}: {tiny} of {} elements have |g| < 1e-6",
        got.len()
    );
    eprintln!(
        "{key}: max abs diff {worst:e} (|g| ≥ 1e-6); {tiny} tiny-|g| elements, max diff {worst_tiny:e}"
    );
}

fn strip(map: BTreeMap<String, HostTensor>) -> BTreeMap<String, HostTensor> {
    // Our optimizer names parameters by module path; the AvdcUnet wrapper's field is `unet`.
    map.into_iter()
        .map(|(k, v)| (k.strip_prefix("unet.").map(str::to_string).unwrap_or(k), v))
        .collect()
}

#[test]
fn golden_unet_train_step() {
    let dev = crate::test_device::device().autodiff();
    let fx = Fixture::open("unet-tiny/train_step.safetensors");
    let meta = unet_fixture::meta();
    let grad_names: Vec<String> = meta["grad_names"]
        .as_array()
        .expect("grad_names")
        .iter()
        .map(|v| v.as_str().expect("name").to_string())
        .collect();
    let num_tensors = meta["param_shapes"]
        .as_object()
        .expect("param_shapes")
        .len();
    let mut model = unet_fixture::model(&dev);
    let d = GaussianDiffusion::new(unet_fixture::diffusion_config(&meta)).unwrap();
    let adam_cfg = unet_fixture::adam_config(&meta);
    let t = fx.timesteps("t");
    let b = t.len();

    // The diffusion-side tensors (bit-level f32 ops).
    let x_start = GaussianDiffusion::normalize(fx.t("x_video", &dev));
    assert_close("x_start", &vals(x_start.clone()), fx.f32("x_start"), 1e-6);
    let x_noisy = d
        .q_sample(x_start.clone(), &t, fx.t("noise", &dev))
        .unwrap();
    assert_close("x_noisy", &vals(x_noisy.clone()), fx.f32("x_noisy"), 1e-5);
    let v_target = d
        .predict_v(x_start.clone(), &t, fx.t("noise", &dev))
        .unwrap();
    assert_close("v_target", &vals(v_target), fx.f32("v_target"), 1e-5);
    let tokens = apply_cfg_drop(fx.t("text_tokens", &dev), &vec![true; b]).unwrap();

    // Network output and loss.
    let ti = burn::tensor::Tensor::<1, burn::tensor::Int>::from_data(
        burn::tensor::TensorData::new(fx.i64("t").to_vec(), [b]),
        &dev,
    );
    let model_out = model
        .forward(x_noisy, fx.t("x_cond", &dev), ti, tokens.clone())
        .unwrap();
    let scale = fx.f32("model_out").iter().fold(1f32, |m, v| m.max(v.abs()));
    assert_close(
        "model_out",
        &vals(model_out),
        fx.f32("model_out"),
        1e-4 * scale,
    );

    let mut adam = Adam::new(adam_cfg.clone());
    for step in 1..=2 {
        let losses = d
            .p_losses(
                &model,
                x_start.clone(),
                fx.t("x_cond", &dev),
                tokens.clone(),
                &t,
                fx.t("noise", &dev),
            )
            .unwrap();
        let loss_key = if step == 1 {
            "loss_mean"
        } else {
            "loss_mean_step2"
        };
        assert_rel(loss_key, &vals(losses.loss.clone()), fx.f32(loss_key), 1e-5);
        if step == 1 {
            assert_rel(
                "loss_per_sample",
                &vals(losses.per_sample.clone()),
                fx.f32("loss_per_sample"),
                1e-5,
            );
        }

        let mut grads = backward(&losses.loss, &model);
        if step == 1 {
            let named = strip(named_grads(&model, &grads).unwrap());
            assert_eq!(named.len(), num_tensors, "every parameter has a gradient");
            for n in &grad_names {
                let key = format!("grad.{n}");
                assert_grad(&key, &named[n], fx.f32(&key), &fx.shape(&key));
            }
        }
        // clip_grad_norm_(params, 1.0): total L2 norm over all grads (205 in the shipped set);
        // coef = min(1, 1/(norm+1e-6)).
        let max_norm = adam_cfg.max_grad_norm.expect("clipping on");
        let report = clip_grad_norm(&model, &mut grads, max_norm).unwrap();
        let norm_key = if step == 1 {
            "grad_norm"
        } else {
            "grad_norm_step2"
        };
        assert_rel(norm_key, &[report.total_norm], fx.f32(norm_key), 1e-5);
        if step == 1 {
            let coef = meta["clip_coef"].as_f64().expect("clip_coef") as f32;
            assert_rel("clip_coef", &[report.clip_coef], &[coef], 1e-5);
            let named = strip(named_grads(&model, &grads).unwrap());
            for n in &grad_names {
                let key = format!("grad_clipped.{n}");
                assert_grad(&key, &named[n], fx.f32(&key), &fx.shape(&key));
            }
        }
        model = adam.step(model, &grads);
        let params = model.export_tensors().unwrap();
        for n in &grad_names {
            let key = format!("adam{step}.{n}");
            assert_eq!(params[n].shape, fx.shape(&key), "{key} shape");
            assert_adam_params(
                &key,
                &params[n].data,
                fx.f32(&key),
                fx.f32(&format!("grad_clipped.{n}")),
                step,
                adam_cfg.lr as f32,
            );
        }
    }
    // Every parameter has its torch-style state: step 2, moments of the parameter's shape.
    let state = adam.export_state().unwrap();
    assert_eq!(state.len(), num_tensors);
    assert!(state.values().all(|s| s.step == 2));
}

/// A module holding copies of the fixture's named parameters (meta.json `grad_names`; the ranks
/// differ, so one field per rank).
#[derive(burn::module::Module, Debug)]
struct Six {
    p4: Vec<burn::module::Param<burn::tensor::Tensor<4>>>,
    p3: Vec<burn::module::Param<burn::tensor::Tensor<3>>>,
    p2: Vec<burn::module::Param<burn::tensor::Tensor<2>>>,
}

/// The optimizer arithmetic alone: one torch Adam step (`m = lerp(0, g, 1−b1)`,
/// `v = (1−b2)·g²`, `p -= (lr/(1−b1))·m/(√v/√(1−b2) + eps)`, meta.json `adam`) on the stored `grad_clipped.*`
/// from the stored weights must give `adam1.*` to abs 1e-6 on every element.
#[test]
fn golden_unet_adam_step_on_stored_grads() {
    use burn::module::Param;
    use burn::optim::GradientsParams;
    use burn::tensor::{Tensor, TensorData};
    let dev = crate::test_device::device().autodiff();
    let fx = Fixture::open("unet-tiny/train_step.safetensors");
    let w = Fixture::open("unet-tiny/weights.safetensors");
    let meta = unet_fixture::meta();
    let names: Vec<String> = meta["grad_names"]
        .as_array()
        .expect("grad_names")
        .iter()
        .map(|v| v.as_str().expect("name").to_string())
        .collect();
    let mut six = Six {
        p4: vec![],
        p3: vec![],
        p2: vec![],
    };
    let mut grads = GradientsParams::new();
    let mut order = vec![];
    for n in &names {
        let g = fx.get(&format!("grad_clipped.{n}"));
        let data = |h: &diffusion_fixtures::Host| TensorData::new(h.f32.clone(), h.shape.clone());
        match g.shape.len() {
            4 => {
                let p = Param::from_tensor(Tensor::<4>::from_data(data(w.get(n)), &dev));
                grads.register(p.id, Tensor::<4>::from_data(data(g), &dev.clone().inner()));
                order.push((4, six.p4.len()));
                six.p4.push(p);
            }
            3 => {
                let p = Param::from_tensor(Tensor::<3>::from_data(data(w.get(n)), &dev));
                grads.register(p.id, Tensor::<3>::from_data(data(g), &dev.clone().inner()));
                order.push((3, six.p3.len()));
                six.p3.push(p);
            }
            2 => {
                let p = Param::from_tensor(Tensor::<2>::from_data(data(w.get(n)), &dev));
                grads.register(p.id, Tensor::<2>::from_data(data(g), &dev.clone().inner()));
                order.push((2, six.p2.len()));
                six.p2.push(p);
            }
            r => panic!("{n}: rank {r}"),
        }
    }
    let mut adam = Adam::new(unet_fixture::adam_config(&meta));
    let six = adam.step(six, &grads);
    for (n, (rank, i)) in names.iter().zip(order) {
        let got = match rank {
            4 => vals(six.p4[i].val()),
            3 => vals(six.p3[i].val()),
            _ => vals(six.p2[i].val()),
        };
        assert_close(
            &format!("adam1.{n} (stored grads)"),
            &got,
            fx.f32(&format!("adam1.{n}")),
            1e-6,
        );
    }
}
