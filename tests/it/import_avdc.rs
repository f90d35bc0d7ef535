//! `avdc-train import-avdc` on a checkpoint written by AVDC's own `Trainer.save`
//! (`$AVDC_GOLDEN_DIR/avdc-checkpoint/model-1.pt`, see its README.md), with the matching micro preset
//! `tests/fixtures/avdc-checkpoint-micro.toml`, whose model section is overridden (`--set`) with the fixture's own
//! meta.json `config` (image_size, F, widths, levels, attention), so another fixture of the same layout is imported
//! with its own sizes. The imported EMA and online weights must reproduce the fixture's outputs of the original
//! network:
//! ```python
//! ema_output    = EMA-UnetMW(net_input, t, text_tokens)      # ckpt['ema']['ema_model.model.unet.*']
//! online_output = UnetMW(net_input, t, text_tokens)          # ckpt['model']['model.unet.*']
//! ```
//! Tolerance: abs 1e-4, or 1e-4 relative to max |reference| when that exceeds 1 (the f32-port tolerance of
//! `unet-tiny/README.md`; this README gives none). Parameters and Adam moments must be bit-equal (a copy).

use crate::train_support;

use std::path::Path;

use avdc_checkpoints::tensors::{TensorData, TensorFile};
use avdc_train::checkpoint::{WeightsChoice, open_checkpoint};
use burn::tensor::{Device, Int, Tensor, TensorData as BurnData};
use train_support::*;

fn f32s(f: &TensorFile, name: &str) -> (Vec<usize>, Vec<f32>) {
    let t = f
        .tensors
        .get(name)
        .unwrap_or_else(|| panic!("fixture tensor {name} missing"));
    (
        t.shape.clone(),
        t.as_f32()
            .unwrap_or_else(|| panic!("{name} is not f32"))
            .to_vec(),
    )
}

fn meta() -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(golden("avdc-checkpoint/meta.json")).unwrap())
        .unwrap()
}

/// The `--set` overrides that give the preset the fixture's model: meta.json `config` (README "Config":
/// `UNetModel(image_size, model_channels, num_res_blocks, attention_resolutions, channel_mult, num_head_channels,
/// task_token_channels)`, F future frames → `sample_per_seq = F + 1`, and a random text encoder as wide as the
/// task tokens).
fn model_overrides(meta: &serde_json::Value) -> Vec<String> {
    let c = &meta["config"];
    let f = c["F"].as_u64().expect("meta.json config.F");
    let mut sets = vec![format!("model.sample_per_seq={}", f + 1)];
    sets.extend(golden_unet_model_sets(c, "meta.json config"));
    sets.into_iter()
        .flat_map(|s| ["--set".to_string(), s])
        .collect()
}

fn import(out: &Path, preset: &Path, extra: &[&str]) -> std::process::Output {
    let mut a = args(&["import-avdc"]);
    a.push(p(&golden("avdc-checkpoint/model-1.pt")));
    a.extend(["--config".into(), p(preset), "--out".into(), p(out)]);
    a.extend(args(extra));
    run("avdc-train", &a)
}

fn assert_close(got: &[f32], want: &[f32], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let max_ref = want.iter().fold(0f32, |m, x| m.max(x.abs()));
    let tol = 1e-4 * max_ref.max(1.0);
    let worst = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(worst <= tol, "{what}: max |diff| {worst} > {tol}");
}

