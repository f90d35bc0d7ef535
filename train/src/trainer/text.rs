//! Building the frozen text encoder a run config names, and the per-run text embedder.
//!
//! The embedder encodes each distinct task text once: from the dataset's precomputed cache
//! (`avdc-data embed-text`) when one with the same encoder identity exists, otherwise on the fly, then kept in
//! memory. The original re-encoded every batch's texts at every step.

use std::path::Path;

use avdc_text::{ClipTextConfig, FrozenTextEncoder, TextEmbedder};
use burn::tensor::Device;

use super::config::TextConfig;

/// Builds the encoder of `cfg` on `device` (inference only).
pub fn build_encoder(cfg: &TextConfig, device: &Device) -> avdc_text::Result<FrozenTextEncoder> {
    match cfg {
        TextConfig::Clip {
            tokenizer,
            weights,
            config,
        } => FrozenTextEncoder::clip_pretrained(weights, config, tokenizer, device),
        TextConfig::T5 {
            tokenizer,
            weights,
            config,
        } => FrozenTextEncoder::t5_pretrained(
            weights,
            config,
            tokenizer,
            avdc_text::TokenizerOptions::t5(),
            device,
        ),
        TextConfig::RandomClip {
            tokenizer,
            width,
            layers,
            heads,
            seed,
        } => FrozenTextEncoder::clip_random(
            ClipTextConfig::small(*width, *layers, *heads),
            *seed,
            tokenizer,
            device,
        ),
    }
}

/// The embedder of a run: the encoder plus the dataset's cache when it matches. Returns whether a cache file
/// was used.
pub fn build_embedder(
    cfg: &TextConfig,
    dataset_dir: &Path,
    device: &Device,
) -> avdc_text::Result<(TextEmbedder, bool)> {
    let encoder = build_encoder(cfg, device)?;
    TextEmbedder::for_dataset(encoder, dataset_dir)
}
