//! The CLIP tokenizer (`clip-tokenizer/tokenizer.json` through the `tokenizers` crate) against the golden ids of
//! HF transformers 5.27.1 / tokenizers 0.23.3, cross-checked by the fixture against 4.34's fast tokenizer.

use crate::common;

use avdc_text::{Padding, TextTokenizer, TokenizerOptions};
use common::*;

fn tokenizer(max_length: usize) -> TextTokenizer {
    TextTokenizer::from_file(
        &fixture("clip-tokenizer/tokenizer.json"),
        TokenizerOptions::clip().with_max_length(max_length),
    )
    .unwrap()
}

/// golden.json `prompts`, checked against the prompt count that golden.json and meta.json record.
fn prompts(g: &serde_json::Value) -> Vec<String> {
    let ps: Vec<String> = g["prompts"]
        .as_array()
        .expect("golden.json prompts")
        .iter()
        .map(|p| p.as_str().unwrap().to_string())
        .collect();
    let meta = read_json("clip-tokenizer/meta.json");
    assert_eq!(
        ps.len(),
        json_usize(&meta["n_prompts"], "meta.json n_prompts"),
        "meta.json n_prompts"
    );
    assert_eq!(
        ps.len(),
        json_usize(&g["n_prompts"], "golden.json n_prompts"),
        "golden.json n_prompts"
    );
    assert!(!ps.is_empty(), "golden.json has no prompts");
    ps
}

/// The longest untruncated prompt (meta.json `max_len`, which must be the longest `hf_input_ids` row).
fn max_len(g: &serde_json::Value) -> usize {
    let m = json_usize(
        &read_json("clip-tokenizer/meta.json")["max_len"],
        "meta.json max_len",
    );
    let longest = json_rows(&g["hf_input_ids"])
        .iter()
        .map(Vec::len)
        .max()
        .unwrap();
    assert_eq!(
        m, longest,
        "meta.json max_len vs the longest hf_input_ids row"
    );
    m
}

/// `golden_pad77.safetensors` `hf_pad77_input_ids` / `hf_pad77_attention_mask` `[N, P]`, with P (77 for CLIP)
/// read from the tensors: `tok(p, padding='max_length', truncation=True, max_length=P)`.
fn pad_golden(n: usize) -> (usize, Vec<Vec<u32>>, Vec<Vec<u32>>) {
    let f = "clip-tokenizer/golden_pad77.safetensors";
    let bytes = read_bytes(f);
    let ids = tensor(&bytes, f, "hf_pad77_input_ids");
    let mask = tensor(&bytes, f, "hf_pad77_attention_mask");
    assert_eq!(ids.shape.len(), 2, "{f}: hf_pad77_input_ids rank");
    assert_eq!(ids.shape, mask.shape, "{f}: ids and mask shapes");
    assert_eq!(ids.shape[0], n, "{f}: one row per prompt");
    (ids.shape[1], rows_u32(&ids), rows_u32(&mask))
}

/// AVDC's call `tok(batch, padding=True, truncation=True, max_length=128)` (README "Golden files":
/// `avdc_batches`); 128 is AVDC's argument, not a property of the fixture.
const AVDC_MAX_LENGTH: usize = 128;

/// golden.json `avdc_batches` as `(start, size)`: README "consecutive groups of 8 prompts", so they tile
/// `0..n` in order, each at most 8 long.
fn avdc_groups(g: &serde_json::Value, n: usize) -> Vec<(usize, usize)> {
    let groups: Vec<(usize, usize)> = g["avdc_batches"]
        .as_array()
        .expect("golden.json avdc_batches")
        .iter()
        .map(|b| {
            (
                json_usize(&b["start"], "avdc_batches start"),
                json_usize(&b["size"], "avdc_batches size"),
            )
        })
        .collect();
    let mut next = 0;
    for &(start, size) in &groups {
        assert_eq!(start, next, "avdc_batches are consecutive");
        assert!((1..=8).contains(&size), "batch at {start}: size {size}");
        next += size;
    }
    assert_eq!(next, n, "avdc_batches cover every prompt");
    groups
}

#[test]
fn golden_tokenizer_clip_unpadded_ids() {
    // hf_input_ids = tok(p, add_special_tokens=True).input_ids, no truncation: use a max_length of the longest
    // prompt (meta.json max_len). The pad id is tokenizer_config.json's pad_token (README: <|endoftext|>).
    let g = read_json("clip-tokenizer/golden.json");
    let tok = tokenizer(max_len(&g));
    let pad = read_json("clip-tokenizer/tokenizer_config.json")["pad_token"]
        .as_str()
        .expect("tokenizer_config.json pad_token")
        .to_string();
    let added = read_json("clip-tokenizer/tokenizer.json")["added_tokens"].clone();
    let pad_id = added
        .as_array()
        .expect("tokenizer.json added_tokens")
        .iter()
        .find(|t| t["content"] == pad.as_str())
        .unwrap_or_else(|| panic!("tokenizer.json: no added token {pad:?}"))["id"]
        .as_u64()
        .unwrap();
    assert_eq!(u64::from(tok.pad_id()), pad_id, "pad id of {pad:?}");
    let want = json_rows(&g["hf_input_ids"]);
    let ps = prompts(&g);
    assert_eq!(want.len(), ps.len(), "one hf_input_ids row per prompt");
    for (i, p) in ps.iter().enumerate() {
        let got = tok
            .encode_with(std::slice::from_ref(p), Padding::BatchLongest)
            .unwrap();
        assert_eq!(got.input_ids[0], want[i], "prompt {i}: {p:?}");
    }
}

