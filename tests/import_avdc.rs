//! `avdc-train import-avdc` on a checkpoint written by AVDC's own `Trainer.save`
//! (`$AVDC_GOLDEN_DIR/avdc-checkpoint/model-1.pt`, see its README.md), with the matching micro preset
//! `tests/fixtures/avdc-checkpoint-micro.toml`. The imported EMA and online weights must reproduce the fixture's
//! outputs of the original network:
//! ```python
//! ema_output    = EMA-UnetMW(net_input, t, text_tokens)      # ckpt['ema']['ema_model.model.unet.*']
//! online_output = UnetMW(net_input, t, text_tokens)          # ckpt['model']['model.unet.*']
//! ```
//! Tolerance: abs 1e-4, or 1e-4 relative to max |reference| when that exceeds 1 (the f32-port tolerance of
//! `unet-tiny/README.md`; this README gives none). Parameters and Adam moments must be bit-equal (a copy).

mod train_support;

use std::path::Path;

use avdc_checkpoints::tensors::{TensorData, TensorFile};
use avdc_train::trainer::load::{WeightsChoice, open_checkpoint};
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

fn import(out: &Path, preset: &Path, extra: &[&str]) -> std::process::Output {
    let mut a = args(&["import-avdc"]);
    a.push(p(&golden("avdc-checkpoint/model-1.pt")));
    a.extend(["--preset".into(), p(preset), "--out".into(), p(out)]);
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
    let t = expect_code(&import(&out, &preset, &[]), 0, "import");
    assert!(t.contains("step 130"), "{t}");
    assert_eq!(latest_step(&out), 130);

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
        TensorData::I64(v) => assert_eq!(v, &vec![130]),
        other => panic!("step: {other:?}"),
    }
    for (choice, key, params) in [
        (WeightsChoice::Ema, "ema_output", "ema_param."),
        (WeightsChoice::Online, "online_output", "online_param."),
    ] {
        let m = open_checkpoint(&out, choice, &device).unwrap();
        assert_eq!(m.state.step, 130);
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
        assert_eq!(checked, 6, "{params} references");
    }
    // Adam moments by opt index (input_blocks.0.0.temporal_conv.weight is index 43).
    let opt = TensorFile::read(&ckpt(&out, 130).join("optimizer.safetensors")).unwrap();
    for m in ["exp_avg", "exp_avg_sq"] {
        let name = "input_blocks.0.0.temporal_conv.weight";
        let (_, want) = f32s(&outputs, &format!("adam_{m}.{name}"));
        let (_, got) = f32s(&opt, &format!("{m}/unet.{name}"));
        assert!(got == want, "{m} of {name} differs");
    }
    assert_eq!(
        opt.tensors["step/unet.input_blocks.0.0.temporal_conv.weight"].data,
        TensorData::I64(vec![130])
    );

    // Wrong presets fail by name: a mis-shaped tensor (tiny-cpu: 512-wide tokens) and a missing one
    // (two ResBlocks per level need `input_blocks.2.*`, which the file lacks).
    let o = import(&tmp.path().join("bad1"), &tiny_preset(), &[]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("task_attnpool.0.latents"), "{}", text(&o));
    let o = import(
        &tmp.path().join("bad2"),
        &preset,
        &["--set", "model.num_res_blocks=2"],
    );
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("input_blocks.2"), "{}", text(&o));
    assert!(!tmp.path().join("bad1/checkpoints/latest").exists());
}
