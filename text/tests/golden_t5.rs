//! Parity of `T5EncoderModel` with HF `T5EncoderModel` on the `t5-tiny` fixture (README: tolerance abs 1e-4 in
//! f32; observed f32-vs-f64 1.1e-6, output |max| 3.77), and of the tokenizer with its golden ids.

mod common;

use avdc_text::weights::SafetensorsSource;
use avdc_text::{Padding, T5Config, T5EncoderModel, TextTokenizer, TokenBatch, TokenizerOptions};
use burn::tensor::Device;
use common::*;

const TOL: f32 = 1e-4;

fn config() -> T5Config {
    T5Config::from_json_file(&fixture("t5-tiny/config.json")).unwrap()
}

fn model() -> T5EncoderModel {
    let mut src = SafetensorsSource::open(&fixture("t5-tiny/weights.safetensors")).unwrap();
    T5EncoderModel::from_source(config(), &mut src, &Device::default()).unwrap()
}

fn inputs() -> TokenBatch {
    let f = "t5-tiny/inputs.safetensors";
    let bytes = read_bytes(f);
    TokenBatch::new(
        rows_u32(&tensor(&bytes, f, "input_ids")),
        rows_u32(&tensor(&bytes, f, "attention_mask")),
    )
    .unwrap()
}

fn output(name: &str) -> Loaded {
    tensor(
        &read_bytes("t5-tiny/outputs.safetensors"),
        "t5-tiny/outputs.safetensors",
        name,
    )
}

#[test]
fn golden_t5_config_is_relu_t5_base_family() {
    // config.json: d_model 64, d_kv 16, 4 heads, 2 layers, d_ff 128, relu, 32 buckets, max distance 128, eps 1e-6.
    let cfg = config();
    assert_eq!(
        (
            cfg.d_model,
            cfg.d_kv,
            cfg.num_heads,
            cfg.num_layers,
            cfg.d_ff
        ),
        (64, 16, 4, 2, 128)
    );
    assert_eq!(
        cfg.feed_forward().unwrap(),
        (avdc_text::Activation::Relu, false)
    );
    assert_eq!(
        (
            cfg.relative_attention_num_buckets,
            cfg.relative_attention_max_distance
        ),
        (32, 128)
    );
    // v1.1 parsing: "gated-gelu" → gelu_new (tanh) gated, as HF T5Config does.
    let v11 = T5Config::t5_v1_1_base();
    assert_eq!(
        v11.feed_forward().unwrap(),
        (avdc_text::Activation::GeluTanh, true)
    );
}

#[test]
fn golden_t5_position_bias_layer0() {
    // position_bias_layer0 = block[0].layer[0].SelfAttention.compute_bias(L, L)[0]  -> [4, 8, 8], no mask.
    let want = output("position_bias_layer0");
    let got = model().position_bias(want.shape[1]);
    assert_eq!(dims(&got)[1..], want.shape[..]);
    let d = max_abs_diff(&to_vec(got), &want.f32);
    eprintln!("position bias max abs diff: {d:e}");
    assert!(d < 1e-6, "position bias max abs diff {d}");
}

#[test]
fn golden_t5_last_hidden_state() {
    // T5EncoderModel(input_ids, attention_mask).last_hidden_state [5, 8, 64].
    let out = model().forward(&inputs()).unwrap();
    let want = output("last_hidden_state");
    assert_eq!(dims(&out), want.shape);
    let d = max_abs_diff(&to_vec(out), &want.f32);
    eprintln!("last_hidden_state max abs diff: {d:e}");
    assert!(d < TOL, "last_hidden_state max abs diff {d}");
}

#[test]
fn golden_t5_without_mask() {
    // T5EncoderModel(input_ids) with no attention mask.
    let b = inputs();
    let ones = b.attention_mask.iter().map(|r| vec![1; r.len()]).collect();
    let out = model()
        .forward(&TokenBatch::new(b.input_ids.clone(), ones).unwrap())
        .unwrap();
    let d = max_abs_diff(&to_vec(out), &output("last_hidden_state_nomask").f32);
    eprintln!("last_hidden_state_nomask max abs diff: {d:e}");
    assert!(d < TOL, "last_hidden_state_nomask max abs diff {d}");
}

