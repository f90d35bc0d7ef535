//! A frozen text encoder = model + tokenizer + an identity that says exactly what produced an embedding.
//!
//! The identity exists for two reasons. A cache of embeddings is only valid for the weights, tokenizer and
//! padding rule that made it, so its key hashes all three. And without downloaded weights the project runs on a
//! randomly initialised encoder of CLIP's architecture: its provenance string says "random-init … (NOT pretrained
//! CLIP)" and travels with every output, so a log line or a run config can never pass it off as CLIP.

use std::fmt;
use std::path::Path;

use burn::tensor::{Device, Tensor};
use sha2::{Digest, Sha256};

use crate::clip::{ClipTextConfig, ClipTextModel};
use crate::error::{Result, TextError};
use crate::t5::{T5Config, T5EncoderModel};
use crate::tokenizer::{Padding, TextTokenizer, TokenBatch, TokenizerOptions};
use crate::weights::{RandomSource, SafetensorsSource};

/// Which architecture an encoder has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum EncoderKind {
    /// CLIP's text transformer.
    Clip,
    /// T5's encoder.
    T5,
}

impl EncoderKind {
    /// `"clip"` or `"t5"` (the names the `embed-text --encoder` flag takes).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Clip => "clip",
            Self::T5 => "t5",
        }
    }
}

impl fmt::Display for EncoderKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What produced an embedding: save it in run configs, print it in logs.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct EncoderIdentity {
    /// Architecture.
    pub kind: EncoderKind,
    /// SHA-256 (hex) over the weights bytes (or the random-init recipe), the tokenizer bytes, the padding/truncation
    /// rule and the model config.
    pub id: String,
    /// Human-readable origin, e.g. `pretrained clip weights=model.safetensors sha256=…` or
    /// `random-init clip-arch seed=0 layers=2 … (NOT pretrained CLIP)`.
    pub provenance: String,
    /// False for random-init encoders.
    pub pretrained: bool,
    /// Output width D.
    pub dim: usize,
    /// Truncation length = the padded length of cached rows.
    pub max_length: usize,
}

impl EncoderIdentity {
    /// The first 16 hex digits of `id` (file names, short logs).
    pub fn short_id(&self) -> &str {
        &self.id[..16.min(self.id.len())]
    }
}

impl fmt::Display for EncoderIdentity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{} [{}]", self.kind, self.short_id(), self.provenance)
    }
}

/// The model half of an encoder.
// One value per encoder and process, held for the whole run: boxing the larger variant would only add an
// indirection to every forward call.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum TextModel {
    /// CLIP text transformer.
    Clip(ClipTextModel),
    /// T5 encoder.
    T5(T5EncoderModel),
}

/// Hidden states of a batch of texts with the tokens and identity that produced them.
#[derive(Debug, Clone)]
pub struct EncodedText {
    /// `[B, L, D]` `last_hidden_state`, pad positions included.
    pub hidden: Tensor<3>,
    /// The `[B, L]` tokens.
    pub tokens: TokenBatch,
    /// Who encoded them.
    pub identity: EncoderIdentity,
}

/// A frozen encoder with its tokenizer.
#[derive(Debug, Clone)]
pub struct FrozenTextEncoder {
    model: TextModel,
    tokenizer: TextTokenizer,
    identity: EncoderIdentity,
}

impl FrozenTextEncoder {
    /// Pretrained CLIP from HF files of `openai/clip-vit-base-patch32`: `model.safetensors`, `config.json`,
    /// `tokenizer.json`. Truncation at 77, batch-longest padding.
    pub fn clip_pretrained(
        weights: &Path,
        config: &Path,
        tokenizer: &Path,
        device: &Device,
    ) -> Result<Self> {
        let cfg = ClipTextConfig::from_json_file(config)?;
        let tok = TextTokenizer::from_file(
            tokenizer,
            TokenizerOptions::clip().with_max_length(cfg.max_position_embeddings.min(77)),
        )?;
        check_vocab(&tok, cfg.vocab_size)?;
        let mut src = SafetensorsSource::open(weights)?;
        let model = ClipTextModel::from_source(cfg.clone(), &mut src, device)?;
        let wsha = file_sha256(weights)?;
        let provenance = format!(
            "pretrained clip weights={} sha256={}",
            file_name(weights),
            &wsha[..16]
        );
        let identity = identity(
            EncoderKind::Clip,
            &format!("weights-sha256:{wsha}"),
            provenance,
            true,
            cfg.hidden_size,
            &tok,
            &cfg,
        )?;
        Ok(Self {
            model: TextModel::Clip(model),
            tokenizer: tok,
            identity,
        })
    }

