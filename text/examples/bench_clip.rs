//! Throughput of a full-size CLIP ViT-B/32 text tower (12 layers, width 512, random weights: timing only) on the
//! default burn device (flex CPU here), next to what the cache costs per training step.
//!
//! The original runs this encoder once per training batch (`goal_diffusion.py:850-853`); with the cache each
//! distinct text is encoded once per dataset and a step only copies rows.
//!
//! Run: `cargo run -p avdc-text --example bench_clip [-- ITERS]` (dev profile: our code at opt-level 1, burn at 2).
//! Reads the CLIP tokenizer from `$AVDC_GOLDEN_DIR/clip-tokenizer/tokenizer.json` (default `testdata/golden`).

use std::path::PathBuf;
use std::time::Instant;

use avdc_text::{ClipTextConfig, FrozenTextEncoder, Padding, TextEmbedder};
use burn::tensor::Device;

/// The Meta-World task texts as AVDC forms them (`task.replace('-', ' ')`).
const MW: [&str; 11] = [
    "door open",
    "door close",
    "basketball",
    "shelf place",
    "button press",
    "button press topdown",
    "faucet close",
    "faucet open",
    "handle press",
    "hammer",
    "assembly",
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let iters: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(5);
    let golden = std::env::var_os("AVDC_GOLDEN_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../testdata/golden"));
    let tok = golden.join("clip-tokenizer/tokenizer.json");
    let device = Device::flex();
    let t0 = Instant::now();
    let cfg = ClipTextConfig::vit_base_patch32();
    let params = cfg.num_params();
    let enc = FrozenTextEncoder::clip_random(cfg, 0, &tok, &device)?;
    println!(
        "encoder: {} ({params} parameters), built in {:.1}s",
        enc.identity(),
        t0.elapsed().as_secs_f64()
    );
    println!(
        "device: {device:?}; profile: dev (opt-level 1 for this crate, 2 for dependencies); {iters} timed iterations"
    );

    let texts =
        |n: usize| -> Vec<String> { (0..n).map(|i| MW[i % MW.len()].to_string()).collect() };
    for (batch, padding, label) in [
        (1, Padding::BatchLongest, "batch-longest (AVDC per step)"),
        (
            16,
            Padding::BatchLongest,
            "batch-longest (AVDC per step, MW batch)",
        ),
        (
            32,
            Padding::BatchLongest,
            "batch-longest (AVDC per step, iTHOR/Bridge batch)",
        ),
        (1, Padding::Fixed(77), "pad-77 (cache build)"),
        (32, Padding::Fixed(77), "pad-77 (cache build)"),
    ] {
        let t = texts(batch);
        let l = enc.tokenizer().encode_with(&t, padding)?.seq_len();
        enc.encode_padded(&t, padding)?.hidden.into_data(); // warm-up
        let start = Instant::now();
        for _ in 0..iters {
            enc.encode_padded(&t, padding)?.hidden.into_data();
        }
        let per = start.elapsed().as_secs_f64() / iters as f64;
        println!(
            "B={batch:>2} L={l:>2} {label:<48} {:>8.1} ms/forward  {:>8.1} texts/s",
            per * 1e3,
            batch as f64 / per
        );
    }

    // The cache path: all 11 texts encoded once, then every step only assembles [B, L, 512] from memory.
    let mut emb = TextEmbedder::new(enc);
    let all: Vec<String> = MW.iter().map(|s| s.to_string()).collect();
    let start = Instant::now();
    emb.embed(&all)?;
    println!(
        "cache: encoded {} distinct texts once in {:.1} ms",
        all.len(),
        start.elapsed().as_secs_f64() * 1e3
    );
    for batch in [16, 32] {
        let t = texts(batch);
        let n = 200;
        let start = Instant::now();
        for _ in 0..n {
            std::hint::black_box(emb.embed_tensor(&t, &device)?.into_data());
        }
        let per = start.elapsed().as_secs_f64() / n as f64;
        println!(
            "cache lookup B={batch:>2}: {:>8.3} ms/step  {:>10.0} texts/s",
            per * 1e3,
            batch as f64 / per
        );
    }
    Ok(())
}