#[test]
fn golden_t5_padding_then_slicing_is_exact() {
    // Pads are masked as keys, so padding further and slicing back reproduces the batch-longest output, T5 being
    // bidirectional notwithstanding (the relative bias depends on positions only). This is what the cache relies on.
    let m = model();
    let b = inputs();
    let short = to_vec(m.forward(&b).unwrap());
    let l = b.seq_len();
    let pad = |rows: &[Vec<u32>], v: u32| {
        rows.iter()
            .map(|r| {
                r.iter()
                    .copied()
                    .chain(std::iter::repeat_n(v, 20))
                    .collect()
            })
            .collect()
    };
    let long = TokenBatch::new(pad(&b.input_ids, 0), pad(&b.attention_mask, 0)).unwrap();
    let out = m.forward(&long).unwrap().slice([0..b.len(), 0..l]);
    let d = max_abs_diff(&to_vec(out), &short);
    eprintln!("padded-and-sliced vs batch-longest max abs diff: {d:e}");
    assert!(
        d < 1e-5,
        "padded-and-sliced vs batch-longest max abs diff {d}"
    );
}

#[test]
fn golden_t5_tokenizer_ids_and_batch() {
    // hf_input_ids = T5Tokenizer(tokenizer.json)(p).input_ids (EOS 1 appended), for 50 prompts; the batch tensors
    // are the same prompts padded to the longest (32) with pad 0.
    let tok = TextTokenizer::from_file(&fixture("t5-tiny/tokenizer.json"), TokenizerOptions::t5())
        .unwrap();
    assert_eq!(tok.pad_id(), 0);
    let g = read_json("t5-tiny/tokenizer_golden.json");
    let prompts: Vec<String> = g["prompts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap().to_string())
        .collect();
    let want = json_rows(&g["hf_input_ids"]);
    assert_eq!(prompts.len(), 50);
    for (i, p) in prompts.iter().enumerate() {
        let got = tok
            .encode_with(std::slice::from_ref(p), Padding::BatchLongest)
            .unwrap();
        assert_eq!(got.input_ids[0], want[i], "prompt {i}: {p:?}");
        assert!(got.attention_mask[0].iter().all(|&m| m == 1));
    }
    let f = "t5-tiny/tokenizer_golden.safetensors";
    let bytes = read_bytes(f);
    let ids = rows_u32(&tensor(&bytes, f, "batch_input_ids"));
    let mask = rows_u32(&tensor(&bytes, f, "batch_attention_mask"));
    let got = tok.encode(&prompts).unwrap();
    assert_eq!(got.input_ids, ids);
    assert_eq!(got.attention_mask, mask);
}

#[test]
fn golden_t5_end_to_end_from_text() {
    // meta.json prompts_used → tokenizer.json → T5EncoderModel: the README's inputs are exactly these prompts'
    // ids (EOS appended, padded with 0), so encoding the texts must give the golden last_hidden_state.
    let enc = avdc_text::FrozenTextEncoder::t5_pretrained(
        &fixture("t5-tiny/weights.safetensors"),
        &fixture("t5-tiny/config.json"),
        &fixture("t5-tiny/tokenizer.json"),
        TokenizerOptions::t5(),
        &Device::default(),
    )
    .unwrap();
    let id = enc.identity();
    let sha = avdc_text::file_sha256(&fixture("t5-tiny/weights.safetensors")).unwrap();
    assert!(id.pretrained);
    assert_eq!(
        id.provenance,
        format!(
            "pretrained t5 weights=weights.safetensors sha256={}",
            &sha[..16]
        )
    );
    let prompts: Vec<String> = read_json("t5-tiny/meta.json")["prompts_used"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap().to_string())
        .collect();
    let out = enc.encode(&prompts).unwrap();
    assert_eq!(out.tokens, inputs());
    let d = max_abs_diff(&to_vec(out.hidden), &output("last_hidden_state").f32);
    eprintln!("end-to-end last_hidden_state max abs diff: {d:e}");
    assert!(d < TOL, "end-to-end last_hidden_state max abs diff {d}");
}

#[test]
fn golden_t5_tokenizer_larger_than_the_model_is_refused() {
    // The CLIP tokenizer (49,408 ids) cannot drive the 1,000-token tiny T5.
    let err = avdc_text::FrozenTextEncoder::t5_pretrained(
        &fixture("t5-tiny/weights.safetensors"),
        &fixture("t5-tiny/config.json"),
        &fixture("clip-tokenizer/tokenizer.json"),
        TokenizerOptions::clip(),
        &Device::default(),
    )
    .unwrap_err();
    assert!(
        matches!(err, avdc_text::TextError::Tokenizer { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("49408"), "{err}");
}