    /// Pretrained T5 encoder from HF files (`t5-base`: `model.safetensors`, `config.json`, `tokenizer.json`).
    pub fn t5_pretrained(
        weights: &Path,
        config: &Path,
        tokenizer: &Path,
        options: TokenizerOptions,
        device: &Device,
    ) -> Result<Self> {
        let cfg = T5Config::from_json_file(config)?;
        let tok = TextTokenizer::from_file(tokenizer, options)?;
        check_vocab(&tok, cfg.vocab_size)?;
        let mut src = SafetensorsSource::open(weights)?;
        let model = T5EncoderModel::from_source(cfg.clone(), &mut src, device)?;
        let wsha = file_sha256(weights)?;
        let provenance = format!(
            "pretrained t5 weights={} sha256={}",
            file_name(weights),
            &wsha[..16]
        );
        let identity = identity(
            EncoderKind::T5,
            &format!("weights-sha256:{wsha}"),
            provenance,
            true,
            cfg.d_model,
            &tok,
            &cfg,
        )?;
        Ok(Self {
            model: TextModel::T5(model),
            tokenizer: tok,
            identity,
        })
    }

    /// A seeded, randomly initialised encoder of CLIP's architecture (HF init rules) used with the real tokenizer
    /// when no weights are available. Its identity says it is not CLIP.
    pub fn clip_random(
        config: ClipTextConfig,
        seed: u64,
        tokenizer: &Path,
        device: &Device,
    ) -> Result<Self> {
        let tok = TextTokenizer::from_file(
            tokenizer,
            TokenizerOptions::clip().with_max_length(config.max_position_embeddings.min(77)),
        )?;
        check_vocab(&tok, config.vocab_size)?;
        let model =
            ClipTextModel::from_source(config.clone(), &mut RandomSource::new(seed), device)?;
        let provenance = format!(
            "random-init clip-arch seed={seed} layers={} width={} heads={} mlp={} vocab={} (NOT pretrained CLIP)",
            config.num_hidden_layers,
            config.hidden_size,
            config.num_attention_heads,
            config.intermediate_size,
            config.vocab_size
        );
        let recipe = format!("random-init:chacha8-boxmuller-hf-init:seed={seed}");
        let identity = identity(
            EncoderKind::Clip,
            &recipe,
            provenance,
            false,
            config.hidden_size,
            &tok,
            &config,
        )?;
        Ok(Self {
            model: TextModel::Clip(model),
            tokenizer: tok,
            identity,
        })
    }

    /// A seeded, randomly initialised encoder of T5's architecture; its identity says it is not T5.
    pub fn t5_random(
        config: T5Config,
        seed: u64,
        tokenizer: &Path,
        options: TokenizerOptions,
        device: &Device,
    ) -> Result<Self> {
        let tok = TextTokenizer::from_file(tokenizer, options)?;
        check_vocab(&tok, config.vocab_size)?;
        let model =
            T5EncoderModel::from_source(config.clone(), &mut RandomSource::new(seed), device)?;
        let provenance = format!(
            "random-init t5-arch seed={seed} layers={} d_model={} heads={} d_ff={} ff={} vocab={} (NOT pretrained T5)",
            config.num_layers,
            config.d_model,
            config.num_heads,
            config.d_ff,
            config.feed_forward_proj,
            config.vocab_size
        );
        let recipe = format!("random-init:chacha8-boxmuller-hf-init:seed={seed}");
        let identity = identity(
            EncoderKind::T5,
            &recipe,
            provenance,
            false,
            config.d_model,
            &tok,
            &config,
        )?;
        Ok(Self {
            model: TextModel::T5(model),
            tokenizer: tok,
            identity,
        })
    }

