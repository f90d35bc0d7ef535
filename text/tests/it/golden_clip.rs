//! Parity of `ClipTextModel` with HF `CLIPTextModel` on the `clip-tiny` fixture (README: tolerance abs 1e-4 in
//! f32; observed f32-vs-f64 1.5e-6, output |max| 3.04).

use crate::common;

use avdc_text::weights::SafetensorsSource;
use avdc_text::{ClipTextConfig, ClipTextModel, TextError, TokenBatch};
use burn::tensor::Device;
use common::*;

const TOL: f32 = 1e-4;

fn model(cfg: ClipTextConfig) -> ClipTextModel {
    let mut src = SafetensorsSource::open(&fixture("clip-tiny/weights.safetensors")).unwrap();
    ClipTextModel::from_source(cfg, &mut src, &Device::flex()).unwrap()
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
    // Every field we read equals config.json's own value (HF CLIPTextConfig keys), and the weights agree with it:
    // token_embedding [vocab_size, hidden_size], position_embedding [max_position_embeddings, hidden_size],
    // fc1 [intermediate_size, hidden_size], one `layers.N` per hidden layer; the parameter count is meta.json
    // num_params.
    let cfg = config();
    let raw = read_json("clip-tiny/config.json");
    let u = |k: &str| json_usize(&raw[k], &format!("config.json {k}"));
    assert_eq!(
        (cfg.vocab_size, cfg.hidden_size, cfg.intermediate_size),
        (u("vocab_size"), u("hidden_size"), u("intermediate_size"))
    );
    assert_eq!(
        (
            cfg.num_hidden_layers,
            cfg.num_attention_heads,
            cfg.max_position_embeddings
        ),
        (
            u("num_hidden_layers"),
            u("num_attention_heads"),
            u("max_position_embeddings")
        )
    );
    assert_eq!(
        (cfg.hidden_act.as_str(), cfg.layer_norm_eps),
        (
            raw["hidden_act"].as_str().expect("config.json hidden_act"),
            raw["layer_norm_eps"]
                .as_f64()
                .expect("config.json layer_norm_eps")
        )
    );
    assert_eq!(
        (
            cfg.bos_token_id as usize,
            cfg.eos_token_id as usize,
            cfg.pad_token_id as usize
        ),
        (u("bos_token_id"), u("eos_token_id"), u("pad_token_id"))
    );
    let w = listing("clip-tiny/weights.safetensors");
    let shape = |n: &str| {
        w.iter()
            .find(|(k, _)| k == n)
            .unwrap_or_else(|| panic!("weights.safetensors: no {n}"))
            .1
            .clone()
    };
    let e = "text_model.embeddings";
    assert_eq!(
        shape(&format!("{e}.token_embedding.weight")),
        [cfg.vocab_size, cfg.hidden_size]
    );
    assert_eq!(
        shape(&format!("{e}.position_embedding.weight")),
        [cfg.max_position_embeddings, cfg.hidden_size]
    );
    let last = cfg.num_hidden_layers - 1;
    assert_eq!(
        shape(&format!("text_model.encoder.layers.{last}.mlp.fc1.weight")),
        [cfg.intermediate_size, cfg.hidden_size]
    );
    let layer = format!("text_model.encoder.layers.{}.", cfg.num_hidden_layers);
    assert!(
        !w.iter().any(|(k, _)| k.starts_with(&layer)),
        "weights.safetensors has more layers than config.json"
    );
    let meta = read_json("clip-tiny/meta.json");
    assert_eq!(
        cfg.num_params() as u64,
        meta["num_params"].as_u64().unwrap()
    );
    let stored: usize = w.iter().map(|(_, s)| s.iter().product::<usize>()).sum();
    assert_eq!(
        cfg.num_params(),
        stored,
        "parameters in weights.safetensors"
    );
}

#[test]
fn golden_clip_last_hidden_state_and_pooler() {
    // out = CLIPTextModel(input_ids, attention_mask=attention_mask); last_hidden_state [B,L,D],
    // pooler_output = last_hidden_state[arange(B), eos_index] with eos_index = first position == eos_token_id.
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
    // out77 = CLIPTextModel(input_ids_pad77, attention_mask_pad77).last_hidden_state [B,77,D] (77: CLIP's
    // context length, at most config.json max_position_embeddings; B, L, D and the width are read from the tensors).
    // README: out77[:, :L] equals the batch-longest output up to 1.2e-6, which is what makes the offline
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
    let [b, l, _] = longest.dims();
    let width = out77.dims()[1];
    assert!(
        width >= l && width <= config().max_position_embeddings,
        "pad-77 width {width}: at least the batch-longest {l}, at most max_position_embeddings"
    );
    let sliced = out77.slice([0..b, 0..l]);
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

    // Drop one key (fc1 of the last layer).
    let cfg = config();
    let dropped = format!(
        "text_model.encoder.layers.{}.mlp.fc1.weight",
        cfg.num_hidden_layers - 1
    );
    let kept: Vec<(String, safetensors::tensor::TensorView)> = st
        .tensors()
        .into_iter()
        .filter(|(n, _)| *n != dropped)
        .collect();
    let path = dir.path().join("missing.safetensors");
    safetensors::serialize_to_file(kept, None, &path).unwrap();
    let mut src = SafetensorsSource::open(&path).unwrap();
    match ClipTextModel::from_source(config(), &mut src, &Device::flex()) {
        Err(TextError::MissingTensor { name, .. }) => assert_eq!(name, dropped),
        other => panic!("expected MissingTensor, got {other:?}"),
    }

    // A config wider than the checkpoint: the first tensor with the wrong shape is named with both shapes.
    let mut src = SafetensorsSource::open(&fixture("clip-tiny/weights.safetensors")).unwrap();
    let wide = ClipTextConfig {
        hidden_size: 2 * cfg.hidden_size,
        ..config()
    };
    match ClipTextModel::from_source(wide, &mut src, &Device::flex()) {
        Err(TextError::TensorShape {
            name,
            expected,
            found,
            ..
        }) => {
            assert_eq!(name, "text_model.embeddings.token_embedding.weight");
            assert_eq!(
                (expected, found),
                (
                    vec![cfg.vocab_size, 2 * cfg.hidden_size],
                    vec![cfg.vocab_size, cfg.hidden_size]
                )
            );
        }
        other => panic!("expected TensorShape, got {other:?}"),
    }
}
