//! Parity of `ClipTextModel` with HF `CLIPTextModel` on the `clip-tiny` fixture (README: tolerance abs 1e-4 in
//! f32; observed f32-vs-f64 1.5e-6, output |max| 3.04).

mod common;

use avdc_text::weights::SafetensorsSource;
use avdc_text::{ClipTextConfig, ClipTextModel, TextError, TokenBatch};
use burn::tensor::Device;
use common::*;

const TOL: f32 = 1e-4;

fn model(cfg: ClipTextConfig) -> ClipTextModel {
    let mut src = SafetensorsSource::open(&fixture("clip-tiny/weights.safetensors")).unwrap();
    ClipTextModel::from_source(cfg, &mut src, &Device::default()).unwrap()
}

fn config() -> ClipTextConfig {
    ClipTextConfig::from_json_file(&fixture("clip-tiny/config.json")).unwrap()
}

fn inputs(ids: &str, mask: &str) -> TokenBatch {
    let bytes = read_bytes("clip-tiny/inputs.safetensors");
    let f = "clip-tiny/inputs.safetensors";
    TokenBatch::new(
        rows_u32(&tensor(&bytes, f, ids)),
        rows_u32(&tensor(&bytes, f, mask)),
    )
    .unwrap()
}

fn output(name: &str) -> Loaded {
    tensor(
        &read_bytes("clip-tiny/outputs.safetensors"),
        "clip-tiny/outputs.safetensors",
        name,
    )
}

#[test]
fn golden_clip_config_parses_as_hf() {
    // config.json: vocab 1000, hidden 64, intermediate 128, 2 layers, 4 heads, 77 positions, quick_gelu, eps 1e-5,
    // bos 998, eos 999; 136,000 parameters (meta.json num_params).
    let cfg = config();
    assert_eq!(
        (cfg.vocab_size, cfg.hidden_size, cfg.intermediate_size),
        (1000, 64, 128)
    );
    assert_eq!(
        (
            cfg.num_hidden_layers,
            cfg.num_attention_heads,
            cfg.max_position_embeddings
        ),
        (2, 4, 77)
    );
    assert_eq!(
        (cfg.hidden_act.as_str(), cfg.layer_norm_eps),
        ("quick_gelu", 1e-5)
    );
    assert_eq!(
        (cfg.bos_token_id, cfg.eos_token_id, cfg.pad_token_id),
        (998, 999, 999)
    );
    let meta = read_json("clip-tiny/meta.json");
    assert_eq!(
        cfg.num_params() as u64,
        meta["num_params"].as_u64().unwrap()
    );
}

#[test]
fn golden_clip_last_hidden_state_and_pooler() {
    // out = CLIPTextModel(input_ids, attention_mask=attention_mask); last_hidden_state [3,12,64],
    // pooler_output = last_hidden_state[arange(B), eos_index] with eos_index = first position == eos_token_id (999).
    let m = model(config());
    let out = m.forward(&inputs("input_ids", "attention_mask")).unwrap();
    let want = output("last_hidden_state");
    assert_eq!(dims(&out.last_hidden_state), want.shape);
    let d = max_abs_diff(&to_vec(out.last_hidden_state), &want.f32);
    eprintln!("last_hidden_state max abs diff: {d:e}");
    assert!(d < TOL, "last_hidden_state max abs diff {d}");

    let eos = output("eos_index");
    assert_eq!(
        out.eos_index.iter().map(|&e| e as i64).collect::<Vec<_>>(),
        eos.i64
    );
    let pooled = output("pooler_output");
    assert_eq!(dims(&out.pooler_output), pooled.shape);
    let d = max_abs_diff(&to_vec(out.pooler_output), &pooled.f32);
    eprintln!("pooler_output max abs diff: {d:e}");
    assert!(d < TOL, "pooler_output max abs diff {d}");
}

#[test]
fn golden_clip_legacy_eos_rule_gives_the_same_pooling() {
    // HF: eos_token_id == 2 → pooled at argmax(input_ids). On these inputs it equals the first-eos rule
    // (meta.json eos_first_equals_argmax = true), as for real CLIP where 49407 is the largest id.
    assert!(
        read_json("clip-tiny/meta.json")["eos_first_equals_argmax"]
            .as_bool()
            .unwrap()
    );
    let m = model(ClipTextConfig {
        eos_token_id: 2,
        ..config()
    });
    let out = m.forward(&inputs("input_ids", "attention_mask")).unwrap();
    let eos = output("eos_index");
    assert_eq!(
        out.eos_index.iter().map(|&e| e as i64).collect::<Vec<_>>(),
        eos.i64
    );
    let d = max_abs_diff(&to_vec(out.pooler_output), &output("pooler_output").f32);
    eprintln!("pooler_output (argmax rule) max abs diff: {d:e}");
    assert!(d < TOL, "pooler_output (argmax rule) max abs diff {d}");
}