#[test]
fn golden_tokenizer_clip_avdc_batches() {
    // AVDC: tok(batch, padding=True, truncation=True, max_length=128) over consecutive groups of 8 prompts.
    // With max_length = 128 this reproduces the original bit for bit (including its >77-token batch, which real
    // CLIP would reject).
    let g = read_json("clip-tokenizer/golden.json");
    let ps = prompts(&g);
    let tok = tokenizer(AVDC_MAX_LENGTH);
    let batches = g["avdc_batches"].as_array().unwrap();
    let groups = avdc_groups(&g, ps.len());
    for (b, (start, size)) in batches.iter().zip(groups) {
        let got = tok.encode(&ps[start..start + size]).unwrap();
        assert_eq!(
            got.input_ids,
            json_rows(&b["input_ids"]),
            "batch at {start}"
        );
        assert_eq!(
            got.attention_mask,
            json_rows(&b["attention_mask"]),
            "mask of batch at {start}"
        );
    }
}

#[test]
fn golden_tokenizer_clip_pad77() {
    // hf_pad77_* = tok(p, padding='max_length', truncation=True, max_length=P), P = the tensors' width (77):
    // long prompts become [bos, first P-2 tokens, eos]; pads are the pad id with mask 0.
    let g = read_json("clip-tokenizer/golden.json");
    let ps = prompts(&g);
    let (width, ids, mask) = pad_golden(ps.len());
    let tok = tokenizer(width);
    let got = tok.encode_with(&ps, Padding::Fixed(width)).unwrap();
    assert_eq!(got.input_ids.len(), ps.len());
    for i in 0..ps.len() {
        assert_eq!(got.input_ids[i], ids[i], "prompt {i}: {:?}", ps[i]);
        assert_eq!(got.attention_mask[i], mask[i], "mask of prompt {i}");
    }
}

#[test]
fn golden_tokenizer_clip_batch_longest_truncated_at_77() {
    // The port's default: AVDC's batch-longest padding with CLIP's position limit P (the pad-77 tensors' width).
    // Each AVDC batch must equal the pad-P golden rows cut to the batch's longest real length; truncation happens
    // exactly when some hf_input_ids row is longer than P.
    let g = read_json("clip-tokenizer/golden.json");
    let ps = prompts(&g);
    let (width, ids, mask) = pad_golden(ps.len());
    let tok = tokenizer(width);
    let mut saw_truncation = false;
    for (start, size) in avdc_groups(&g, ps.len()) {
        let rows = start..start + size;
        let got = tok.encode(&ps[rows.clone()]).unwrap();
        let l = rows
            .clone()
            .map(|i| mask[i].iter().sum::<u32>() as usize)
            .max()
            .unwrap();
        saw_truncation |= l == width;
        assert_eq!(got.seq_len(), l, "batch at {start}");
        for (r, i) in rows.enumerate() {
            assert_eq!(got.input_ids[r], ids[i][..l], "prompt {i}");
            assert_eq!(got.attention_mask[r], mask[i][..l], "mask of prompt {i}");
        }
    }
    let long = json_rows(&g["hf_input_ids"])
        .iter()
        .any(|r| r.len() > width);
    assert_eq!(
        saw_truncation, long,
        "a batch reaches {width} tokens exactly when a prompt is longer than {width}"
    );
}

#[test]
fn golden_tokenizer_clip_known_disagreements_with_openai() {
    // README: tokenizer.json (NFC + lowercase, no ftfy) differs from openai clip.tokenize exactly on the prompts
    // listed in meta.json `disagree_indices`; on every other prompt the ids are the same.
    let g = read_json("clip-tokenizer/golden.json");
    let disagree: Vec<usize> = read_json("clip-tokenizer/meta.json")["disagree_indices"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap() as usize)
        .collect();
    let openai = json_rows(&g["openai_input_ids"]);
    let tok = tokenizer(max_len(&g));
    let ps = prompts(&g);
    let mut differs = vec![];
    for (i, p) in ps.iter().enumerate() {
        let got = tok
            .encode_with(std::slice::from_ref(p), Padding::BatchLongest)
            .unwrap();
        if got.input_ids[0] != openai[i] {
            differs.push(i);
        }
    }
    assert_eq!(differs, disagree);
}
