//! Golden tests of the diffusion schedule, the DDIM time pairs and the single-tensor operations
//! against `$AVDC_GOLDEN_DIR/diffusion` (AVDC's own `GoalGaussianDiffusion`, see its README).

use crate::diffusion_fixtures;

use avdc_train::diffusion::{BUFFER_NAMES, GaussianDiffusion, ddim_time_pairs};
use diffusion_fixtures::{
    Fixture, assert_close, assert_rel, device, diffusion_config, fixture_path, vals,
};

/// The diffusion of meta.json `config` (T = `timesteps`, 100 in the shipped set).
fn diffusion() -> GaussianDiffusion {
    GaussianDiffusion::new(diffusion_config()).expect("meta.json config")
}

/// `schedule.safetensors`: the 13 registered f32 buffers, each `[T]`. AVDC computes them in f64
/// (`betas = clip(1 - abar[1:]/abar[:-1], 0, 0.999)` with `abar = f/f[0]`,
/// `f = cos(((t + 0.008)/1.008)·π/2)²`, `t = linspace(0, T, T+1)/T`, then
/// `alphas_cumprod = cumprod(1 - betas)`, …, `loss_weight = min(snr, 5)/(snr + 1)`) and casts
/// each to f32; the README states `schedule_f64[k].to(f32) == schedule[k]` bit-exactly, so we
/// require bit-exact equality.
#[test]
fn golden_diffusion_schedule_f32_bit_exact() {
    let fx = Fixture::open("diffusion/schedule.safetensors");
    let d = diffusion();
    let ours = &d.schedule().f32;
    assert_eq!(
        fx.tensors.len(),
        BUFFER_NAMES.len(),
        "{}: buffer count",
        fx.path.display()
    );
    for (name, got) in ours.named() {
        let want = fx.f32(name);
        assert_eq!(fx.shape(name), vec![d.config().timesteps], "{name} shape");
        for (i, (a, b)) in got.iter().zip(want).enumerate() {
            assert_eq!(
                a.to_bits(),
                b.to_bits(),
                "{name}[{i}]: ours {a:e}, AVDC {b:e}"
            );
        }
        // Also the suggested tolerance (rel 1e-6), trivially implied by the bit check.
        assert_rel(name, got, want, 1e-6);
    }
}

/// `schedule_f64.safetensors`: the same buffers before the cast. Same formulas in f64; libm `cos`,
/// `sqrt`, `ln` may differ from numpy/torch by an ulp, so rel 1e-12.
#[test]
fn golden_diffusion_schedule_f64() {
    let fx = Fixture::open("diffusion/schedule_f64.safetensors");
    let d = diffusion();
    for (name, got) in d.schedule().f64.named() {
        let want = fx.f64(name);
        assert_eq!(got.len(), want.len(), "{name} length");
        let mut worst = 0.0f64;
        for (i, (a, b)) in got.iter().zip(want).enumerate() {
            let rel = if a == b { 0.0 } else { (a - b).abs() / b.abs() };
            assert!(
                rel <= 1e-12,
                "{name}[{i}]: ours {a:e}, AVDC {b:e}, rel {rel:e}"
            );
            worst = worst.max(rel);
        }
        eprintln!("{name}: max rel diff {worst:e}");
    }
}

/// `ddim_pairs.safetensors` / `.json`: `torch.linspace(-1, T-1, S+1)` (f32) → `.int()` →
/// reversed → consecutive pairs `(time, time_next)`, for every S the files hold (the shipped set:
/// {3, 5, 10, 25}); the two files list the same S.
#[test]
fn golden_diffusion_ddim_pairs() {
    let fx = Fixture::open("diffusion/ddim_pairs.safetensors");
    let json: serde_json::Value = serde_json::from_slice(
        &std::fs::read(fixture_path("diffusion/ddim_pairs.json")).expect("read ddim_pairs.json"),
    )
    .expect("parse ddim_pairs.json");
    let timesteps = diffusion_config().timesteps;
    let mut checked = 0;
    for (name, host) in &fx.tensors {
        let s: usize = name
            .strip_prefix("ddim_pairs_S")
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("unexpected tensor {name}"));
        let ours: Vec<i64> = ddim_time_pairs(timesteps, s)
            .into_iter()
            .flat_map(|(a, b)| [a, b])
            .collect();
        assert_eq!(host.shape, vec![s, 2], "{name} shape");
        assert_eq!(ours, host.i64, "{name}");
        let from_json: Vec<i64> = json[s.to_string()]
            .as_array()
            .unwrap_or_else(|| panic!("ddim_pairs.json lacks S={s}"))
            .iter()
            .flat_map(|p| {
                p.as_array()
                    .expect("pair")
                    .iter()
                    .map(|v| v.as_i64().expect("int"))
            })
            .collect();
        assert_eq!(ours, from_json, "ddim_pairs.json S={s}");
        checked += 1;
    }
    assert!(checked > 0, "no pair lists in {}", fx.path.display());
    assert_eq!(
        json.as_object().expect("ddim_pairs.json object").len(),
        checked,
        "ddim_pairs.json lists the S of ddim_pairs.safetensors"
    );
    // README: "S=99 gives 99, 97, 96, ..., 0, -1 and skips 98" (same truncation rule). This is a
    // property of the rule at T = 100 (the README's T), not of the files, so T stays 100 here.
    let s99: Vec<i64> = ddim_time_pairs(100, 99).iter().map(|p| p.0).collect();
    assert_eq!(&s99[..3], &[99, 97, 96]);
    assert!(!s99.contains(&98));
    assert_eq!(ddim_time_pairs(100, 99).last(), Some(&(0, -1)));
}

