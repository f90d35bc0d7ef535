//! The model presets (paper Table 4 + tiny-cpu), config parsing/validation, `describe`, the
//! `cat_t` ablation layout and the wrapper's shape contract. No golden files are needed here.

use avdc_train::model::{
    AvdcUnet, Conditioning, ConfigError, ShapeError, UnetConfig, describe, describe_model,
};
use avdc_train::trainer::RunConfig;
use burn::tensor::{Device, Distribution, Int, Tensor};

/// `configs/<name>.toml`, the only place presets are defined.
fn preset(name: &str) -> RunConfig {
    let path = avdc_testdata::repo_root()
        .join("configs")
        .join(format!("{name}.toml"));
    RunConfig::load(&path, &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The model of a preset: its `[model]` with its text encoder's token width (CLIP ViT-B/32's 512 for the
/// paper presets, whose CLIP files are not in the repository; the random encoder's `width` for tiny-cpu).
fn unet(name: &str) -> UnetConfig {
    let c = preset(name);
    c.unet(c.text.token_width_or_documented())
}

fn count(cfg: &UnetConfig) -> usize {
    // Building the model initialises nothing (lazy parameters), so this is instant even for the
    // 200M-parameter preset.
    describe(cfg, &Device::flex())
        .expect("preset is valid")
        .total_params
}

#[test]
fn paper_presets_have_the_original_parameter_counts() {
    // docs/reference.md#presets: sum(p.numel() for p in UnetMW().unet.parameters()) etc.
    assert_eq!(count(&unet("metaworld")), 201_087_649);
    assert_eq!(count(&unet("ithor")), 108_837_665);
    assert_eq!(count(&unet("bridge")), 165_638_177);
}

#[test]
fn tiny_cpu_preset_is_exactly_the_issue_definition() {
    let c = unet("tiny-cpu");
    assert_eq!(c.image_size, [32, 32]);
    assert_eq!(c.sample_per_seq, 8);
    assert_eq!(c.future_frames(), 7);
    assert_eq!(c.model_channels, 32);
    assert_eq!(c.channel_mult, vec![1, 2, 4]);
    assert_eq!(c.num_res_blocks, 1);
    assert_eq!(c.attention_resolutions, vec![4]);
    assert_eq!(c.num_head_channels, 32);
    assert_eq!(c.task_token_channels, 512);
    assert_eq!(c.conditioning, Conditioning::CatC);
    // Independent count (guided-diffusion layout summed by hand in Python): time MLP 20,736 +
    // Perceiver(512) 7,649,024 + task projection 65,664 + UNet body 3,381,985 = 11,117,409.
    assert_eq!(count(&c), 11_117_409);
}

#[test]
fn perceiver_width_follows_the_token_width() {
    // PerceiverResampler(dim=768): pos_emb 512·768, latents 64·768, ... = 15,405,568 vs 7,649,024,
    // plus the task projection Linear(768 → 512) vs Linear(512 → 512).
    let mut t5 = unet("ithor");
    t5.task_token_channels = 768;
    let d = count(&t5) - count(&unet("ithor"));
    assert_eq!(d, (15_405_568 - 7_649_024) + 256 * 512);
}

#[test]
fn cat_t_changes_only_the_input_conv() {
    // cat_t: 3 input channels instead of 6 → input_blocks.0.0.spatial_conv.weight [32, 3, 3, 3].
    let mut cfg = unet("tiny-cpu");
    cfg.conditioning = Conditioning::CatT;
    assert_eq!(count(&unet("tiny-cpu")) - count(&cfg), 32 * 3 * 3 * 3);
    let model = AvdcUnet::new(&cfg, &Device::flex(), 0).expect("valid");
    let conv = model
        .param_infos()
        .into_iter()
        .find(|p| p.name == "input_blocks.0.0.spatial_conv.weight")
        .expect("input conv");
    assert_eq!(conv.shape, vec![32, 3, 3, 3]);
}

#[test]
fn model_sections_round_trip_through_toml_and_state_each_fact_once() {
    for name in ["metaworld", "ithor", "bridge", "tiny-cpu", "human-finetune"] {
        let c = preset(name);
        unet(name).validate().expect("preset validates");
        let text = toml::to_string(&c.model).expect("serialise");
        assert!(!text.contains("task_token_channels"), "{name}: {text}");
        let back: UnetConfig = toml::from_str(&text).expect("parse");
        assert_eq!(back, c.model, "{name}");
    }
    // deny_unknown_fields: a typo is an error, not a silently ignored key.
    let mut text = toml::to_string(&preset("tiny-cpu").model).expect("serialise");
    text.push_str("num_res_block = 2\n");
    let err = toml::from_str::<UnetConfig>(&text).unwrap_err().to_string();
    assert!(err.contains("num_res_block"), "{err}");
    // Optional sections default to the original's values.
    let minimal = r#"
        image_size = [48, 64]
        sample_per_seq = 7
        model_channels = 160
        channel_mult = [1, 2, 4]
        num_res_blocks = 3
        attention_resolutions = [4, 8]
        num_head_channels = 32
    "#;
    let parsed: UnetConfig = toml::from_str(minimal).expect("parse");
    assert_eq!(parsed, preset("bridge").model);
    let cat_t: UnetConfig =
        toml::from_str(&format!("{minimal}conditioning = \"cat_t\"\n")).expect("parse");
    assert_eq!(cat_t.conditioning, Conditioning::CatT);
    // The token width is the text encoder's, never a [model] key.
    let twice = format!("{minimal}task_token_channels = 512\n");
    let err = toml::from_str::<UnetConfig>(&twice)
        .unwrap_err()
        .to_string();
    assert!(err.contains("task_token_channels"), "{err}");
}

#[test]
fn invalid_configs_name_the_field() {
    let field_of = |cfg: UnetConfig| match cfg.validate() {
        Err(ConfigError::Invalid { field, .. }) => field,
        other => panic!("expected Invalid, got {other:?}"),
    };
    let mut c = unet("tiny-cpu");
    c.image_size = [30, 32];
    assert_eq!(field_of(c), "image_size");
    let mut c = unet("tiny-cpu");
    c.model_channels = 48;
    assert_eq!(field_of(c), "model_channels");
    let mut c = unet("tiny-cpu");
    c.num_head_channels = 48;
    assert_eq!(field_of(c), "num_head_channels");
    let mut c = unet("tiny-cpu");
    c.perceiver.depth = 0;
    assert_eq!(field_of(c), "perceiver");
    let mut c = unet("tiny-cpu");
    c.sample_per_seq = 1;
    assert_eq!(field_of(c), "sample_per_seq");
    let mut c = unet("tiny-cpu");
    c.channel_mult = vec![];
    assert!(AvdcUnet::new(&c, &Device::flex(), 0).is_err());
}

#[test]
fn describe_reports_the_tree_and_serialises() {
    let cfg = unet("metaworld");
    let model = AvdcUnet::new(&cfg, &Device::flex(), 0).expect("valid");
    let d = describe_model(&model, &cfg);
    assert_eq!(d.total_params, 201_087_649);
    assert_eq!(d.num_tensors, d.tensors.len());
    let node = |path: &str| {
        d.modules
            .iter()
            .find(|m| m.path == path)
            .unwrap_or_else(|| panic!("no module {path}"))
    };
    // docs/reference.md#presets, MW breakdown: Perceiver 7.65M (7,649,024), task projection 0.26M, out 3.7k.
    assert_eq!(node("task_attnpool.0").params, 7_649_024);
    assert_eq!(node("task_attnpool.0").kind, "PerceiverResampler");
    assert_eq!(node("task_attnpool.1").params, 512 * 512 + 512);
    assert_eq!(node("input_blocks.1.0").kind, "ResBlock");
    assert_eq!(node("input_blocks.10.1").kind, "AttentionBlock");
    // out = GroupNorm(128) + conv 128→3 (3·128·9 + 3) + temporal (3·3·3 + 3) = 3,746.
    assert_eq!(node("out").params, 256 + 3 * 128 * 9 + 3 + 27 + 3);
    let parts: usize = [
        "time_embed",
        "task_attnpool",
        "input_blocks",
        "middle_block",
        "output_blocks",
        "out",
    ]
    .iter()
    .map(|p| node(p).params)
    .sum();
    assert_eq!(parts, d.total_params);
    let text = d.to_text(2);
    assert!(text.contains("total: 201,087,649 parameters"), "{text}");
    assert!(text.contains("input_blocks.1 "), "{text}");
    assert!(
        !text.contains("input_blocks.1.0 "),
        "depth 2 hides depth 3: {text}"
    );
    let json = serde_json::to_value(&d).expect("JSON");
    assert_eq!(json["total_params"], 201_087_649);
    assert_eq!(json["config"]["model_channels"], 128);
}

fn random<const D: usize>(shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::random(shape, Distribution::Normal(0.0, 1.0), device)
}

#[test]
fn tiny_cpu_forward_has_the_wrapper_shapes_in_both_conditioning_modes() {
    let device = Device::flex();
    device.seed(3);
    for conditioning in [Conditioning::CatC, Conditioning::CatT] {
        let mut cfg = unet("tiny-cpu");
        cfg.conditioning = conditioning;
        let model = AvdcUnet::new(&cfg, &device, 5).expect("valid");
        let f = cfg.future_frames();
        let x_t = random([1, 3 * f, 32, 32], &device);
        let x_cond = random([1, 3, 32, 32], &device);
        let t = Tensor::<1, Int>::from_ints([17], &device);
        let tokens = random([1, 77, 512], &device);
        let v = model.forward(x_t, x_cond, t, tokens).expect("valid shapes");
        assert_eq!(v.dims(), [1, 3 * f, 32, 32], "{conditioning:?}");
        let values = v.into_data().try_into_vec_as::<f32>().expect("f32");
        assert!(values.iter().all(|x| x.is_finite()), "{conditioning:?}");
    }
}

#[test]
fn wrapper_rejects_inconsistent_inputs_by_name() {
    let device = Device::flex();
    let model = AvdcUnet::new(&unet("tiny-cpu"), &device, 0).expect("valid");
    let t = || Tensor::<1, Int>::from_ints([1], &device);
    let tok = |l: usize, d: usize| Tensor::<3>::zeros([1, l, d], &device);
    let x = |c: usize, h: usize| Tensor::<4>::zeros([1, c, h, 32], &device);
    let which = |r: Result<Tensor<4>, ShapeError>| match r {
        Err(ShapeError::Mismatch { tensor, .. }) => tensor,
        Ok(_) => panic!("expected a shape error"),
    };
    assert_eq!(
        which(model.forward(x(20, 32), x(3, 32), t(), tok(77, 512))),
        "x_t"
    );
    assert_eq!(
        which(model.forward(x(21, 30), x(3, 30), t(), tok(77, 512))),
        "x_t"
    );
    assert_eq!(
        which(model.forward(x(21, 32), x(3, 16), t(), tok(77, 512))),
        "x_cond"
    );
    assert_eq!(
        which(model.forward(x(21, 32), x(3, 32), t(), tok(77, 768))),
        "tokens"
    );
    assert_eq!(
        which(model.forward(x(21, 32), x(3, 32), t(), tok(513, 512))),
        "tokens"
    );
    let t2 = Tensor::<1, Int>::from_ints([1, 2], &device);
    assert_eq!(
        which(model.forward(x(21, 32), x(3, 32), t2, tok(77, 512))),
        "t"
    );
    assert_eq!(
        which(model.forward_net_input(x(5, 32), t(), tok(77, 512))),
        "net_input"
    );
}

#[test]
fn init_is_a_function_of_the_seed() {
    let cfg = unet("tiny-cpu");
    let device = Device::flex();
    let export = |seed| {
        AvdcUnet::new(&cfg, &device, seed)
            .expect("valid")
            .export_tensors()
            .expect("export")
    };
    let (a, b, c) = (export(1), export(1), export(2));
    assert_eq!(a, b);
    let w = "input_blocks.1.0.in_layers.2.spatial_conv.weight";
    assert_ne!(a[w], c[w]);
    // PyTorch defaults: temporal convs are dirac (identity) with zero bias, norms are (1, 0),
    // conv weights U(±1/√fan_in) with fan_in = 32·3·3.
    let tw = &a["input_blocks.1.0.in_layers.2.temporal_conv.weight"];
    assert_eq!(tw.shape, vec![32, 32, 3]);
    for o in 0..32 {
        for i in 0..32 {
            for k in 0..3 {
                let want = if o == i && k == 1 { 1.0 } else { 0.0 };
                assert_eq!(tw.data[(o * 32 + i) * 3 + k], want);
            }
        }
    }
    assert!(
        a["input_blocks.1.0.in_layers.2.temporal_conv.bias"]
            .data
            .iter()
            .all(|&x| x == 0.0)
    );
    assert!(
        a["middle_block.1.norm.weight"]
            .data
            .iter()
            .all(|&x| x == 1.0)
    );
    assert!(
        a["task_attnpool.0.layers.0.0.q_scale"]
            .data
            .iter()
            .all(|&x| x == 1.0)
    );
    let bound = 1.0 / (32.0f32 * 9.0).sqrt();
    let sw = &a[w].data;
    assert!(sw.iter().all(|x| x.abs() <= bound));
    let max = sw.iter().fold(0f32, |m, x| m.max(x.abs()));
    assert!(
        max > 0.9 * bound,
        "uniform fills its range: max {max} vs bound {bound}"
    );
}
