//! Tokenizers loaded from HF `tokenizer.json` through the `tokenizers` crate (no BPE/unigram code of our own), with
//! the truncation and padding the original applies.
//!
//! AVDC calls `CLIPTokenizer(texts, padding=True, truncation=True, max_length=128)` (`goal_diffusion.py:850-853`):
//! pad to the longest text of the batch, pad id `<|endoftext|>`, attention mask 0 on pads. CLIP has 77 positions, so
//! a text of more than 77 tokens would crash the original; this port truncates at 77 (`[bos, 75 tokens, eos]`, the
//! `tokenizers` crate keeps room for the special tokens). [`Padding::Fixed`] pads every text to the same length
//! (77), which the text-embedding cache uses.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};
use tokenizers::utils::padding::{PaddingDirection, PaddingParams, PaddingStrategy, pad_encodings};
use tokenizers::utils::truncation::{TruncationDirection, TruncationParams, TruncationStrategy};

use crate::error::{Result, TextError};

/// How a batch is padded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Padding {
    /// To the longest text of the batch (AVDC's `padding=True`).
    BatchLongest,
    /// Every row to exactly this many tokens (`padding="max_length"`); must be ≥ the truncation length.
    Fixed(usize),
}

/// Truncation and padding settings, plus which token pads.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TokenizerOptions {
    /// The padding token, looked up in the tokenizer's vocabulary.
    pub pad_token: String,
    /// Longest sequence kept, special tokens included.
    pub max_length: usize,
    /// Default padding of [`TextTokenizer::encode`].
    pub padding: Padding,
}

impl TokenizerOptions {
    /// CLIP: pad with `<|endoftext|>`, truncate at 77, pad to the batch's longest.
    pub fn clip() -> Self {
        Self {
            pad_token: "<|endoftext|>".into(),
            max_length: 77,
            padding: Padding::BatchLongest,
        }
    }

    /// T5: pad with `<pad>` (id 0), truncate at 77 (the same layout as CLIP's cache; AVDC has no T5 path to follow,
    /// HF's own default would be 512), pad to the batch's longest.
    pub fn t5() -> Self {
        Self {
            pad_token: "<pad>".into(),
            max_length: 77,
            padding: Padding::BatchLongest,
        }
    }

    /// The same options with another truncation length.
    pub fn with_max_length(mut self, max_length: usize) -> Self {
        self.max_length = max_length;
        self
    }

    /// The same options with another default padding.
    pub fn with_padding(mut self, padding: Padding) -> Self {
        self.padding = padding;
        self
    }
}

/// A padded batch of token ids, `[B, L]` each.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TokenBatch {
    /// Token ids per row, all rows of one length.
    pub input_ids: Vec<Vec<u32>>,
    /// 1 on real tokens (specials included), 0 on padding.
    pub attention_mask: Vec<Vec<u32>>,
}

impl TokenBatch {
    /// A batch from ids and mask; fails unless both are rectangular and of the same shape.
    pub fn new(input_ids: Vec<Vec<u32>>, attention_mask: Vec<Vec<u32>>) -> Result<Self> {
        let l = input_ids.first().map_or(0, Vec::len);
        let ok = input_ids.len() == attention_mask.len()
            && input_ids
                .iter()
                .zip(&attention_mask)
                .all(|(a, m)| a.len() == l && m.len() == l);
        if !ok {
            return Err(TextError::Input(
                "token ids and attention mask must be [B, L] of one shape".into(),
            ));
        }
        Ok(Self {
            input_ids,
            attention_mask,
        })
    }

    /// Number of rows B.
    pub fn len(&self) -> usize {
        self.input_ids.len()
    }

    /// True when there are no rows.
    pub fn is_empty(&self) -> bool {
        self.input_ids.is_empty()
    }

    /// Padded length L.
    pub fn seq_len(&self) -> usize {
        self.input_ids.first().map_or(0, Vec::len)
    }

    /// Real token count per row (sum of the mask).
    pub fn lengths(&self) -> Vec<usize> {
        self.attention_mask
            .iter()
            .map(|m| m.iter().filter(|&&x| x != 0).count())
            .collect()
    }
}

/// A `tokenizer.json` tokenizer with fixed truncation and a padding token.
#[derive(Clone)]
pub struct TextTokenizer {
    inner: tokenizers::Tokenizer,
    path: PathBuf,
    options: TokenizerOptions,
    pad_id: u32,
    file_sha256: String,
}