/// `ops.safetensors` (its own B and `t`; shipped: B=6, t = [0, 1, 25, 26, 50, 99]); every op is fed
/// the stored inputs:
/// - `x_start = 2·x_video − 1`
/// - `x_t = sqrt_ac[t]·x_start + sqrt_1m_ac[t]·noise` (q_sample)
/// - `v_target = sqrt_ac[t]·noise − sqrt_1m_ac[t]·x_start` (predict_v)
/// - `x0_from_v = sqrt_ac[t]·x_t − sqrt_1m_ac[t]·v_model`
/// - `eps_from_x0 = (sqrt_recip_ac[t]·x_t − x0_from_v)/sqrt_recipm1_ac[t]`
/// - `x0_from_eps = sqrt_recip_ac[t]·x_t − sqrt_recipm1_ac[t]·eps_from_x0`
/// - `posterior_mean = coef1[t]·clamp(x0_from_v, −1, 1) + coef2[t]·x_t`, variance, log-variance
/// - `loss_weight_t = loss_weight[t]`; `loss_per_sample = mean_CHW((v_model − v_target)²)·w_t`;
///   `loss_mean = mean_BCHW((v_model − v_target)²·w_t)`.
///
/// Tolerance abs 1e-5 (README); the loss rel 1e-6 (f32 summation order).
#[test]
fn golden_diffusion_ops() {
    let fx = Fixture::open("diffusion/ops.safetensors");
    let dev = device();
    let d = diffusion();
    let t = fx.timesteps("t");
    let tol = 1e-5;

    let x_start = GaussianDiffusion::normalize(fx.t::<4>("x_video", &dev));
    assert_close("x_start", &vals(x_start), fx.f32("x_start"), tol);

    let xs = || fx.t::<4>("x_start", &dev);
    let noise = || fx.t::<4>("noise", &dev);
    let x_t = || fx.t::<4>("x_t", &dev);
    let got = d.q_sample(xs(), &t, noise()).unwrap();
    assert_close("x_t", &vals(got), fx.f32("x_t"), tol);
    let got = d.predict_v(xs(), &t, noise()).unwrap();
    assert_close("v_target", &vals(got), fx.f32("v_target"), tol);
    let got = d
        .predict_start_from_v(x_t(), &t, fx.t("v_model", &dev))
        .unwrap();
    assert_close("x0_from_v", &vals(got), fx.f32("x0_from_v"), tol);
    let got = d
        .predict_noise_from_start(x_t(), &t, fx.t("x0_from_v", &dev))
        .unwrap();
    assert_close("eps_from_x0", &vals(got), fx.f32("eps_from_x0"), tol);
    let got = d
        .predict_start_from_noise(x_t(), &t, fx.t("eps_from_x0", &dev))
        .unwrap();
    assert_close("x0_from_eps", &vals(got), fx.f32("x0_from_eps"), tol);

    let x0c = fx.t::<4>("x0_from_v", &dev).clamp(-1.0f32, 1.0f32);
    let post = d.q_posterior(x0c, x_t(), &t).unwrap();
    assert_close(
        "posterior_mean",
        &vals(post.mean),
        fx.f32("posterior_mean"),
        tol,
    );
    assert_close(
        "posterior_variance",
        &vals(post.variance),
        fx.f32("posterior_variance"),
        tol,
    );
    assert_close(
        "posterior_log_variance_clipped",
        &vals(post.log_variance),
        fx.f32("posterior_log_variance_clipped"),
        tol,
    );
    let w = d.loss_weights(&t, &dev).unwrap();
    assert_close("loss_weight_t", &vals(w), fx.f32("loss_weight_t"), tol);

    let losses = d
        .loss_from_output(fx.t("v_model", &dev), fx.t("v_target", &dev), &t)
        .unwrap();
    assert_rel(
        "loss_per_sample",
        &vals(losses.per_sample),
        fx.f32("loss_per_sample"),
        1e-6,
    );
    assert_rel("loss_mean", &vals(losses.loss), fx.f32("loss_mean"), 1e-6);
}

/// Timesteps outside 0..T are typed errors naming the value.
#[test]
fn golden_diffusion_rejects_bad_timestep() {
    let fx = Fixture::open("diffusion/ops.safetensors");
    let dev = device();
    let d = diffusion();
    let bad = d.config().timesteps;
    let mut t = fx.timesteps("t");
    t[0] = bad;
    let err = d
        .q_sample(fx.t("x_start", &dev), &t, fx.t("noise", &dev))
        .unwrap_err();
    assert!(
        err.to_string().contains(&format!("timestep {bad}")),
        "{err}"
    );
}
