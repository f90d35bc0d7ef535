//! The random-init encoders' identities and the Arrow text-embedding cache, with the real CLIP and T5 tokenizers
//! of the golden folder.

use crate::common;

use std::sync::Arc;

use avdc_text::{
    ClipTextConfig, FrozenTextEncoder, T5Config, TextCache, TextEmbedder, TextError,
    TokenizerOptions,
};
use burn::tensor::Device;
use common::*;

fn clip(seed: u64) -> FrozenTextEncoder {
    // Small CLIP-architecture encoder over the real 49,408-token vocabulary.
    let cfg = ClipTextConfig::small(32, 2, 4);
    FrozenTextEncoder::clip_random(
        cfg,
        seed,
        &fixture("clip-tokenizer/tokenizer.json"),
        &Device::flex(),
    )
    .unwrap()
}

/// The CLIP tokenizer of the golden folder, truncating at the small encoder's positions (CLIP's 77).
fn clip_tokens(list: &[String]) -> avdc_text::TokenBatch {
    avdc_text::TextTokenizer::from_file(
        &fixture("clip-tokenizer/tokenizer.json"),
        TokenizerOptions::clip()
            .with_max_length(ClipTextConfig::small(32, 2, 4).max_position_embeddings),
    )
    .unwrap()
    .encode(list)
    .unwrap()
}

fn texts(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

#[test]
fn random_init_clip_is_labelled_and_seeded() {
    let a = clip(3);
    let id = a.identity();
    assert!(!id.pretrained);
    assert!(
        id.provenance
            .starts_with("random-init clip-arch seed=3 layers=2 width=32"),
        "{}",
        id.provenance
    );
    assert!(id.provenance.contains("(NOT pretrained CLIP)"));
    assert!(id.to_string().contains("NOT pretrained CLIP"));
    // max_length = the config's positions (CLIP's context length, 77).
    let positions = ClipTextConfig::small(32, 2, 4).max_position_embeddings;
    assert_eq!((id.dim, id.max_length), (32, positions));

    let t = texts(&["door open", "put banana in pot or pan"]);
    let out_a = a.encode(&t).unwrap();
    assert_eq!(out_a.identity, *id);
    // L = the batch's longest tokenization by the fixture's tokenizer (8 with the CLIP BPE).
    assert_eq!(dims(&out_a.hidden), vec![2, clip_tokens(&t).seq_len(), 32]);
    let b = clip(3);
    assert_eq!(b.identity(), id);
    assert_eq!(
        to_vec(b.encode(&t).unwrap().hidden),
        to_vec(out_a.hidden.clone())
    );
    let c = clip(4);
    assert_ne!(c.identity().id, id.id);
    assert!(max_abs_diff(&to_vec(c.encode(&t).unwrap().hidden), &to_vec(out_a.hidden)) > 1e-3);
}

#[test]
fn cache_roundtrip_matches_batch_longest_encoding() {
    let enc = clip(11);
    let dir = tempfile::tempdir().unwrap();
    let dataset_texts = texts(&[
        "door open",
        "door close",
        "door open",
        "put the banana in the pot or pan",
        "Bread",
    ]);
    let path = TextCache::build_in_dir(dir.path(), &enc, &dataset_texts, 2).unwrap();
    assert_eq!(path, TextCache::path_in(dir.path(), enc.identity()));
    assert!(
        path.file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .starts_with("text-cache-clip-")
    );
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        leftovers.len(),
        1,
        "only the cache file should remain: {leftovers:?}"
    );
    assert_eq!(TextCache::read_identity(&path).unwrap(), *enc.identity());

    let cache = TextCache::open(&path, enc.identity()).unwrap();
    assert_eq!(cache.len(), 4, "distinct texts only");
    assert_eq!(cache.texts()[0], "door open");
    // Cached rows are padded to the encoder's positions (77); num_tokens is the text's real length (4 with the
    // CLIP BPE: bos, door, open, eos).
    let e = cache.get("door open").unwrap();
    let positions = enc.identity().max_length;
    assert_eq!(
        (e.input_ids.len(), e.hidden.len(), e.num_tokens),
        (
            positions,
            positions * 32,
            clip_tokens(&texts(&["door open"])).lengths()[0]
        )
    );

    // A training batch with duplicates and one text that is not cached ("Toaster").
    let batch = texts(&[
        "Bread",
        "door open",
        "Toaster",
        "put the banana in the pot or pan",
        "door open",
    ]);
    let (mut emb, loaded) = TextEmbedder::for_dataset(enc.clone(), dir.path()).unwrap();
    assert!(loaded);
    let got = emb.embed(&batch).unwrap();
    assert_eq!(emb.stats(), (4, 1));
    // The original: CLIP on the batch padded to its longest text.
    let want = enc.encode(&batch).unwrap();
    assert_eq!(
        (got.batch, got.seq_len, got.dim),
        (5, want.tokens.seq_len(), 32)
    );
    let want_mask: Vec<u8> = want
        .tokens
        .attention_mask
        .iter()
        .flatten()
        .map(|&m| m as u8)
        .collect();
    assert_eq!(got.attention_mask, want_mask);
    let d = max_abs_diff(&got.values, &to_vec(want.hidden));
    eprintln!("cached (pad-77, sliced) vs batch-longest max abs diff: {d:e}");
    assert!(
        d < 1e-5,
        "cached (pad-77, sliced) vs batch-longest max abs diff {d}"
    );
    assert_eq!(
        dims(&got.to_tensor(&Device::flex())),
        vec![5, got.seq_len, 32]
    );
    // A second call is served from memory.
    emb.embed(&batch[2..3]).unwrap();
    assert_eq!(emb.stats(), (5, 1));
}