#[test]
fn import_avdc_reproduces_the_original_outputs() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("imported");
    let preset = root().join("tests/fixtures/avdc-checkpoint-micro.toml");
    let meta = meta();
    let sets = model_overrides(&meta);
    let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
    // The saved trainer step (meta.json ema_state.step; 130 in the shipped set).
    let step = meta["ema_state"]["step"][0]
        .as_u64()
        .expect("meta.json ema_state.step");
    let t = expect_code(&import(&out, &preset, &sets), 0, "import");
    assert!(t.contains(&format!("step {step}")), "{t}");
    assert_eq!(latest_step(&out), step);

    let inputs = TensorFile::read(&golden("avdc-checkpoint/inputs.safetensors")).unwrap();
    let outputs = TensorFile::read(&golden("avdc-checkpoint/outputs.safetensors")).unwrap();
    let device = Device::flex();
    let (ns, net) = f32s(&inputs, "net_input");
    let (ts, tok) = f32s(&inputs, "text_tokens");
    let t = match &inputs.tensors["t"].data {
        TensorData::I64(v) => v.clone(),
        other => panic!("t: {other:?}"),
    };
    match &outputs.tensors["step"].data {
        TensorData::I64(v) => assert_eq!(v, &vec![step as i64]),
        other => panic!("step: {other:?}"),
    }
    for (choice, key, params) in [
        (WeightsChoice::Ema, "ema_output", "ema_param."),
        (WeightsChoice::Online, "online_output", "online_param."),
    ] {
        let m = open_checkpoint(&out, choice, &[], &device).unwrap();
        assert_eq!(m.state.step, step);
        let x = Tensor::<4>::from_data(
            BurnData::new(net.clone(), [ns[0], ns[1], ns[2], ns[3]]),
            &device,
        );
        let tt = Tensor::<1, Int>::from_data(BurnData::new(t.clone(), [t.len()]), &device);
        let tk = Tensor::<3>::from_data(BurnData::new(tok.clone(), [ts[0], ts[1], ts[2]]), &device);
        let y = m.model.forward_net_input(x, tt, tk).unwrap();
        let (ys, want) = f32s(&outputs, key);
        assert_eq!(y.dims().to_vec(), ys, "{key} shape");
        assert_close(&y.into_data().try_to_vec::<f32>().unwrap(), &want, key);
        // Per-tensor check: the imported parameters are the checkpoint's, bit for bit.
        let exported = m.model.export_tensors().unwrap();
        let mut checked = 0;
        for (name, reference) in outputs
            .tensors
            .iter()
            .filter(|(k, _)| k.starts_with(params))
        {
            let short = &name[params.len()..];
            let got = exported
                .get(short)
                .unwrap_or_else(|| panic!("imported model lacks {short}"));
            assert_eq!(got.shape, reference.shape, "{name}");
            assert!(got.data == reference.as_f32().unwrap(), "{name} differs");
            checked += 1;
        }
        // Every `<prefix><name>` reference of outputs.safetensors (6 in the shipped set).
        assert!(
            checked > 0,
            "outputs.safetensors has no {params} references"
        );
    }
    // Adam moments by opt index: every `adam_exp_avg.<name>` / `adam_exp_avg_sq.<name>` reference (the shipped
    // set: input_blocks.0.0.temporal_conv.weight, opt index 43), imported under the parameter's name.
    let opt = TensorFile::read(&ckpt(&out, step).join("optimizer.safetensors")).unwrap();
    let mut moments = 0;
    for (key, _) in outputs.tensors.iter() {
        for m in ["exp_avg_sq", "exp_avg"] {
            let Some(name) = key.strip_prefix(&format!("adam_{m}.")) else {
                continue;
            };
            let (_, want) = f32s(&outputs, key);
            let (_, got) = f32s(&opt, &format!("{m}/unet.{name}"));
            assert!(got == want, "{m} of {name} differs");
            assert_eq!(
                opt.tensors[&format!("step/unet.{name}")].data,
                TensorData::I64(vec![step as i64])
            );
            moments += 1;
        }
    }
    assert!(moments > 0, "outputs.safetensors has no adam_* references");

    // Wrong presets fail by name: a mis-shaped tensor (tiny-cpu: 512-wide tokens) and a missing one
    // (one more ResBlock per level needs `input_blocks.<k+1>.*` as a ResBlock, which the file lacks; k = 1 in
    // the shipped set).
    let o = import(&tmp.path().join("bad1"), &tiny_preset(), &[]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("task_attnpool.0.latents"), "{}", text(&o));
    let k = meta["config"]["num_res_blocks"]
        .as_u64()
        .expect("meta.json config.num_res_blocks");
    let more = format!("model.num_res_blocks={}", k + 1);
    let mut bad = sets.clone();
    bad.extend(["--set", more.as_str()]);
    let o = import(&tmp.path().join("bad2"), &preset, &bad);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(
        text(&o).contains(&format!("input_blocks.{}", k + 1)),
        "{}",
        text(&o)
    );
    assert!(!tmp.path().join("bad1/checkpoints/latest").exists());
}
