//! The lookup the trainer uses: embeddings of a batch of texts, served from the dataset's [`TextCache`] when it has
//! them and encoded on the fly (then memoised) when it does not, assembled as AVDC's batch-longest `[B, L, D]`.
//!
//! Each cached row is padded to `max_length` (77); a batch takes the first `L` rows of each, `L` = the longest real
//! token count in the batch, which equals the original's per-batch CLIP call (see [`crate::cache`] for why).

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};

use crate::cache::{CachedText, TextCache};
use crate::encoder::{EncoderIdentity, FrozenTextEncoder};
use crate::error::{Result, TextError};

/// A batch of text embeddings as AVDC feeds them to the Perceiver: `[B, L, D]` with L the longest real token
/// count of the batch, pad positions included.
#[derive(Debug, Clone, PartialEq)]
pub struct TextEmbeddings {
    /// `[B, L, D]` row-major.
    pub values: Vec<f32>,
    /// `[B, L]` 1 on real tokens (the original does not forward it; kept for callers that want it).
    pub attention_mask: Vec<u8>,
    /// B.
    pub batch: usize,
    /// L.
    pub seq_len: usize,
    /// D.
    pub dim: usize,
    /// Who encoded them.
    pub identity: EncoderIdentity,
}

impl TextEmbeddings {
    /// The embeddings as a `[B, L, D]` tensor on `device`.
    pub fn to_tensor(&self, device: &Device) -> Tensor<3> {
        Tensor::from_data(
            TensorData::new(self.values.clone(), [self.batch, self.seq_len, self.dim]),
            device,
        )
    }
}

/// Embeds texts through a cache, encoding (and memoising) texts the cache lacks.
#[derive(Debug, Clone)]
pub struct TextEmbedder {
    encoder: FrozenTextEncoder,
    cache: TextCache,
    hits: usize,
    misses: usize,
}

impl TextEmbedder {
    /// No cache file: every distinct text is encoded once, on first use.
    pub fn new(encoder: FrozenTextEncoder) -> Self {
        let cache = TextCache::empty(encoder.identity().clone());
        Self::from_parts(encoder, cache)
    }

    /// Uses the cache file at `path`, refusing it if another encoder wrote it.
    pub fn open(encoder: FrozenTextEncoder, path: &Path) -> Result<Self> {
        let cache = TextCache::open(path, encoder.identity())?;
        Ok(Self::from_parts(encoder, cache))
    }

    /// Uses the dataset folder's cache for this encoder when it exists ([`TextCache::path_in`]), else starts
    /// empty. Returns whether a file was loaded.
    pub fn for_dataset(encoder: FrozenTextEncoder, dir: &Path) -> Result<(Self, bool)> {
        let path = TextCache::path_in(dir, encoder.identity());
        if path.exists() {
            Ok((Self::open(encoder, &path)?, true))
        } else {
            Ok((Self::new(encoder), false))
        }
    }

    fn from_parts(encoder: FrozenTextEncoder, cache: TextCache) -> Self {
        Self {
            encoder,
            cache,
            hits: 0,
            misses: 0,
        }
    }

    /// The encoder identity (log it, store it in run configs).
    pub fn identity(&self) -> &EncoderIdentity {
        self.encoder.identity()
    }

    /// The cache, including texts encoded on the fly.
    pub fn cache(&self) -> &TextCache {
        &self.cache
    }

    /// The encoder.
    pub fn encoder(&self) -> &FrozenTextEncoder {
        &self.encoder
    }

    /// `(texts served from the cache, texts encoded on the fly)` so far.
    pub fn stats(&self) -> (usize, usize) {
        (self.hits, self.misses)
    }

    /// Embeddings of `texts` (duplicates allowed), `[B, L, D]` with L = the longest real token count among them.
    pub fn embed(&mut self, texts: &[String]) -> Result<TextEmbeddings> {
        if texts.is_empty() {
            return Err(TextError::Input("no texts to embed".into()));
        }
        let added = self.cache.insert_missing(&self.encoder, texts, 64)?;
        self.misses += added;
        self.hits += texts.len() - added;
        let (n, d) = (self.cache.seq_len(), self.encoder.dim());
        let entries: Vec<&CachedText> = texts
            .iter()
            .map(|t| {
                self.cache.get(t).ok_or_else(|| {
                    TextError::Input(format!("text {t:?} missing from the cache after encoding"))
                })
            })
            .collect::<Result<_>>()?;
        let l = entries
            .iter()
            .map(|e| e.num_tokens)
            .max()
            .unwrap_or(1)
            .clamp(1, n);
        let mut values = Vec::with_capacity(texts.len() * l * d);
        let mut attention_mask = Vec::with_capacity(texts.len() * l);
        for e in &entries {
            values.extend_from_slice(&e.hidden[..l * d]);
            attention_mask.extend_from_slice(&e.attention_mask[..l]);
        }
        Ok(TextEmbeddings {
            values,
            attention_mask,
            batch: texts.len(),
            seq_len: l,
            dim: d,
            identity: self.encoder.identity().clone(),
        })
    }

    /// [`embed`](Self::embed) as a `[B, L, D]` tensor on `device`.
    pub fn embed_tensor(&mut self, texts: &[String], device: &Device) -> Result<Tensor<3>> {
        Ok(self.embed(texts)?.to_tensor(device))
    }
}