impl std::fmt::Debug for TextTokenizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TextTokenizer")
            .field("path", &self.path)
            .field("options", &self.options)
            .field("pad_id", &self.pad_id)
            .finish()
    }
}

impl TextTokenizer {
    /// Loads `tokenizer.json`; any padding/truncation stored in the file is replaced by `options`.
    pub fn from_file(path: &Path, options: TokenizerOptions) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| TextError::io("read", path, e))?;
        let tok_err = |reason: String| TextError::Tokenizer {
            path: path.to_path_buf(),
            reason,
        };
        let mut inner =
            tokenizers::Tokenizer::from_bytes(&bytes).map_err(|e| tok_err(e.to_string()))?;
        if options.max_length < 2 {
            return Err(tok_err(format!(
                "max_length {} leaves no room for special tokens",
                options.max_length
            )));
        }
        if let Padding::Fixed(n) = options.padding
            && n < options.max_length
        {
            return Err(tok_err(format!(
                "fixed padding to {n} is shorter than max_length {}",
                options.max_length
            )));
        }
        let pad_id = inner.token_to_id(&options.pad_token).ok_or_else(|| {
            tok_err(format!(
                "pad token {:?} is not in the vocabulary",
                options.pad_token
            ))
        })?;
        inner.with_padding(None);
        inner
            .with_truncation(Some(TruncationParams {
                direction: TruncationDirection::Right,
                max_length: options.max_length,
                strategy: TruncationStrategy::LongestFirst,
                stride: 0,
            }))
            .map_err(|e| tok_err(e.to_string()))?;
        Ok(Self {
            inner,
            path: path.to_path_buf(),
            options,
            pad_id,
            file_sha256: hex::encode(Sha256::digest(&bytes)),
        })
    }

    /// The options it was loaded with.
    pub fn options(&self) -> &TokenizerOptions {
        &self.options
    }

    /// Id of the padding token.
    pub fn pad_id(&self) -> u32 {
        self.pad_id
    }

    /// The `tokenizer.json` it was loaded from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// SHA-256 (hex) of the `tokenizer.json` bytes, part of the encoder identity.
    pub fn file_sha256(&self) -> &str {
        &self.file_sha256
    }

    /// Vocabulary size including added tokens.
    pub fn vocab_size(&self) -> usize {
        self.inner.get_vocab_size(true)
    }

    /// The padding/truncation rule as a stable string, part of the encoder identity.
    pub fn rule(&self) -> String {
        let padding = match self.options.padding {
            Padding::BatchLongest => "batch_longest".to_string(),
            Padding::Fixed(n) => format!("fixed:{n}"),
        };
        format!(
            "pad_token={:?} pad_id={} truncation=right:{} padding={padding}",
            self.options.pad_token, self.pad_id, self.options.max_length
        )
    }

    /// Tokenizes with the default padding of the options.
    pub fn encode(&self, texts: &[String]) -> Result<TokenBatch> {
        self.encode_with(texts, self.options.padding)
    }

    /// Tokenizes with special tokens, truncation at `max_length`, and the given padding (right side, mask 0 on
    /// pads).
    pub fn encode_with(&self, texts: &[String], padding: Padding) -> Result<TokenBatch> {
        if texts.is_empty() {
            return Err(TextError::Input("no texts to tokenize".into()));
        }
        let tok_err = |reason: String| TextError::Tokenizer {
            path: self.path.clone(),
            reason,
        };
        let inputs: Vec<&str> = texts.iter().map(String::as_str).collect();
        let mut encodings = self
            .inner
            .encode_batch(inputs, true)
            .map_err(|e| tok_err(e.to_string()))?;
        let strategy = match padding {
            Padding::BatchLongest => PaddingStrategy::BatchLongest,
            Padding::Fixed(n) if n >= self.options.max_length => PaddingStrategy::Fixed(n),
            Padding::Fixed(n) => {
                return Err(TextError::Input(format!(
                    "fixed padding to {n} is shorter than max_length {}",
                    self.options.max_length
                )));
            }
        };
        let params = PaddingParams {
            strategy,
            direction: PaddingDirection::Right,
            pad_to_multiple_of: None,
            pad_id: self.pad_id,
            pad_type_id: 0,
            pad_token: self.options.pad_token.clone(),
        };
        pad_encodings(&mut encodings, &params).map_err(|e| tok_err(e.to_string()))?;
        TokenBatch::new(
            encodings.iter().map(|e| e.get_ids().to_vec()).collect(),
            encodings
                .iter()
                .map(|e| e.get_attention_mask().to_vec())
                .collect(),
        )
    }
}
