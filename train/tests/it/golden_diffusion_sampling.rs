//! Golden tests of DDPM / DDIM sampling against `$AVDC_GOLDEN_DIR/diffusion` (README there):
//! single `p_sample` and DDIM steps with a constant network output, whole DDIM loops and the
//! T-step DDPM loop with the README's ToyModel, every random draw fed from the stored tensors.
//! The timesteps, step pairs, step counts S and guidance weights w are the ones the files hold (the
//! shipped set: p_sample t in [99, 60, 1, 0], steps of S = 3, loops S in {3, 10} × w in {0, 2},
//! T = 100 from meta.json `config.timesteps`).

use crate::diffusion_fixtures;

use avdc_train::diffusion::{GaussianDiffusion, StoredNoise, ddim_time_pairs};
use burn::tensor::{Int, Tensor};
use diffusion_fixtures::{Fixture, assert_close, device, diffusion_config, vals};

fn diffusion() -> GaussianDiffusion {
    GaussianDiffusion::new(diffusion_config()).expect("meta.json config")
}

fn parse<T: std::str::FromStr>(what: &str, v: &str) -> T {
    v.parse()
        .unwrap_or_else(|_| panic!("tensor name: {what} {v:?} is not a number"))
}

/// The README's ToyModel, on `cat([x_t, x_cond], 1)`:
/// `v = 0.5*x_t - 0.3*repeat(x_cond, F) + 0.004*float(t) + 0.1*mean(task_embed[b])`,
/// `repeat` frame-major (channel 3f+c takes x_cond[c]), `mean` over all L·D entries of sample b.
fn toy_model(x_t: Tensor<4>, t: Tensor<1, Int>, x_cond: Tensor<4>, tokens: Tensor<3>) -> Tensor<4> {
    let [b, c, _, _] = x_t.dims();
    let f = c / 3;
    let rep = x_cond.repeat_dim(1, f);
    let tf = t.float().reshape([b, 1, 1, 1]);
    let m = tokens
        .reshape([b as i32, -1])
        .mean_dim(1)
        .reshape([b, 1, 1, 1]);
    x_t.mul_scalar(0.5f32) - rep.mul_scalar(0.3f32) + tf.mul_scalar(0.004f32) + m.mul_scalar(0.1f32)
}

/// `p_sample.safetensors`, every t of its `t<t>_x` tensors, network = the constant `t<t>_v_model`:
/// `x0 = clamp(sqrt_ac[t]·x − sqrt_1m_ac[t]·v, −1, 1)`,
/// `out = coef1[t]·x0 + coef2[t]·x + exp(0.5·posterior_log_variance_clipped[t])·noise`,
/// no noise at t = 0. Tolerance abs 1e-5.
#[test]
fn golden_diffusion_p_sample() {
    let fx = Fixture::open("diffusion/p_sample.safetensors");
    let dev = device();
    let d = diffusion();
    let ts: Vec<usize> = fx
        .matching("t", "_x")
        .iter()
        .map(|(t, _)| parse("t", t))
        .collect();
    assert!(!ts.is_empty(), "{}: no t<t>_x tensors", fx.path.display());
    for t in ts {
        let x = fx.t::<4>(&format!("t{t}_x"), &dev);
        let v = fx.t::<4>(&format!("t{t}_v_model"), &dev);
        let [b, _, h, w] = x.dims();
        let model = move |_: Tensor<4>, _: Tensor<1, Int>, _: Tensor<4>, _: Tensor<3>| v.clone();
        let draws = if t > 0 {
            vec![fx.t::<4>(&format!("t{t}_noise"), &dev)]
        } else {
            vec![]
        };
        let mut noise = StoredNoise::new(draws);
        let x_cond = Tensor::<4>::zeros([b, 3, h, w], &dev);
        let tokens = Tensor::<3>::zeros([b, 1, 4], &dev);
        let (out, x0) = d
            .p_sample(&model, x, t, x_cond, tokens, 0.0, &mut noise)
            .unwrap();
        assert_eq!(noise.used(), usize::from(t > 0), "t={t}: noise draws");
        assert_close(
            &format!("t{t}_x0_clamped"),
            &vals(x0),
            fx.f32(&format!("t{t}_x0_clamped")),
            1e-5,
        );
        assert_close(
            &format!("t{t}_out"),
            &vals(out),
            fx.f32(&format!("t{t}_out")),
            1e-5,
        );
    }
}

