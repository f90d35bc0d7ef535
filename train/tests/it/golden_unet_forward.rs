//! Parity of the burn UNet with AVDC's PyTorch `UNetModel` (dims=3) + Perceiver on the unet-tiny
//! fixture: weights loaded by their state-dict names, the forward output and every stored
//! intermediate, the per-block statistics of meta.json, and strict loading / export round trips.
//!
//! Fixture: `$AVDC_GOLDEN_DIR/unet-tiny` (default `testdata/golden`); see
//! its README.md. The reference values were produced by (README "Files"):
//! ```python
//! torch.manual_seed(1251); unet = UNetModel(image_size=(16, 24), in_channels=6, model_channels=32,
//!     out_channels=3, num_res_blocks=1, attention_resolutions=(2,), channel_mult=(1, 2), dims=3,
//!     task_tokens=True, task_token_channels=64, num_head_channels=16, ...)   # + perturbed norms
//! net_input = torch.cat([x_t, x_cond], 1)
//! output = UnetMW.forward(net_input, t, text_tokens)  # hooks record the intermediates
//! ```
//! Tolerance (README "Suggested tolerances for an f32 port"): forward and intermediates abs 1e-4,
//! or 1e-4 relative to the tensor's max |value| when that exceeds 1 (f32 vs f64 differ by 2e-6).

use std::collections::HashMap;
use std::path::PathBuf;

use avdc_train::model::{AvdcUnet, HostTensor, Trace, UnetConfig, WeightsError};
use burn::tensor::{Device, Int, Tensor, TensorData};
use safetensors::{Dtype, SafeTensors};

use crate::diffusion_fixtures;
use crate::unet_fixture;

use unet_fixture::{meta, usizes};

fn fixture(file: &str) -> PathBuf {
    diffusion_fixtures::fixture_path(&format!("unet-tiny/{file}"))
}

