//! Building the frozen text encoder a run config names, and the per-run text embedder.
//!
//! The embedder encodes each distinct task text once: from the dataset's precomputed cache
//! (`avdc-data embed-text`) when one with the same encoder identity exists, otherwise on the fly, then kept in
//! memory. The original re-encoded every batch's texts at every step.

use std::path::Path;

use avdc_text::{ClipTextConfig, FrozenTextEncoder, TextEmbedder};
use burn::tensor::Device;

use super::config::{EncoderChoice, TextConfig};

/// The text encoder could not be built.
#[derive(Debug, thiserror::Error)]
pub enum TextSetupError {
    /// A pretrained encoder needs its weights and config.json.
    #[error(
        "text.encoder = {encoder}: set text.weights (model.safetensors) and text.config (config.json)"
    )]
    MissingFiles {
        /// `clip` or `t5`.
        encoder: &'static str,
    },
    /// The text crate failed (names the file).
    #[error(transparent)]
    Text(#[from] avdc_text::TextError),
}

/// Builds the encoder of `cfg` on `device` (inference only).
pub fn build_encoder(
    cfg: &TextConfig,
    device: &Device,
) -> Result<FrozenTextEncoder, TextSetupError> {
    match cfg.encoder {
        EncoderChoice::Clip => {
            let (Some(w), Some(c)) = (&cfg.weights, &cfg.config) else {
                return Err(TextSetupError::MissingFiles { encoder: "clip" });
            };
            Ok(FrozenTextEncoder::clip_pretrained(
                w,
                c,
                &cfg.tokenizer,
                device,
            )?)
        }
        EncoderChoice::T5 => {
            let (Some(w), Some(c)) = (&cfg.weights, &cfg.config) else {
                return Err(TextSetupError::MissingFiles { encoder: "t5" });
            };
            Ok(FrozenTextEncoder::t5_pretrained(
                w,
                c,
                &cfg.tokenizer,
                avdc_text::TokenizerOptions::t5(),
                device,
            )?)
        }
        EncoderChoice::RandomClip => {
            let c = ClipTextConfig::small(cfg.random_width, cfg.random_layers, cfg.random_heads);
            Ok(FrozenTextEncoder::clip_random(
                c,
                cfg.random_seed,
                &cfg.tokenizer,
                device,
            )?)
        }
    }
}

/// The embedder of a run: the encoder plus the dataset's cache when it matches. Returns whether a cache file
/// was used.
pub fn build_embedder(
    cfg: &TextConfig,
    dataset_dir: &Path,
    device: &Device,
) -> Result<(TextEmbedder, bool), TextSetupError> {
    let encoder = build_encoder(cfg, device)?;
    Ok(TextEmbedder::for_dataset(encoder, dataset_dir)?)
}
