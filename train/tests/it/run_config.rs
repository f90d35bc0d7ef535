//! The presets in `configs/` load, validate and describe the paper's models; resume rules name the key.

use std::path::PathBuf;

use avdc_train::trainer::RunConfig;

fn preset(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../configs")
        .join(format!("{name}.toml"))
}

#[test]
fn every_preset_loads_and_is_consistent() {
    // (preset, H, W, frames, batch, steps, save_every): `docs/reference.md#trainer-constants` and #presets (tiny-cpu).
    let expect = [
        ("metaworld", 128, 128, 8, 16, 60_000, 2_500),
        ("ithor", 64, 64, 8, 32, 80_000, 5_000),
        ("bridge", 48, 64, 7, 32, 180_000, 4_000),
        ("human-finetune", 48, 64, 7, 32, 10_000, 1_000),
        ("tiny-cpu", 32, 32, 8, 8, 400, 100),
    ];
    for (name, h, w, t, b, steps, save) in expect {
        let c = RunConfig::load(&preset(name), &[]).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(c.model.image_size, [h, w], "{name}");
        assert_eq!(c.data.sampler.frames(), t, "{name}");
        assert_eq!(c.train.batch_size, b, "{name}");
        assert_eq!(c.train.steps, steps, "{name}");
        assert_eq!(c.train.save_every, save, "{name}");
        // AVDC's Trainer constants (`docs/reference.md#trainer-constants`) unless the preset says otherwise.
        assert_eq!(c.train.betas, [0.9, 0.99], "{name}");
        assert_eq!(c.train.eps, 1e-8, "{name}");
        assert_eq!(c.train.grad_clip, Some(1.0), "{name}");
        assert_eq!(c.train.ema.beta, 0.999, "{name}");
        assert_eq!(c.train.ema.update_every, 10, "{name}");
        assert_eq!(c.diffusion.timesteps, 100, "{name}");
        assert_eq!(c.diffusion.cond_drop_prob, 0.1, "{name}");
    }
    let tiny = RunConfig::load(&preset("tiny-cpu"), &[]).unwrap();
    assert_eq!(tiny.model.model_channels, 32);
    assert_eq!(tiny.model.channel_mult, vec![1, 2, 4]);
    assert_eq!(tiny.model.num_res_blocks, 1);
    assert_eq!(tiny.model.attention_resolutions, vec![4]);
    assert_eq!(tiny.model.num_head_channels, 32);
    assert_eq!(tiny.model.task_token_channels, 512);
    assert_eq!(tiny.model.text_len, 77);
}

#[test]
fn inconsistent_settings_and_unknown_keys_are_named() {
    let p = preset("tiny-cpu");
    let e = RunConfig::load(&p, &["data.sampler.frames=7".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("data.sampler.frames"), "{e}");
    let e = RunConfig::load(&p, &["model.image_size=[64, 64]".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("data.preprocess"), "{e}");
    let e = RunConfig::load(&p, &["train.stepz=3".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("stepz"), "{e}");
    let e = RunConfig::load(&p, &["text.random_width=256".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("text.random_width"), "{e}");
}

/// One key sets the sampling steps, as the original's one `sampling_timesteps` argument does:
/// `diffusion.sampling_timesteps` unless `sample.steps` overrides it (the key a resume may change).
#[test]
fn sampling_steps_follow_the_diffusion_section_unless_sample_steps_is_set() {
    let p = preset("tiny-cpu");
    let c = RunConfig::load(&p, &[]).unwrap();
    assert_eq!((c.sample.steps, c.sample_steps()), (None, 10));
    let c = RunConfig::load(&p, &["diffusion.sampling_timesteps=7".into()]).unwrap();
    assert_eq!(c.sample_steps(), 7);
    let c = RunConfig::load(&p, &["sample.steps=3".into()]).unwrap();
    assert_eq!(c.sample_steps(), 3);
    // The original's default for every other preset: 100 of 100 steps, i.e. ancestral DDPM.
    for name in ["metaworld", "ithor", "bridge", "human-finetune"] {
        assert_eq!(
            RunConfig::load(&preset(name), &[]).unwrap().sample_steps(),
            100,
            "{name}"
        );
    }
    for bad in ["sample.steps=0", "sample.steps=101"] {
        let e = RunConfig::load(&p, &[bad.into()]).unwrap_err().to_string();
        assert!(e.contains("sample.steps"), "{bad}: {e}");
    }
}

#[test]
fn resume_allows_schedule_keys_and_refuses_shape_keys() {
    let p = preset("tiny-cpu");
    let saved = RunConfig::load(&p, &[]).unwrap();
    let run = PathBuf::from("runs/x");
    let longer = saved
        .with_overrides(&[
            "train.steps=5000".into(),
            "data.path=/elsewhere".into(),
            "sample.steps=20".into(),
        ])
        .unwrap();
    saved.check_resume(&longer, &run).unwrap();
    for (set, key) in [
        ("model.model_channels=64", "model.model_channels"),
        ("train.lr=0.5", "train.lr"),
        ("train.seed=9", "train.seed"),
        ("model.conditioning=\"cat_t\"", "model.conditioning"),
    ] {
        let changed = saved.with_overrides(&[set.to_string()]).unwrap();
        let e = saved.check_resume(&changed, &run).unwrap_err().to_string();
        assert!(e.contains(key), "{set}: {e}");
    }
    // The hash identifies the resolved config.
    assert_eq!(saved.hash(), RunConfig::load(&p, &[]).unwrap().hash());
    assert_ne!(saved.hash(), longer.hash());
}