fn read_bytes(file: &str) -> Vec<u8> {
    let path = fixture(file);
    std::fs::read(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
}

/// Every F32 tensor of a safetensors file.
fn read_f32(file: &str) -> HashMap<String, HostTensor> {
    let bytes = read_bytes(file);
    let st = SafeTensors::deserialize(&bytes).expect("valid safetensors");
    st.iter()
        .filter(|(_, v)| v.dtype() == Dtype::F32)
        .map(|(name, v)| {
            let data = v
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            let shape = v.shape().to_vec();
            (name.to_string(), HostTensor { shape, data })
        })
        .collect()
}

fn read_i64(file: &str, name: &str) -> Vec<i64> {
    let bytes = read_bytes(file);
    let st = SafeTensors::deserialize(&bytes).expect("valid safetensors");
    let v = st
        .tensor(name)
        .unwrap_or_else(|_| panic!("{file}: no tensor {name}"));
    assert_eq!(v.dtype(), Dtype::I64, "{file}:{name} dtype");
    v.data()
        .chunks_exact(8)
        .map(|b| i64::from_le_bytes(b.try_into().expect("8 bytes")))
        .collect()
}

fn tensor<const D: usize>(t: &HostTensor, device: &Device) -> Tensor<D> {
    let shape: [usize; D] = t.shape.clone().try_into().expect("rank");
    Tensor::from_data(TensorData::new(t.data.clone(), shape), device)
}

fn loaded_model(device: &Device) -> (UnetConfig, AvdcUnet) {
    (unet_fixture::config(&meta()), unet_fixture::model(device))
}

struct Inputs {
    x_t: Tensor<4>,
    x_cond: Tensor<4>,
    net_input: Tensor<4>,
    t: Tensor<1, Int>,
    tokens: Tensor<3>,
}

fn inputs(device: &Device) -> Inputs {
    let f = read_f32("inputs.safetensors");
    let get = |k: &str| {
        f.get(k)
            .unwrap_or_else(|| panic!("inputs.safetensors: no {k}"))
    };
    let t = read_i64("inputs.safetensors", "t");
    let n = t.len();
    Inputs {
        x_t: tensor(get("x_t"), device),
        x_cond: tensor(get("x_cond"), device),
        net_input: tensor(get("net_input"), device),
        t: Tensor::from_data(TensorData::new(t, [n]), device),
        tokens: tensor(get("text_tokens"), device),
    }
}

fn host(data: &TensorData) -> (Vec<usize>, Vec<f32>) {
    let values = data.clone().try_into_vec_as::<f32>().expect("f32 readback");
    (data.shape().to_vec(), values)
}

/// Max abs error, checked against abs 1e-4 · max(1, max|expected|).
fn assert_close(name: &str, shape: &[usize], got: &[f32], want: &HostTensor) {
    assert_eq!(shape, want.shape.as_slice(), "{name}: shape");
    let scale = want.data.iter().fold(1f32, |m, v| m.max(v.abs()));
    let (mut worst, mut at) = (0f32, 0);
    for (i, (g, w)) in got.iter().zip(&want.data).enumerate() {
        let e = (g - w).abs();
        if e > worst || e.is_nan() {
            (worst, at) = (e, i);
        }
    }
    eprintln!("{name}: max abs error {worst:.2e} (max |want| {scale:.3})");
    assert!(
        worst <= crate::test_device::tol(1e-4) * scale,
        "{name}: max abs error {worst:e} at {at} (got {}, want {}), tolerance {:e}",
        got[at],
        want.data[at],
        crate::test_device::tol(1e-4) * scale
    );
}

#[test]
fn golden_unet_forward_output_and_intermediates() {
    let device = crate::test_device::device();
    let (_, model) = loaded_model(&device);
    let inp = inputs(&device);
    let mut trace = Trace::default();
    let v = model
        .forward_traced(inp.x_t, inp.x_cond, inp.t, inp.tokens, Some(&mut trace))
        .expect("fixture shapes are valid");

    let expected = read_f32("outputs.safetensors");
    assert!(
        expected.contains_key("output"),
        "outputs.safetensors: no `output`"
    );
    // `output` = UnetMW.forward(net_input, t, text_tokens): [B, 3F, H, W], frame-major.
    let (shape, got) = host(&v.to_data());
    assert_close("output", &shape, &got, &expected["output"]);
    // Every intermediate the fixture stores (unet_input_5d, timestep_sinusoid, time_embed,
    // perceiver_out, task_proj_tokens, task_mean, emb, input_blocks.N, middle_block,
    // output_blocks.N, unet_output_5d) must be recorded and match.
    let mut names: Vec<&String> = expected.keys().collect();
    names.sort();
    for name in names {
        let data = trace
            .tensors
            .get(name.as_str())
            .unwrap_or_else(|| panic!("forward trace has no `{name}`"));
        let (shape, got) = host(data);
        assert_close(name, &shape, &got, &expected[name]);
    }

    // meta.json block_stats: shape, sum, abs-sum and the first 8 values of every block, including
    // those outputs.safetensors leaves out (input_blocks.1, .2, output_blocks.1..3). Sums over N
    // elements are checked to 1e-4 of the reference abs-sum (a mean error ≤ 1e-4 of the mean |x|).
    let meta = meta();
    let stats = meta["block_stats"].as_object().expect("block_stats object");
    // "for *every* block": each `input_blocks.N` / `middle_block` / `output_blocks.N` of param_shapes.
    let mut blocks: Vec<String> = meta["param_shapes"]
        .as_object()
        .expect("param_shapes")
        .keys()
        .filter_map(|k| {
            let mut parts = k.split('.');
            match parts.next()? {
                "middle_block" => Some("middle_block".to_string()),
                b @ ("input_blocks" | "output_blocks") => Some(format!("{b}.{}", parts.next()?)),
                _ => None,
            }
        })
        .collect();
    blocks.sort();
    blocks.dedup();
    for b in &blocks {
        assert!(stats.contains_key(b), "block_stats lacks {b}");
    }
    for (name, s) in stats {
        let data = trace
            .tensors
            .get(name.as_str())
            .unwrap_or_else(|| panic!("forward trace has no `{name}` (block_stats)"));
        let (shape, got) = host(data);
        assert_eq!(shape, usizes(&s["shape"]), "{name}: shape");
        let sum: f64 = got.iter().map(|&x| f64::from(x)).sum();
        let abs_sum: f64 = got.iter().map(|&x| f64::from(x).abs()).sum();
        let want_sum = s["sum"].as_f64().expect("sum");
        let want_abs = s["abs_sum"].as_f64().expect("abs_sum");
        let tol = f64::from(crate::test_device::tol(1e-4)) * want_abs;
        assert!(
            (sum - want_sum).abs() <= tol,
            "{name}: sum {sum} vs {want_sum}"
        );
        assert!(
            (abs_sum - want_abs).abs() <= tol,
            "{name}: abs_sum {abs_sum} vs {want_abs}"
        );
        let first8: Vec<f32> = s["first8"]
            .as_array()
            .expect("first8")
            .iter()
            .map(|x| x.as_f64().expect("float") as f32)
            .collect();
        let want = HostTensor {
            shape: vec![8],
            data: first8,
        };
        assert_close(&format!("{name}[..8]"), &[8], &got[..8], &want);
    }
}

#[test]
fn golden_unet_forward_net_input_matches_the_split_call() {
    // UnetMW.forward takes cat([x_t, x_cond], 1); both entry points must give the stored output.
    let device = crate::test_device::device();
    let (_, model) = loaded_model(&device);
    let inp = inputs(&device);
    let v = model
        .forward_net_input(inp.net_input, inp.t, inp.tokens)
        .expect("fixture shapes are valid");
    let expected = read_f32("outputs.safetensors");
    let (shape, got) = host(&v.to_data());
    assert_close("output (net_input)", &shape, &got, &expected["output"]);
}

#[test]
fn golden_unet_param_names_and_shapes_match_the_state_dict() {
    // meta.json param_shapes = {k: list(v.shape) for k, v in UNetModel.state_dict().items()}.
    let meta = meta();
    let cfg = unet_fixture::config(&meta);
    let model = AvdcUnet::new(&cfg, &Device::flex(), 0).expect("valid config");
    let ours: HashMap<String, Vec<usize>> = model
        .param_infos()
        .into_iter()
        .map(|p| (p.name, p.shape))
        .collect();
    let theirs: HashMap<String, Vec<usize>> = meta["param_shapes"]
        .as_object()
        .expect("param_shapes")
        .iter()
        .map(|(k, v)| (k.clone(), usizes(v)))
        .collect();
    let mut missing: Vec<_> = theirs.keys().filter(|k| !ours.contains_key(*k)).collect();
    let mut extra: Vec<_> = ours.keys().filter(|k| !theirs.contains_key(*k)).collect();
    missing.sort();
    extra.sort();
    assert!(
        missing.is_empty() && extra.is_empty(),
        "missing {missing:?}, extra {extra:?}"
    );
    for (k, shape) in &theirs {
        assert_eq!(&ours[k], shape, "{k}");
    }
    let total: usize = ours.values().map(|s| s.iter().product::<usize>()).sum();
    assert_eq!(
        total as u64,
        meta["num_params"].as_u64().expect("num_params")
    );
}

#[test]
fn golden_unet_export_and_safetensors_round_trip_are_exact() {
    let device = crate::test_device::device();
    let (cfg, model) = loaded_model(&device);
    let stored = read_f32("weights.safetensors");
    let exported = model.export_tensors().expect("export");
    assert_eq!(exported.len(), stored.len());
    for (k, t) in &exported {
        assert_eq!(
            Some(t),
            stored.get(k),
            "{k}: exported tensor differs from the file"
        );
    }

    // Save with the checkpoint prefix, reload through it: bit-identical, forward identical.
    let path = std::env::temp_dir().join(format!(
        "avdc-unet-roundtrip-{}.safetensors",
        std::process::id()
    ));
    model
        .save_safetensors(&path, "model.unet.")
        .expect("save safetensors");
    let reloaded = AvdcUnet::new(&cfg, &device, 1)
        .expect("valid config")
        .load_safetensors(&path, "model.unet.");
    std::fs::remove_file(&path).expect("remove temp file");
    let reloaded = reloaded.expect("reload with prefix");
    assert_eq!(reloaded.export_tensors().expect("export"), exported);
}

#[test]
fn golden_unet_loading_is_strict_and_names_the_tensor() {
    let meta = meta();
    let cfg = unet_fixture::config(&meta);
    let device = Device::flex();
    let fresh = || AvdcUnet::new(&cfg, &device, 0).expect("valid config");
    let weights = read_f32("weights.safetensors");

    // Names and shapes from meta.json param_shapes: a temporal conv of the first ResBlock, and the
    // middle block's attention qkv (README: attention "always in the middle block", Conv1d k=1).
    let shape_of = |k: &str| {
        usizes(
            meta["param_shapes"]
                .get(k)
                .unwrap_or_else(|| panic!("meta.json param_shapes lacks {k}")),
        )
    };
    let key = "input_blocks.1.0.in_layers.2.temporal_conv.weight";
    let mut missing = weights.clone();
    missing.remove(key);
    match fresh().load_tensors(missing, "") {
        Err(WeightsError::Missing { name, expected }) => {
            assert_eq!(name, key);
            assert_eq!(expected, shape_of(key));
        }
        other => panic!("expected Missing, got {other:?}"),
    }

    let mut extra = weights.clone();
    extra.insert(
        "middle_block.3.qkv.weight".into(),
        HostTensor {
            shape: vec![1],
            data: vec![0.0],
        },
    );
    match fresh().load_tensors(extra, "") {
        Err(WeightsError::Unexpected { name }) => assert_eq!(name, "middle_block.3.qkv.weight"),
        other => panic!("expected Unexpected, got {other:?}"),
    }

    let mut reshaped = weights.clone();
    let qkv = "middle_block.1.qkv.weight";
    let t = reshaped.get_mut(qkv).expect("qkv in weights");
    let want = shape_of(qkv);
    assert_eq!(want.last(), Some(&1), "{qkv}: Conv1d with k=1");
    let squeezed = want[..want.len() - 1].to_vec();
    t.shape = squeezed.clone();
    match fresh().load_tensors(reshaped, "") {
        Err(WeightsError::Shape {
            name,
            expected,
            found,
        }) => {
            assert_eq!(name, qkv);
            assert_eq!(expected, want);
            assert_eq!(found, squeezed);
        }
        other => panic!("expected Shape, got {other:?}"),
    }

    // A checkpoint dictionary: keys under the prefix must match, keys outside it are ignored.
    let mut ckpt: HashMap<String, HostTensor> = weights
        .into_iter()
        .map(|(k, v)| (format!("ema_model.model.unet.{k}"), v))
        .collect();
    ckpt.insert(
        "ema_model.betas".into(),
        HostTensor {
            shape: vec![1],
            data: vec![0.5],
        },
    );
    let err = fresh()
        .load_tensors(ckpt.clone(), "model.unet.")
        .unwrap_err();
    assert!(
        matches!(err, WeightsError::Missing { ref name, .. } if name.starts_with("model.unet."))
    );
    fresh()
        .load_tensors(ckpt, "ema_model.model.unet.")
        .expect("EMA prefix loads, schedule buffers ignored");
}
