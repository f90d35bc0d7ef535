//! Parity of `T5EncoderModel` with HF `T5EncoderModel` on the `t5-tiny` fixture (README: tolerance abs 1e-4 in
//! f32; observed f32-vs-f64 1.1e-6, output |max| 3.77), and of the tokenizer with its golden ids.

use crate::common;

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
    T5EncoderModel::from_source(config(), &mut src, &Device::flex()).unwrap()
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
    // Every field we read equals config.json's own value (HF T5Config keys); the feed-forward we derive from
    // `feed_forward_proj` is the (dense_act_fn, is_gated_act) pair HF wrote next to it (the shipped set: relu,
    // not gated, i.e. the t5-base family). The weights agree: shared [vocab_size, d_model], q
    // [num_heads·d_kv, d_model], wi [d_ff, d_model], relative_attention_bias [num_buckets, num_heads] in block 0,
    // one block per layer.
    let cfg = config();
    let raw = read_json("t5-tiny/config.json");
    let u = |k: &str| json_usize(&raw[k], &format!("config.json {k}"));
    assert_eq!(
        (
            cfg.vocab_size,
            cfg.d_model,
            cfg.d_kv,
            cfg.num_heads,
            cfg.num_layers,
            cfg.d_ff
        ),
        (
            u("vocab_size"),
            u("d_model"),
            u("d_kv"),
            u("num_heads"),
            u("num_layers"),
            u("d_ff")
        )
    );
    assert_eq!(
        (
            cfg.relative_attention_num_buckets,
            cfg.relative_attention_max_distance
        ),
        (
            u("relative_attention_num_buckets"),
            u("relative_attention_max_distance")
        )
    );
    assert_eq!(
        cfg.layer_norm_epsilon,
        raw["layer_norm_epsilon"]
            .as_f64()
            .expect("layer_norm_epsilon")
    );
    assert_eq!(
        (cfg.pad_token_id as usize, cfg.eos_token_id as usize),
        (u("pad_token_id"), u("eos_token_id"))
    );
    assert_eq!(
        cfg.feed_forward_proj,
        raw["feed_forward_proj"]
            .as_str()
            .expect("feed_forward_proj")
    );
    let act = raw["dense_act_fn"].as_str().expect("dense_act_fn");
    assert_eq!(
        cfg.feed_forward().unwrap(),
        (
            avdc_text::Activation::from_hf(act)
                .unwrap_or_else(|| panic!("config.json dense_act_fn {act:?}")),
            raw["is_gated_act"].as_bool().expect("is_gated_act")
        )
    );
    let w = listing("t5-tiny/weights.safetensors");
    let shape = |n: &str| {
        w.iter()
            .find(|(k, _)| k == n)
            .unwrap_or_else(|| panic!("weights.safetensors: no {n}"))
            .1
            .clone()
    };
    assert_eq!(shape("shared.weight"), [cfg.vocab_size, cfg.d_model]);
    let last = format!("encoder.block.{}.layer.", cfg.num_layers - 1);
    assert_eq!(
        shape(&format!("{last}0.SelfAttention.q.weight")),
        [cfg.num_heads * cfg.d_kv, cfg.d_model]
    );
    let wi = w
        .iter()
        .find(|(k, _)| k.starts_with(&format!("{last}1.DenseReluDense.wi")))
        .unwrap_or_else(|| panic!("weights.safetensors: no {last}1.DenseReluDense.wi*"));
    assert_eq!(wi.1, [cfg.d_ff, cfg.d_model], "{}", wi.0);
    assert_eq!(
        shape("encoder.block.0.layer.0.SelfAttention.relative_attention_bias.weight"),
        [cfg.relative_attention_num_buckets, cfg.num_heads]
    );
    let beyond = format!("encoder.block.{}.", cfg.num_layers);
    assert!(
        !w.iter().any(|(k, _)| k.starts_with(&beyond)),
        "weights.safetensors has more blocks than config.json"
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
    // position_bias_layer0 = block[0].layer[0].SelfAttention.compute_bias(L, L)[0]  -> [heads, L, L], no mask.
    let want = output("position_bias_layer0");
    let got = model().position_bias(want.shape[1]);
    assert_eq!(dims(&got)[1..], want.shape[..]);
    let d = max_abs_diff(&to_vec(got), &want.f32);
    eprintln!("position bias max abs diff: {d:e}");
    assert!(d < 1e-6, "position bias max abs diff {d}");
}

#[test]
fn golden_t5_last_hidden_state() {
    // T5EncoderModel(input_ids, attention_mask).last_hidden_state [B, L, d_model].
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
    // hf_input_ids = T5Tokenizer(tokenizer.json)(p).input_ids (EOS appended), one row per prompt; the batch tensors
    // are the same prompts padded to the longest with pad (config.json pad_token_id, 0).
    let tok = TextTokenizer::from_file(&fixture("t5-tiny/tokenizer.json"), TokenizerOptions::t5())
        .unwrap();
    assert_eq!(tok.pad_id(), config().pad_token_id);
    let g = read_json("t5-tiny/tokenizer_golden.json");
    let prompts: Vec<String> = g["prompts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap().to_string())
        .collect();
    let want = json_rows(&g["hf_input_ids"]);
    assert_eq!(prompts.len(), want.len(), "one hf_input_ids row per prompt");
    assert!(!prompts.is_empty(), "tokenizer_golden.json has no prompts");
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
        &Device::flex(),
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
    // The CLIP tokenizer (49,408 ids) cannot drive the 1,000-token tiny T5 (both sizes read from the fixtures).
    let clip = TextTokenizer::from_file(
        &fixture("clip-tokenizer/tokenizer.json"),
        TokenizerOptions::clip(),
    )
    .unwrap()
    .vocab_size();
    assert!(
        clip > config().vocab_size,
        "the CLIP tokenizer ({clip} ids) should be larger than the T5 fixture ({})",
        config().vocab_size
    );
    let err = avdc_text::FrozenTextEncoder::t5_pretrained(
        &fixture("t5-tiny/weights.safetensors"),
        &fixture("t5-tiny/config.json"),
        &fixture("clip-tokenizer/tokenizer.json"),
        TokenizerOptions::clip(),
        &Device::flex(),
    )
    .unwrap_err();
    assert!(
        matches!(err, avdc_text::TextError::Tokenizer { .. }),
        "{err}"
    );
    assert!(err.to_string().contains(&clip.to_string()), "{err}");
}