    /// Who this encoder is.
    pub fn identity(&self) -> &EncoderIdentity {
        &self.identity
    }

    /// Its tokenizer.
    pub fn tokenizer(&self) -> &TextTokenizer {
        &self.tokenizer
    }

    /// Its model.
    pub fn model(&self) -> &TextModel {
        &self.model
    }

    /// Output width D.
    pub fn dim(&self) -> usize {
        self.identity.dim
    }

    /// Truncation length (77 for CLIP).
    pub fn max_length(&self) -> usize {
        self.tokenizer.options().max_length
    }

    /// The device of the weights.
    pub fn device(&self) -> &Device {
        match &self.model {
            TextModel::Clip(m) => m.device(),
            TextModel::T5(m) => m.device(),
        }
    }

    /// `last_hidden_state [B, L, D]` of already tokenized input.
    pub fn encode_tokens(&self, tokens: &TokenBatch) -> Result<Tensor<3>> {
        match &self.model {
            TextModel::Clip(m) => Ok(m.forward(tokens)?.last_hidden_state),
            TextModel::T5(m) => m.forward(tokens),
        }
    }

    /// What AVDC's `Trainer.encode_batch_text` computes: tokenize padded to the batch's longest text (truncated at
    /// `max_length`), encode with the mask, return the full `last_hidden_state` including pad positions.
    pub fn encode(&self, texts: &[String]) -> Result<EncodedText> {
        self.encode_padded(texts, Padding::BatchLongest)
    }

    /// Like [`encode`](Self::encode) with an explicit padding (`Padding::Fixed(77)` for cache rows).
    pub fn encode_padded(&self, texts: &[String], padding: Padding) -> Result<EncodedText> {
        let tokens = self.tokenizer.encode_with(texts, padding)?;
        let hidden = self.encode_tokens(&tokens)?;
        Ok(EncodedText {
            hidden,
            tokens,
            identity: self.identity.clone(),
        })
    }
}

fn check_vocab(tok: &TextTokenizer, vocab: usize) -> Result<()> {
    if tok.vocab_size() > vocab {
        return Err(TextError::Tokenizer {
            path: tok.path().to_path_buf(),
            reason: format!(
                "tokenizer has {} ids but the model vocabulary has {vocab}",
                tok.vocab_size()
            ),
        });
    }
    Ok(())
}

fn file_name(p: &Path) -> String {
    p.file_name().map_or_else(
        || p.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// SHA-256 (hex) of a file's bytes, read through a memory map (the CLIP checkpoint is 600 MB).
pub fn file_sha256(path: &Path) -> Result<String> {
    let file = std::fs::File::open(path).map_err(|e| TextError::io("open", path, e))?;
    // SAFETY: read-only map, only hashed; see `SafetensorsSource::open`.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| TextError::io("mmap", path, e))?;
    Ok(hex::encode(Sha256::digest(&map[..])))
}

fn identity<C: serde::Serialize>(
    kind: EncoderKind,
    weights: &str,
    provenance: String,
    pretrained: bool,
    dim: usize,
    tok: &TextTokenizer,
    config: &C,
) -> Result<EncoderIdentity> {
    let config_json = serde_json::to_string(config).map_err(|e| TextError::Config {
        path: "<config>".into(),
        reason: e.to_string(),
    })?;
    let mut h = Sha256::new();
    for part in [
        "avdc-text-encoder/1",
        kind.as_str(),
        weights,
        &format!("tokenizer-sha256:{}", tok.file_sha256()),
        &tok.rule(),
        &config_json,
    ] {
        h.update((part.len() as u64).to_le_bytes());
        h.update(part.as_bytes());
    }
    Ok(EncoderIdentity {
        kind,
        id: hex::encode(h.finalize()),
        provenance,
        pretrained,
        dim,
        max_length: tok.options().max_length,
    })
}