/// `ddim.safetensors` single steps `step_<t>_to_<tn>_*` (the pairs of one S, README: S = 3),
/// network = the constant `v_model`:
/// `x0 = sqrt_ac[t]·x − sqrt_1m_ac[t]·v` (not clamped),
/// `pred_noise = (sqrt_recip_ac[t]·x − x0)/sqrt_recipm1_ac[t]`,
/// `out = sqrt(ac[tn])·x0 + sqrt(1 − ac[tn])·pred_noise` (η = 0), `out = x0` when tn = −1.
/// Outputs in diffusion space. Tolerance abs 1e-5.
#[test]
fn golden_diffusion_ddim_steps() {
    let fx = Fixture::open("diffusion/ddim.safetensors");
    let dev = device();
    let d = diffusion();
    let mut pairs: Vec<(i64, i64)> = fx
        .matching("step_", "_x")
        .iter()
        .map(|(m, _)| {
            let (t, tn) = m
                .split_once("_to_")
                .unwrap_or_else(|| panic!("step_{m}_x: no _to_"));
            (parse("t", t), parse("time_next", tn))
        })
        .collect();
    pairs.sort_by(|a, b| b.cmp(a));
    assert!(
        !pairs.is_empty(),
        "{}: no step_<t>_to_<tn>_x tensors",
        fx.path.display()
    );
    // README: the single steps are the pairs of one S, i.e. ddim_time_pairs(T, S) with S = their count.
    assert_eq!(
        pairs,
        ddim_time_pairs(d.config().timesteps, pairs.len()),
        "the step tensors are the DDIM pairs of S = {}",
        pairs.len()
    );
    for (time, next) in pairs {
        let p = format!("step_{time}_to_{next}_");
        let x = fx.t::<4>(&format!("{p}x"), &dev);
        let v = fx.t::<4>(&format!("{p}v_model"), &dev);
        let [b, _, h, w] = x.dims();
        let model = move |_: Tensor<4>, _: Tensor<1, Int>, _: Tensor<4>, _: Tensor<3>| v.clone();
        let tb = vec![time as usize; b];
        let x_cond = Tensor::<4>::zeros([b, 3, h, w], &dev);
        let tokens = Tensor::<3>::zeros([b, 1, 4], &dev);
        let pred = d
            .model_predictions(&model, x, &tb, x_cond, tokens, 0.0)
            .unwrap();
        assert_close(
            &format!("{p}x0"),
            &vals(pred.pred_x_start.clone()),
            fx.f32(&format!("{p}x0")),
            1e-5,
        );
        assert_close(
            &format!("{p}pred_noise"),
            &vals(pred.pred_noise.clone()),
            fx.f32(&format!("{p}pred_noise")),
            1e-5,
        );
        let mut noise = StoredNoise::new(vec![]);
        let out = d
            .ddim_step(pred, time as usize, next, 0.0, &mut noise)
            .unwrap();
        assert_close(
            &format!("{p}out"),
            &vals(out),
            fx.f32(&format!("{p}out")),
            1e-5,
        );
    }
}