#[test]
fn cache_of_another_encoder_is_refused_with_both_identities() {
    let dir = tempfile::tempdir().unwrap();
    let writer = clip(1);
    let path = TextCache::build_in_dir(dir.path(), &writer, &texts(&["door open"]), 8).unwrap();
    let reader = clip(2);
    match TextEmbedder::open(reader.clone(), &path) {
        Err(err @ TextError::CacheIdentity { .. }) => {
            let msg = err.to_string();
            assert!(msg.contains(&path.display().to_string()), "{msg}");
            assert!(msg.contains(writer.identity().short_id()), "{msg}");
            assert!(msg.contains(reader.identity().short_id()), "{msg}");
        }
        other => panic!("expected CacheIdentity, got {other:?}"),
    }
    // The dataset lookup uses the reader's own file name, so it finds nothing and encodes on the fly.
    let (_, loaded) = TextEmbedder::for_dataset(reader, dir.path()).unwrap();
    assert!(!loaded);
}

#[test]
fn cache_with_a_foreign_schema_is_refused() {
    use arrow_array::{ArrayRef, Int32Array, RecordBatch};
    use arrow_schema::{DataType, Field, Schema};
    let enc = clip(5);
    let dir = tempfile::tempdir().unwrap();
    let path = TextCache::path_in(dir.path(), enc.identity());

    // An Arrow file without the cache metadata.
    let schema = Arc::new(Schema::new(vec![Field::new("x", DataType::Int32, false)]));
    let col: ArrayRef = Arc::new(Int32Array::from(vec![1, 2]));
    let batch = RecordBatch::try_new(schema.clone(), vec![col]).unwrap();
    let mut w =
        arrow_ipc::writer::FileWriter::try_new(std::fs::File::create(&path).unwrap(), &schema)
            .unwrap();
    w.write(&batch).unwrap();
    w.finish().unwrap();
    match TextCache::open(&path, enc.identity()) {
        Err(TextError::CacheSchema { path: p, reason }) => {
            assert_eq!(p, path);
            assert!(reason.contains("avdc.text_cache.version"), "{reason}");
        }
        other => panic!("expected CacheSchema, got {other:?}"),
    }

    // Not an Arrow file at all.
    std::fs::write(&path, b"not arrow").unwrap();
    assert!(matches!(
        TextCache::open(&path, enc.identity()),
        Err(TextError::Arrow { .. })
    ));
}

#[test]
fn t5_random_encoder_through_the_cache() {
    // The vocabulary of the fixture's T5 (config.json vocab_size), so that its tokenizer fits.
    let vocab_size = T5Config::from_json_file(&fixture("t5-tiny/config.json"))
        .unwrap()
        .vocab_size;
    let cfg = T5Config {
        vocab_size,
        d_model: 32,
        d_kv: 8,
        d_ff: 64,
        num_layers: 2,
        num_heads: 4,
        ..T5Config::t5_v1_1_base()
    };
    let enc = FrozenTextEncoder::t5_random(
        cfg,
        9,
        &fixture("t5-tiny/tokenizer.json"),
        TokenizerOptions::t5(),
        &Device::flex(),
    )
    .unwrap();
    assert!(enc.identity().provenance.contains("(NOT pretrained T5)"));
    let batch = texts(&["door open", "put eggplant into pot or pan", "Television"]);
    let mut emb = TextEmbedder::new(enc.clone());
    let got = emb.embed(&batch).unwrap();
    let want = enc.encode(&batch).unwrap();
    let d = max_abs_diff(&got.values, &to_vec(want.hidden));
    eprintln!("T5 pad-77-and-slice vs batch-longest max abs diff: {d:e}");
    assert!(
        d < 1e-5,
        "T5 pad-77-and-slice vs batch-longest max abs diff {d}"
    );
}