#[test]
fn golden_clip_pad77_and_faithful_precompute() {
    // out77 = CLIPTextModel(input_ids_pad77, attention_mask_pad77).last_hidden_state [3,77,64].
    // README: out77[:, :12] equals the batch-longest output up to 1.2e-6, which is what makes the offline
    // "encode padded to 77 once, slice to the batch max L" cache exact.
    let m = model(config());
    let out77 = m
        .forward(&inputs("input_ids_pad77", "attention_mask_pad77"))
        .unwrap()
        .last_hidden_state;
    let want77 = output("last_hidden_state_pad77");
    assert_eq!(dims(&out77), want77.shape);
    let d = max_abs_diff(&to_vec(out77.clone()), &want77.f32);
    eprintln!("last_hidden_state_pad77 max abs diff: {d:e}");
    assert!(d < TOL, "last_hidden_state_pad77 max abs diff {d}");

    let longest = m
        .forward(&inputs("input_ids", "attention_mask"))
        .unwrap()
        .last_hidden_state;
    let l = longest.dims()[1];
    let sliced = out77.slice([0..3, 0..l]);
    let d_self = max_abs_diff(&to_vec(sliced.clone()), &to_vec(longest));
    eprintln!("pad-77 slice vs batch-longest (ours) max abs diff: {d_self:e}");
    assert!(
        d_self < 1e-5,
        "pad-77 slice vs batch-longest (ours) max abs diff {d_self}"
    );
    let d_golden = max_abs_diff(&to_vec(sliced), &output("last_hidden_state").f32);
    eprintln!("pad-77 slice vs golden batch-longest max abs diff: {d_golden:e}");
    assert!(
        d_golden < TOL,
        "pad-77 slice vs golden batch-longest max abs diff {d_golden}"
    );
}

#[test]
fn golden_clip_without_padding_mask() {
    // CLIPTextModel(input_ids) with no attention_mask: causal mask only; real positions unchanged, pad positions
    // differ by up to 1.99 (meta.json) — so passing the mask, as AVDC does, matters.
    let m = model(config());
    let masked = inputs("input_ids", "attention_mask");
    let ones = masked
        .attention_mask
        .iter()
        .map(|r| vec![1; r.len()])
        .collect();
    let nomask = TokenBatch::new(masked.input_ids.clone(), ones).unwrap();
    let out = m.forward(&nomask).unwrap().last_hidden_state;
    let want = output("last_hidden_state_nomask");
    let d = max_abs_diff(&to_vec(out.clone()), &want.f32);
    eprintln!("last_hidden_state_nomask max abs diff: {d:e}");
    assert!(d < TOL, "last_hidden_state_nomask max abs diff {d}");
    let with_mask = to_vec(m.forward(&masked).unwrap().last_hidden_state);
    let pad_diff = max_abs_diff(&to_vec(out), &with_mask);
    assert!(
        pad_diff > 0.1,
        "the padding mask should change pad positions (diff {pad_diff})"
    );
}

#[test]
fn golden_clip_missing_and_misshaped_weights_are_named() {
    let bytes = read_bytes("clip-tiny/weights.safetensors");
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let dir = tempfile::tempdir().unwrap();

    // Drop one key.
    let dropped = "text_model.encoder.layers.1.mlp.fc1.weight";
    let kept: Vec<(String, safetensors::tensor::TensorView)> = st
        .tensors()
        .into_iter()
        .filter(|(n, _)| n != dropped)
        .collect();
    let path = dir.path().join("missing.safetensors");
    safetensors::serialize_to_file(kept, None, &path).unwrap();
    let mut src = SafetensorsSource::open(&path).unwrap();
    match ClipTextModel::from_source(config(), &mut src, &Device::default()) {
        Err(TextError::MissingTensor { name, .. }) => assert_eq!(name, dropped),
        other => panic!("expected MissingTensor, got {other:?}"),
    }

    // A config wider than the checkpoint: the first tensor with the wrong shape is named with both shapes.
    let mut src = SafetensorsSource::open(&fixture("clip-tiny/weights.safetensors")).unwrap();
    let wide = ClipTextConfig {
        hidden_size: 128,
        ..config()
    };
    match ClipTextModel::from_source(wide, &mut src, &Device::default()) {
        Err(TextError::TensorShape {
            name,
            expected,
            found,
            ..
        }) => {
            assert_eq!(name, "text_model.embeddings.token_embedding.weight");
            assert_eq!((expected, found), (vec![1000, 128], vec![1000, 64]));
        }
        other => panic!("expected TensorShape, got {other:?}"),
    }
}
