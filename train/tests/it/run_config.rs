//! The presets in `configs/` load, validate and state each fact once; resume rules name the key.

use std::path::PathBuf;

use avdc_train::trainer::RunConfig;
use avdc_train::trainer::config::SamplingSteps;
use avdc_train::trainer::config::{Override, table};

/// Parsed `--set` overrides.
fn sets(texts: &[&str]) -> Vec<Override> {
    table::overrides(texts).expect("overrides")
}

fn preset(name: &str) -> PathBuf {
    avdc_testdata::repo_root()
        .join("configs")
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
        assert_eq!(c.model.sample_per_seq, t, "{name}");
        // The clip length and the frame size are stated once, in [model]: the loader takes them from there.
        assert_eq!(c.sampler().unwrap().frames(), t, "{name}");
        let out = c.preprocess().resize.unwrap();
        assert_eq!([out.height as usize, out.width as usize], [h, w], "{name}");
        assert_eq!(c.train.batch_size, b, "{name}");
        assert_eq!(c.train.steps, steps, "{name}");
        assert_eq!(c.train.save_every, save, "{name}");
        // AVDC's Trainer constants (`docs/reference.md#trainer-constants`) unless the preset says otherwise.
        let adam = &c.train.optimizer;
        assert_eq!([adam.beta1, adam.beta2], [0.9, 0.99], "{name}");
        assert_eq!(adam.eps, 1e-8, "{name}");
        assert_eq!(adam.max_grad_norm, Some(1.0), "{name}");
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
    // The token width is the random encoder's.
    assert_eq!(tiny.text.token_width().unwrap(), 512);
    assert_eq!(tiny.unet(512).task_token_channels, 512);
}

