//! DDIM sampling with the AVDC UNet on the unet-tiny fixture (`$AVDC_GOLDEN_DIR/unet-tiny`, README
//! "ddim_sample.safetensors"), weights.safetensors loaded by name.
//!
//! Reference (README):
//! ```python
//! GoalGaussianDiffusion(sampling_timesteps=3).sample(x_cond, text_tokens, batch_size=B,
//!     return_all_timesteps=True, guidance_weight=w)     # w in [0, 1]
//! # pairs [[99, 65], [65, 32], [32, -1]], eta = 0: deterministic given w<w>_init_noise
//! # w<w>_all[:, i] = (x_i + 1)/2 (index 0 = (init_noise + 1)/2), w<w>_out = w<w>_all[:, -1]
//! # x0 not clamped; for w > 0 the unconditional pass uses text_tokens*0,
//! # eps = (1+w)*eps_c - w*eps_u, x0 = sqrt_recip_ac*x - sqrt_recipm1_ac*eps
//! ```
//! S, the pairs and the weights w are meta.json `ddim` (`S`, `pairs`, `guidance_weights`), and the file must hold
//! `w<w>_{init_noise,all,out}` for exactly those w. T comes from `unet_fixture::diffusion_config`.
//! Tolerances (README): w = 0 abs 1e-4; w > 0 abs 1e-2 (ill-conditioned at t = 99).

use crate::diffusion_fixtures;
use crate::unet_fixture;

use avdc_train::diffusion::{GaussianDiffusion, StoredNoise};
use diffusion_fixtures::{Fixture, assert_close, vals};

#[test]
fn golden_unet_ddim_sample() {
    let dev = crate::test_device::device();
    let fx = Fixture::open("unet-tiny/ddim_sample.safetensors");
    let meta = unet_fixture::meta();
    let s = meta["ddim"]["S"].as_u64().expect("ddim.S") as usize;
    let model = unet_fixture::model(&dev);
    let d = GaussianDiffusion::new(unet_fixture::diffusion_config(&meta)).unwrap();
    let mut weights: Vec<f64> = meta["ddim"]["guidance_weights"]
        .as_array()
        .expect("guidance_weights")
        .iter()
        .map(|w| w.as_f64().expect("number"))
        .collect();
    weights.sort_by(f64::total_cmp);
    // The file's weights, by tensor name (`w0_…`, `w1_…`; a Python float would print as `w0.5_…`).
    let mut stored: Vec<(f64, String)> = fx
        .matching("w", "_init_noise")
        .into_iter()
        .map(|(m, _)| {
            let w = m
                .parse::<f64>()
                .unwrap_or_else(|_| panic!("w{m}_init_noise: {m:?} is not a number"));
            (w, format!("w{m}_"))
        })
        .collect();
    stored.sort_by(|a, b| a.0.total_cmp(&b.0));
    assert!(
        !stored.is_empty(),
        "{}: no w<w>_init_noise",
        fx.path.display()
    );
    assert_eq!(
        stored.iter().map(|(w, _)| *w).collect::<Vec<_>>(),
        weights,
        "{}: the guidance weights of meta.json ddim.guidance_weights",
        fx.path.display()
    );
    for (w, p) in stored {
        let init = fx.t::<4>(&format!("{p}init_noise"), &dev);
        let shape = init.dims();
        let mut noise = StoredNoise::new(vec![init]);
        let out = d
            .sample(
                &model,
                shape,
                fx.t("x_cond", &dev),
                fx.t("text_tokens", &dev),
                w,
                s,
                &mut noise,
                true,
            )
            .unwrap();
        assert_eq!(noise.used(), 1, "η = 0: only the initial draw");
        let tol = if w == 0.0 { 1e-4 } else { 1e-2 };
        let all = out.all.expect("return_all");
        assert_eq!(all.dims().to_vec(), fx.shape(&format!("{p}all")));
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
