//! A whole training step (forward, backward, clip, Adam) of a small model at 1, 2 and 3 threads.
//!
//! From 2 threads the batch is split over replicas ([`avdc_train::parallel`]) and the fused kernels run block
//! by block in parallel; the mathematics is the same, only the order of float sums differs. So:
//! - at one thread count, two runs give the same bits (loss, gradient norm, every updated parameter), which
//!   is what an exact resume rests on;
//! - across thread counts, the loss agrees to 1e-5 relative, the gradient norm to 1e-4 relative and each
//!   gradient element to 1e-4 of the largest gradient magnitude of the model (the golden train-step
//!   tolerance; per tensor it would not do: a bias added just before a GroupNorm has a gradient that is zero
//!   in exact arithmetic, so its ~1e-10 values are rounding noise with no relative accuracy). The updated
//!   parameters are not compared across thread counts: a first Adam step moves each one by
//!   `lr·g/(|g| + eps)`, so a gradient element near `eps` in size moves by anything up to `lr` when its
//!   last bits change.

use std::collections::BTreeMap;

use avdc_train::diffusion::{DiffusionRng, GaussianDiffusion};
use avdc_train::model::AvdcUnet;
use avdc_train::optim::{Adam, AdamConfig, named_grads};
use avdc_train::trainer::RunConfig;
use avdc_train::trainer::step::loss_and_grads;
use burn::tensor::{Device, Distribution, Tensor};

struct Outcome {
    loss: f32,
    grad_norm: f32,
    replicas: usize,
    params: BTreeMap<String, Vec<f32>>,
    grads: BTreeMap<String, Vec<f32>>,
    /// Some parameter differs from its initial value.
    moved: bool,
}

fn config() -> RunConfig {
    let sets = avdc_train::trainer::config::table::overrides(&[
        "model.model_channels=32",
        "model.channel_mult=[1,2]",
        "model.attention_resolutions=[2]",
        "text.width=32",
    ])
    .expect("overrides");
    RunConfig::load(
        &avdc_testdata::repo_root().join("configs/tiny-cpu.toml"),
        &sets,
    )
    .expect("config")
}

/// One step at batch `b` in a pool of `threads`, from the same model, data and RNG every time.
fn step(cfg: &RunConfig, b: usize, threads: usize) -> Outcome {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    pool.install(|| {
        let device = Device::flex();
        device.seed(11);
        let ad = device.clone().autodiff();
        let m = &cfg.unet(cfg.text.token_width().expect("width"));
        let (h, w) = (m.image_size[0], m.image_size[1]);
        let f = m.future_frames();
        let model = AvdcUnet::new(m, &ad, 3).expect("model");
        let initial = model.export_tensors().expect("export");
        let diffusion = GaussianDiffusion::new(cfg.diffusion.clone()).expect("diffusion");
        let x = Tensor::<4>::random([b, 3 * f, h, w], Distribution::Uniform(0.0, 1.0), &ad);
        let xc = Tensor::<4>::random([b, 3, h, w], Distribution::Uniform(0.0, 1.0), &ad);
        let tokens = Tensor::<3>::random(
            [b, 7, m.task_token_channels],
            Distribution::Normal(0.0, 1.0),
            &ad,
        );
        let mut rng = DiffusionRng::new(5);
        let part =
            loss_and_grads(&model, &diffusion, x, xc, tokens, &mut rng, 1, &[]).expect("step");
        let grads = named_grads(&model, &part.grads)
            .expect("grads")
            .into_iter()
            .map(|(k, t)| (k, t.data))
            .collect();
        let mut adam = Adam::new(AdamConfig {
            lr: 3e-4,
            ..AdamConfig::default()
        });
        let (model, report) = adam.clip_and_step(model, part.grads).expect("adam");
        let params: BTreeMap<String, Vec<f32>> = model
            .export_tensors()
            .expect("export")
            .into_iter()
            .map(|(k, t)| (k, t.data))
            .collect();
        let moved = params.iter().any(|(k, v)| *v != initial[k].data);
        Outcome {
            loss: part.loss,
            grad_norm: report.total_norm,
            replicas: part.replicas,
            params,
            grads,
            moved,
        }
    })
}

#[test]
fn a_training_step_agrees_at_one_two_and_three_threads() {
    let cfg = config();
    let b = 4;
    let one = step(&cfg, b, 1);
    assert_eq!(one.replicas, 1);
    for threads in [2, 3] {
        let got = step(&cfg, b, threads);
        assert_eq!(
            got.replicas,
            threads.min(b),
            "replicas at {threads} threads"
        );
        let again = step(&cfg, b, threads);
        assert_eq!(
            got.loss.to_bits(),
            again.loss.to_bits(),
            "loss twice at {threads}"
        );
        assert_eq!(
            got.grad_norm.to_bits(),
            again.grad_norm.to_bits(),
            "grad norm twice at {threads}"
        );
        assert!(
            got.params == again.params,
            "parameters twice at {threads} threads"
        );
        let rel = |a: f32, b: f32| ((a - b) / b.abs().max(1e-12)).abs();
        assert!(
            rel(got.loss, one.loss) < 1e-5,
            "loss {} at {threads} threads vs {} at 1",
            got.loss,
            one.loss
        );
        assert!(
            rel(got.grad_norm, one.grad_norm) < 1e-4,
            "grad norm {} at {threads} threads vs {} at 1",
            got.grad_norm,
            one.grad_norm
        );
        assert_eq!(got.grads.len(), one.grads.len());
        let scale = one
            .grads
            .values()
            .flatten()
            .fold(0.0f32, |a, v| a.max(v.abs()));
        assert!(scale > 0.0, "all gradients zero");
        for (name, g1) in &one.grads {
            let g = &got.grads[name];
            let worst = g
                .iter()
                .zip(g1)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(
                worst <= 1e-4 * scale,
                "{name}: gradient off by {worst} (largest |g| {scale}) at {threads} threads"
            );
        }
    }
    // The step moved the parameters (the comparisons above are not of untouched weights).
    assert!(one.moved, "Adam changed no parameter");
}