#[test]
fn one_key_changes_the_clip_length_and_keys_stated_twice_are_refused() {
    let p = preset("tiny-cpu");
    // Clips of 4 frames: one key, and the sampler follows.
    let c = RunConfig::load(&p, &sets(&["model.sample_per_seq=4"])).unwrap();
    assert_eq!(c.sampler().unwrap().frames(), 4);
    // Another frame size: one key, and the final resize follows.
    let c = RunConfig::load(&p, &sets(&["model.image_size=[64, 64]"])).unwrap();
    assert_eq!(c.preprocess().resize.unwrap().width, 64);
    for (set, key) in [
        ("data.sampler.frames=7", "frames"),
        ("data.preprocess.resize={ width = 8, height = 8 }", "resize"),
        ("model.task_token_channels=768", "task_token_channels"),
        ("diffusion.sampling_timesteps=7", "sampling_timesteps"),
        ("train.lr=0.5", "lr"),
        ("train.stepz=3", "stepz"),
    ] {
        let e = RunConfig::load(&p, &sets(&[set])).unwrap_err().to_string();
        assert!(e.contains(key), "{set}: {e}");
    }
    let e = RunConfig::load(&p, &sets(&["model.sample_per_seq=1"]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("sample_per_seq"), "{e}");
}

/// `[text]` is one of three kinds, each with only its own keys.
#[test]
fn text_kinds_take_only_their_own_keys() {
    let p = preset("tiny-cpu");
    // The random encoder has no weights file.
    let e = RunConfig::load(&p, &sets(&["text.weights=w.safetensors"]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("weights"), "{e}");
    // A pretrained one needs its files, and has no `width`.
    let e = RunConfig::load(&p, &sets(&["text.kind=clip"]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("width") || e.contains("weights"), "{e}");
    let clip = RunConfig::load(&preset("metaworld"), &[]).unwrap();
    assert_eq!(clip.text.kind(), "clip");
    let e = RunConfig::load(&preset("metaworld"), &sets(&["text.width=512"]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("width"), "{e}");
    // The token width of a pretrained encoder is its config.json's (CLIP's hidden_size).
    let config = avdc_testdata::golden("clip-tiny/config.json");
    let tiny_clip = RunConfig::load(
        &preset("metaworld"),
        &sets(&[&format!("text.config={}", config.display())]),
    )
    .unwrap();
    let hidden = avdc_text::ClipTextConfig::from_json_file(&config)
        .unwrap()
        .hidden_size;
    assert_eq!(tiny_clip.text.token_width().unwrap(), hidden);
    let e = clip.text.token_width().unwrap_err().to_string();
    assert!(e.contains("text.config"), "{e}");
}

/// One key sets the sampling steps (the original's one `sampling_timesteps` argument): `sample.steps`, a
/// number of DDIM steps or `"ddpm"` = the diffusion's own `timesteps`.
#[test]
fn sampling_steps_are_one_key_and_ddpm_means_the_diffusions_timesteps() {
    let p = preset("tiny-cpu");
    let c = RunConfig::load(&p, &[]).unwrap();
    assert_eq!(
        (c.sample.steps, c.sample_steps()),
        (SamplingSteps::Steps(10), 10)
    );
    let c = RunConfig::load(&p, &sets(&["sample.steps=3"])).unwrap();
    assert_eq!(c.sample_steps(), 3);
    let c = RunConfig::load(
        &p,
        &sets(&["sample.steps=ddpm", "diffusion.timesteps=1000"]),
    )
    .unwrap();
    assert_eq!(
        c.sample_steps(),
        1000,
        "ddpm is every diffusion step, not 100"
    );
    // The original's default for every other preset: DDPM over its 100 steps.
    for name in ["metaworld", "ithor", "bridge", "human-finetune"] {
        let c = RunConfig::load(&preset(name), &[]).unwrap();
        assert_eq!(c.sample.steps, SamplingSteps::Ddpm, "{name}");
        assert_eq!(c.sample_steps(), 100, "{name}");
    }
    for bad in ["sample.steps=0", "sample.steps=101", "sample.steps=ddim"] {
        let e = RunConfig::load(&p, &sets(&[bad])).unwrap_err().to_string();
        assert!(e.contains("steps"), "{bad}: {e}");
    }
    // The command line's spellings.
    assert_eq!("ddpm".parse::<SamplingSteps>(), Ok(SamplingSteps::Ddpm));
    assert_eq!("12".parse::<SamplingSteps>(), Ok(SamplingSteps::Steps(12)));
    assert_eq!(
        "ddim:12".parse::<SamplingSteps>(),
        Ok(SamplingSteps::Steps(12))
    );
    assert!("0".parse::<SamplingSteps>().is_err());
}

#[test]
fn resume_allows_schedule_keys_and_refuses_shape_keys() {
    let p = preset("tiny-cpu");
    let saved = RunConfig::load(&p, &[]).unwrap();
    let run = PathBuf::from("runs/x");
    let longer = saved
        .with_overrides(&sets(&[
            "train.steps=5000",
            "data.path=/elsewhere",
            "text.tokenizer=/elsewhere/tokenizer.json",
            "sample.steps=20",
        ]))
        .unwrap();
    saved.check_resume(&longer, &run).unwrap();
    for (set, key) in [
        ("model.model_channels=64", "model.model_channels"),
        ("train.optimizer.lr=0.5", "train.optimizer.lr"),
        ("train.seed=9", "train.seed"),
        ("model.conditioning=\"cat_t\"", "model.conditioning"),
    ] {
        let changed = saved.with_overrides(&sets(&[set])).unwrap();
        let e = saved.check_resume(&changed, &run).unwrap_err().to_string();
        assert!(e.contains(key), "{set}: {e}");
    }
    // The hash identifies the resolved config.
    assert_eq!(saved.hash(), RunConfig::load(&p, &[]).unwrap().hash());
    assert_ne!(saved.hash(), longer.hash());
}

/// The fine-tuning preset starts from a Bridge run, so it has Bridge's model, diffusion, clip sampler,
/// preprocessing and text encoder (`avdc-finetune` refuses a model section that differs from its source's).
#[test]
fn the_human_finetune_preset_fits_a_bridge_run() {
    let bridge = RunConfig::load(&preset("bridge"), &[]).unwrap();
    let human = RunConfig::load(&preset("human-finetune"), &[]).unwrap();
    assert_eq!(human.model, bridge.model);
    assert_eq!(human.diffusion, bridge.diffusion);
    assert_eq!(human.data.sampler, bridge.data.sampler);
    assert_eq!(human.data.preprocess, bridge.data.preprocess);
    assert_eq!(human.text, bridge.text);
}
