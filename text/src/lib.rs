//! Frozen text encoders for task conditioning: CLIP's text transformer (the paper) and T5's encoder (ablation).
//!
//! AVDC conditions its video diffusion model on the `last_hidden_state` of a frozen CLIP ViT-B/32 text tower
//! (`docs/reference.md#clip`): pad to the batch's longest text, pass the mask, keep every position (pads included) and
//! hand `[B, L, 512]` to the Perceiver. This crate reproduces that in burn from the user's HF files, and adds what
//! the original lacks: a cache so each distinct text is encoded once per dataset rather than at every step, and a
//! seeded random-init encoder of the same architecture for machines without downloaded weights, whose identity
//! says so wherever its outputs go.
//!
//! - [`clip`], [`t5`]: the models, built from [`weights::ParamSource`] (HF safetensors or seeded random).
//! - [`tokenizer`]: `tokenizer.json` through the `tokenizers` crate, AVDC's padding and truncation.
//! - [`encoder`]: model + tokenizer + [`EncoderIdentity`].
//! - [`cache`]: the Arrow text-embedding cache; [`embedder`]: the [`TextEmbedder`] lookup the trainer uses.
//!
//! The classifier-free-guidance "null" condition (all-zero tokens) is applied by the trainer, not here.
#![deny(missing_docs)]

pub mod cache;
pub mod clip;
pub mod embedder;
pub mod encoder;
pub mod error;
mod ops;
pub mod t5;
pub mod tokenizer;
pub mod weights;

pub use cache::{CACHE_VERSION, CachedText, TextCache};
pub use clip::{ClipTextConfig, ClipTextModel, ClipTextOutput};
pub use embedder::{TextEmbedder, TextEmbeddings};
pub use encoder::{
    EncodedText, EncoderIdentity, EncoderKind, FrozenTextEncoder, TextModel, file_sha256,
};
pub use error::{Result, TextError};
pub use ops::Activation;
pub use t5::{T5Config, T5EncoderModel, relative_position_bucket};
pub use tokenizer::{Padding, TextTokenizer, TokenBatch, TokenizerOptions};