/// `ddim.safetensors` loops `loop_S<S>_w<w>_*`: `GoalGaussianDiffusion(sampling_timesteps=S)
/// .sample(loop_x_cond, loop_task_embed, return_all_timesteps=True, guidance_weight=w)` with the
/// ToyModel; the only draw that matters is `init_noise` (σ = 0). CFG: `eps = (1+w)·eps_c −
/// w·eps_u` (uncond tokens ×0), `x0 = sqrt_recip_ac·x − sqrt_recipm1_ac·eps`.
/// `all[:, i] = (x_i + 1)/2`, index 0 = the initial noise; `out = all[:, −1]`.
/// Every `(S, w)` of the file's `loop_S<S>_w<w>_init_noise` tensors.
/// Tolerances (README): w=0 abs 1e-5; w>0 abs 1e-3 (ill-conditioned at t=99).
#[test]
fn golden_diffusion_ddim_loops() {
    let fx = Fixture::open("diffusion/ddim.safetensors");
    let dev = device();
    let loops = fx.matching("loop_S", "_init_noise");
    assert!(
        !loops.is_empty(),
        "{}: no loop_S<S>_w<w>_init_noise tensors",
        fx.path.display()
    );
    for (m, _) in loops {
        let (s, w) = m
            .split_once("_w")
            .unwrap_or_else(|| panic!("loop_S{m}: no _w"));
        let (s, w): (usize, f64) = (parse("S", s), parse("w", w));
        let d = diffusion();
        let p = format!("loop_S{m}_");
        let init = fx.t::<4>(&format!("{p}init_noise"), &dev);
        let shape = init.dims();
        let mut noise = StoredNoise::new(vec![init]);
        let out = d
            .sample(
                &toy_model,
                shape,
                fx.t("loop_x_cond", &dev),
                fx.t("loop_task_embed", &dev),
                w,
                s,
                &mut noise,
                true,
            )
            .unwrap();
        let tol = if w == 0.0 { 1e-5 } else { 1e-3 };
        let all = out.all.expect("return_all");
        assert_eq!(
            all.dims().to_vec(),
            fx.shape(&format!("{p}all")),
            "{p}all shape"
        );
        assert_eq!(all.dims()[1], s + 1, "{p}all: S + 1 iterates");
        assert_close(
            &format!("{p}all"),
            &vals(all),
            fx.f32(&format!("{p}all")),
            tol,
        );
        assert_close(
            &format!("{p}out"),
            &vals(out.out),
            fx.f32(&format!("{p}out")),
            tol,
        );
    }
}

/// `ddpm_loop.safetensors`: the T-step ancestral `p_sample_loop` (T = 100) with the ToyModel on
/// `init_noise`'s shape (`[1, 6, 4, 4]`); `init_noise` is the first draw and `step_noise[i]` the
/// draw at t = T − 1 − i (i = 0..T−2), no noise at t = 0. `all` `[B, T+1, C, H, W]` = `(x+1)/2` of
/// every iterate.
/// Tolerance abs 1e-5.
#[test]
fn golden_diffusion_ddpm_loop() {
    let fx = Fixture::open("diffusion/ddpm_loop.safetensors");
    let dev = device();
    let d = diffusion();
    let init = fx.t::<4>("init_noise", &dev);
    let shape = init.dims();
    let timesteps = d.config().timesteps;
    let steps = fx.shape("step_noise")[0];
    assert_eq!(steps, timesteps - 1, "step_noise count");
    let mut draws = vec![init];
    draws.extend((0..steps).map(|i| fx.slice::<4>("step_noise", i, &dev)));
    let mut noise = StoredNoise::new(draws);
    let out = d
        .sample(
            &toy_model,
            shape,
            fx.t("x_cond", &dev),
            fx.t("task_embed", &dev),
            0.0,
            timesteps,
            &mut noise,
            true,
        )
        .unwrap();
    assert_eq!(noise.used(), timesteps, "every stored draw used, in order");
    let all = out.all.expect("return_all");
    assert_eq!(all.dims().to_vec(), fx.shape("all"));
    assert_close("ddpm all", &vals(all), fx.f32("all"), 1e-5);
    assert_close("ddpm out", &vals(out.out), fx.f32("out"), 1e-5);
}
