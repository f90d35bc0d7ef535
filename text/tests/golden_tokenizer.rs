//! The CLIP tokenizer (`clip-tokenizer/tokenizer.json` through the `tokenizers` crate) against the golden ids of
//! HF transformers 5.27.1 / tokenizers 0.23.3, cross-checked by the fixture against 4.34's fast tokenizer.

mod common;

use avdc_text::{Padding, TextTokenizer, TokenizerOptions};
use common::*;

fn tokenizer(max_length: usize) -> TextTokenizer {
    TextTokenizer::from_file(
        &fixture("clip-tokenizer/tokenizer.json"),
        TokenizerOptions::clip().with_max_length(max_length),
    )
    .unwrap()
}

fn prompts(g: &serde_json::Value) -> Vec<String> {
    g["prompts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap().to_string())
        .collect()
}

#[test]
fn golden_tokenizer_clip_unpadded_ids() {
    // hf_input_ids = tok(p, add_special_tokens=True).input_ids, no truncation: use a max_length above the
    // longest prompt (202 tokens, meta.json max_len).
    let g = read_json("clip-tokenizer/golden.json");
    let max_len = read_json("clip-tokenizer/meta.json")["max_len"]
        .as_u64()
        .unwrap() as usize;
    let tok = tokenizer(max_len);
    assert_eq!(tok.pad_id(), 49407);
    let want = json_rows(&g["hf_input_ids"]);
    let ps = prompts(&g);
    assert_eq!(ps.len(), 200);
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
    let tok = tokenizer(128);
    let batches = g["avdc_batches"].as_array().unwrap();
    assert_eq!(batches.len(), 25);
    for b in batches {
        let start = b["start"].as_u64().unwrap() as usize;
        let size = b["size"].as_u64().unwrap() as usize;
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
    // hf_pad77_* = tok(p, padding='max_length', truncation=True, max_length=77): long prompts become
    // [bos, first 75 tokens, eos]; pads are 49407 with mask 0.
    let g = read_json("clip-tokenizer/golden.json");
    let ps = prompts(&g);
    let f = "clip-tokenizer/golden_pad77.safetensors";
    let bytes = read_bytes(f);
    let ids = rows_u32(&tensor(&bytes, f, "hf_pad77_input_ids"));
    let mask = rows_u32(&tensor(&bytes, f, "hf_pad77_attention_mask"));
    let tok = tokenizer(77);
    let got = tok.encode_with(&ps, Padding::Fixed(77)).unwrap();
    assert_eq!(got.input_ids.len(), 200);
    for i in 0..ps.len() {
        assert_eq!(got.input_ids[i], ids[i], "prompt {i}: {:?}", ps[i]);
        assert_eq!(got.attention_mask[i], mask[i], "mask of prompt {i}");
    }
}

#[test]
fn golden_tokenizer_clip_batch_longest_truncated_at_77() {
    // The port's default: AVDC's batch-longest padding with CLIP's 77-position limit. Each batch must equal the
    // pad-77 golden rows cut to the batch's longest real length.
    let g = read_json("clip-tokenizer/golden.json");
    let ps = prompts(&g);
    let f = "clip-tokenizer/golden_pad77.safetensors";
    let bytes = read_bytes(f);
    let ids = rows_u32(&tensor(&bytes, f, "hf_pad77_input_ids"));
    let mask = rows_u32(&tensor(&bytes, f, "hf_pad77_attention_mask"));
    let tok = tokenizer(77);
    let mut saw_truncation = false;
    for start in (0..ps.len()).step_by(8) {
        let got = tok.encode(&ps[start..start + 8]).unwrap();
        let l = (start..start + 8)
            .map(|i| mask[i].iter().sum::<u32>() as usize)
            .max()
            .unwrap();
        saw_truncation |= l == 77;
        assert_eq!(got.seq_len(), l, "batch at {start}");
        for r in 0..8 {
            assert_eq!(
                got.input_ids[r],
                ids[start + r][..l],
                "prompt {}",
                start + r
            );
            assert_eq!(
                got.attention_mask[r],
                mask[start + r][..l],
                "mask of prompt {}",
                start + r
            );
        }
    }
    assert!(
        saw_truncation,
        "the fixture should contain prompts longer than 77 tokens"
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
    let tok = tokenizer(256);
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
