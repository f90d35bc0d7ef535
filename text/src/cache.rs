//! Text-embedding cache: every distinct task text encoded once, stored as an Arrow IPC file in the dataset folder.
//!
//! The original re-runs CLIP on every training batch (`goal_diffusion.py:850-853`) although CLIP is frozen and a
//! dataset has a handful of distinct texts (11 in Meta-World). Each text is encoded here **padded to
//! `max_length` (77)**, and a batch is assembled by slicing every row to the batch's longest real length `L`.
//! This reproduces AVDC's batch-longest encoding exactly (up to float rounding of different matmul shapes): pads
//! are masked as keys in every layer, so no query — real or pad — sees anything beyond the real tokens, and the
//! output at position `p < L` does not depend on how far the padding goes. For CLIP the causal mask adds nothing
//! to this; for T5 the mask alone suffices (the relative bias depends on positions only). Tests check it.
//!
//! A cache is valid only for the encoder that wrote it: its schema metadata holds the [`EncoderIdentity`], and
//! [`TextCache::open`] refuses a file whose identity or layout differs, naming the file and both identities.
//! Files are written to a temporary name, fsynced and renamed.

use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{
    FixedSizeListBuilder, Float32Builder, StringBuilder, UInt8Builder, UInt32Builder,
};
use arrow_array::{
    Array, ArrayRef, FixedSizeListArray, Float32Array, RecordBatch, StringArray, UInt8Array,
    UInt32Array,
};
use arrow_ipc::reader::FileReader;
use arrow_ipc::writer::FileWriter;
use arrow_schema::{DataType, Field, Metadata, Schema};

use crate::encoder::{EncoderIdentity, EncoderKind, FrozenTextEncoder};
use crate::error::{Result, TextError};
use crate::tokenizer::Padding;

/// Layout version written to (and required in) the schema metadata.
pub const CACHE_VERSION: &str = "avdc-text-cache/1";

const K_VERSION: &str = "avdc.text_cache.version";
const K_ID: &str = "avdc.encoder.id";
const K_KIND: &str = "avdc.encoder.kind";
const K_PROVENANCE: &str = "avdc.encoder.provenance";
const K_PRETRAINED: &str = "avdc.encoder.pretrained";
const K_SEQ: &str = "avdc.seq_len";
const K_DIM: &str = "avdc.dim";

/// One cached text: its tokens and hidden states padded to the cache's `seq_len` N.
#[derive(Debug, Clone, PartialEq)]
pub struct CachedText {
    /// Real tokens (specials included), ≤ N.
    pub num_tokens: usize,
    /// `[N]` token ids.
    pub input_ids: Vec<u32>,
    /// `[N]` 1 on real tokens, 0 on pads.
    pub attention_mask: Vec<u8>,
    /// `[N, D]` row-major `last_hidden_state`.
    pub hidden: Vec<f32>,
}

/// In-memory cache of one encoder's embeddings, optionally backed by a file.
#[derive(Debug, Clone)]
pub struct TextCache {
    identity: EncoderIdentity,
    seq_len: usize,
    entries: HashMap<String, CachedText>,
    order: Vec<String>,
}

impl TextCache {
    /// An empty cache for `identity` (rows of `identity.max_length` × `identity.dim`).
    pub fn empty(identity: EncoderIdentity) -> Self {
        Self {
            seq_len: identity.max_length,
            identity,
            entries: HashMap::new(),
            order: Vec::new(),
        }
    }

    /// `text-cache-<kind>-<first 16 hex digits of the identity>.arrow`.
    pub fn file_name(identity: &EncoderIdentity) -> String {
        format!("text-cache-{}-{}.arrow", identity.kind, identity.short_id())
    }

    /// Where the cache of `identity` lives in dataset folder `dir`.
    pub fn path_in(dir: &Path, identity: &EncoderIdentity) -> PathBuf {
        dir.join(Self::file_name(identity))
    }

    /// Encodes every distinct text of `texts` (in first-seen order) with `encoder`, `batch_size` texts per
    /// forward pass.
    pub fn build(encoder: &FrozenTextEncoder, texts: &[String], batch_size: usize) -> Result<Self> {
        let mut cache = Self::empty(encoder.identity().clone());
        cache.insert_missing(encoder, texts, batch_size.max(1))?;
        Ok(cache)
    }

    /// Builds the cache of `texts` and writes it to [`path_in`](Self::path_in)`(dir, …)`; returns the path.
    pub fn build_in_dir(
        dir: &Path,
        encoder: &FrozenTextEncoder,
        texts: &[String],
        batch_size: usize,
    ) -> Result<PathBuf> {
        let cache = Self::build(encoder, texts, batch_size)?;
        let path = Self::path_in(dir, encoder.identity());
        cache.write(&path)?;
        Ok(path)
    }

    /// The identity of the encoder whose embeddings these are.
    pub fn identity(&self) -> &EncoderIdentity {
        &self.identity
    }

    /// Padded length N of every row.
    pub fn seq_len(&self) -> usize {
        self.seq_len
    }

    /// Number of texts.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// True when no text is cached.
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// The cached texts in insertion order.
    pub fn texts(&self) -> &[String] {
        &self.order
    }

    /// The entry of `text`, if cached.
    pub fn get(&self, text: &str) -> Option<&CachedText> {
        self.entries.get(text)
    }

    /// Encodes the texts of `texts` not yet cached (padded to N) and adds them; returns how many were added.
    pub fn insert_missing(
        &mut self,
        encoder: &FrozenTextEncoder,
        texts: &[String],
        batch_size: usize,
    ) -> Result<usize> {
        let id = encoder.identity();
        if id.id != self.identity.id {
            return Err(TextError::CacheIdentity {
                path: "<in-memory cache>".into(),
                expected: id.to_string(),
                found: self.identity.to_string(),
            });
        }
        let mut seen = HashSet::new();
        let missing: Vec<String> = texts
            .iter()
            .filter(|t| !self.entries.contains_key(t.as_str()) && seen.insert(t.as_str()))
            .cloned()
            .collect();
        let (n, d) = (self.seq_len, id.dim);
        for chunk in missing.chunks(batch_size.max(1)) {
            let enc = encoder.encode_padded(chunk, Padding::Fixed(n))?;
            let values: Vec<f32> = enc
                .hidden
                .into_data()
                .try_into_vec_as::<f32>()
                .map_err(|e| TextError::Input(format!("reading encoder output: {e:?}")))?;
            for (r, text) in chunk.iter().enumerate() {
                let mask: Vec<u8> = enc.tokens.attention_mask[r]
                    .iter()
                    .map(|&m| (m != 0) as u8)
                    .collect();
                let entry = CachedText {
                    num_tokens: mask.iter().filter(|&&m| m != 0).count(),
                    input_ids: enc.tokens.input_ids[r].clone(),
                    attention_mask: mask,
                    hidden: values[r * n * d..(r + 1) * n * d].to_vec(),
                };
                self.entries.insert(text.clone(), entry);
                self.order.push(text.clone());
            }
        }
        Ok(missing.len())
    }

    /// Writes the cache as an Arrow IPC file: temporary name in the same folder, fsync, rename.
    pub fn write(&self, path: &Path) -> Result<()> {
        let (n, d) = (self.seq_len, self.identity.dim);
        let arrow_err = |source| TextError::Arrow {
            path: path.to_path_buf(),
            source,
        };
        let schema = Arc::new(schema(n, d).with_metadata(self.metadata()));
        let mut text = StringBuilder::new();
        let mut num_tokens = UInt32Builder::new();
        let mut ids = FixedSizeListBuilder::new(UInt32Builder::new(), n as i32)
            .with_field(Arc::new(Field::new("item", DataType::UInt32, false)));
        let mut mask = FixedSizeListBuilder::new(UInt8Builder::new(), n as i32)
            .with_field(Arc::new(Field::new("item", DataType::UInt8, false)));
        let mut hidden = FixedSizeListBuilder::new(Float32Builder::new(), (n * d) as i32)
            .with_field(Arc::new(Field::new("item", DataType::Float32, false)));
        for t in &self.order {
            let e = &self.entries[t];
            text.append_value(t);
            num_tokens.append_value(e.num_tokens as u32);
            ids.values().append_slice(&e.input_ids);
            ids.append(true);
            mask.values().append_slice(&e.attention_mask);
            mask.append(true);
            hidden.values().append_slice(&e.hidden);
            hidden.append(true);
        }
        let columns: Vec<ArrayRef> = vec![
            Arc::new(text.finish()),
            Arc::new(num_tokens.finish()),
            Arc::new(ids.finish()),
            Arc::new(mask.finish()),
            Arc::new(hidden.finish()),
        ];
        let batch = RecordBatch::try_new(schema.clone(), columns).map_err(arrow_err)?;

        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let name = path
            .file_name()
            .map_or_else(|| "text-cache".into(), |n| n.to_string_lossy().into_owned());
        let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
        let result = (|| {
            let file = File::create(&tmp).map_err(|e| TextError::io("create", &tmp, e))?;
            let mut writer = FileWriter::try_new_buffered(file, &schema).map_err(arrow_err)?;
            writer.write(&batch).map_err(arrow_err)?;
            writer.finish().map_err(arrow_err)?;
            let mut buf = writer.into_inner().map_err(arrow_err)?;
            buf.flush().map_err(|e| TextError::io("write", &tmp, e))?;
            let file = buf
                .into_inner()
                .map_err(|e| TextError::io("write", &tmp, e.into_error()))?;
            file.sync_all()
                .map_err(|e| TextError::io("fsync", &tmp, e))?;
            std::fs::rename(&tmp, path).map_err(|e| TextError::io("rename", path, e))?;
            if let Ok(d) = File::open(dir) {
                // Persist the rename; not every platform can fsync a directory, so a failure here is not fatal.
                let _ = d.sync_all();
            }
            Ok(())
        })();
        if result.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        result
    }

    /// Reads the identity stored in a cache file without checking it.
    pub fn read_identity(path: &Path) -> Result<EncoderIdentity> {
        let file = File::open(path).map_err(|e| TextError::io("open", path, e))?;
        let reader =
            FileReader::try_new_buffered(file, None).map_err(|source| TextError::Arrow {
                path: path.to_path_buf(),
                source,
            })?;
        identity_from_metadata(path, reader.schema().metadata())
    }

    /// Opens a cache file and checks that `expected` wrote it; a different identity or layout is an error that
    /// names the file and both identities.
    pub fn open(path: &Path, expected: &EncoderIdentity) -> Result<Self> {
        let file = File::open(path).map_err(|e| TextError::io("open", path, e))?;
        let arrow_err = |source| TextError::Arrow {
            path: path.to_path_buf(),
            source,
        };
        let reader = FileReader::try_new_buffered(file, None).map_err(arrow_err)?;
        let schema = reader.schema();
        let found = identity_from_metadata(path, schema.metadata())?;
        if found.id != expected.id {
            return Err(TextError::CacheIdentity {
                path: path.to_path_buf(),
                expected: expected.to_string(),
                found: found.to_string(),
            });
        }
        let (n, d) = (found.max_length, found.dim);
        if (n, d) != (expected.max_length, expected.dim) {
            return Err(schema_err(
                path,
                format!(
                    "rows are [{n}, {d}], the encoder produces [{}, {}]",
                    expected.max_length, expected.dim
                ),
            ));
        }
        let want = schema_fields(n, d);
        let got: Vec<(String, DataType)> = schema
            .fields()
            .iter()
            .map(|f| (f.name().clone(), f.data_type().clone()))
            .collect();
        let want_pairs: Vec<(String, DataType)> = want
            .iter()
            .map(|f| (f.name().clone(), f.data_type().clone()))
            .collect();
        if got != want_pairs {
            return Err(schema_err(
                path,
                format!("columns {got:?} differ from the expected {want_pairs:?}"),
            ));
        }
        let mut cache = Self::empty(expected.clone());
        for batch in reader {
            let batch = batch.map_err(arrow_err)?;
            cache.read_batch(path, &batch, n, d)?;
        }
        Ok(cache)
    }

    fn read_batch(&mut self, path: &Path, batch: &RecordBatch, n: usize, d: usize) -> Result<()> {
        let col = |i: usize| batch.column(i).clone();
        let bad = |what: &str| {
            schema_err(
                path,
                format!("column {what} has an unexpected type or nulls"),
            )
        };
        let text = col(0);
        let text = text
            .as_any()
            .downcast_ref::<StringArray>()
            .ok_or_else(|| bad("text"))?;
        let ntok = col(1);
        let ntok = ntok
            .as_any()
            .downcast_ref::<UInt32Array>()
            .ok_or_else(|| bad("num_tokens"))?;
        let list = |i: usize, what: &str| -> Result<ArrayRef> {
            let c = col(i);
            let l = c
                .as_any()
                .downcast_ref::<FixedSizeListArray>()
                .ok_or_else(|| bad(what))?;
            if l.null_count() > 0 {
                return Err(bad(what));
            }
            Ok(l.values().clone())
        };
        let ids = list(2, "input_ids")?;
        let ids = ids
            .as_any()
            .downcast_ref::<UInt32Array>()
            .ok_or_else(|| bad("input_ids"))?;
        let mask = list(3, "attention_mask")?;
        let mask = mask
            .as_any()
            .downcast_ref::<UInt8Array>()
            .ok_or_else(|| bad("attention_mask"))?;
        let hidden = list(4, "hidden")?;
        let hidden = hidden
            .as_any()
            .downcast_ref::<Float32Array>()
            .ok_or_else(|| bad("hidden"))?;
        if text.null_count() > 0 || ntok.null_count() > 0 {
            return Err(bad("text/num_tokens"));
        }
        for r in 0..batch.num_rows() {
            let t = text.value(r).to_string();
            let entry = CachedText {
                num_tokens: ntok.value(r) as usize,
                input_ids: ids.values()[r * n..(r + 1) * n].to_vec(),
                attention_mask: mask.values()[r * n..(r + 1) * n].to_vec(),
                hidden: hidden.values()[r * n * d..(r + 1) * n * d].to_vec(),
            };
            if entry.num_tokens == 0 || entry.num_tokens > n {
                return Err(schema_err(
                    path,
                    format!("row {r} ({t:?}) has num_tokens {}", entry.num_tokens),
                ));
            }
            if self.entries.insert(t.clone(), entry).is_some() {
                return Err(schema_err(path, format!("text {t:?} appears twice")));
            }
            self.order.push(t);
        }
        Ok(())
    }

    fn metadata(&self) -> Metadata {
        let id = &self.identity;
        Metadata::new()
            .with(K_VERSION, CACHE_VERSION)
            .with(K_ID, id.id.clone())
            .with(K_KIND, id.kind.as_str())
            .with(K_PROVENANCE, id.provenance.clone())
            .with(K_PRETRAINED, id.pretrained.to_string())
            .with(K_SEQ, self.seq_len.to_string())
            .with(K_DIM, id.dim.to_string())
    }
}

fn schema_err(path: &Path, reason: String) -> TextError {
    TextError::CacheSchema {
        path: path.to_path_buf(),
        reason,
    }
}

fn schema_fields(n: usize, d: usize) -> Vec<Field> {
    let item = |t: DataType| Arc::new(Field::new("item", t, false));
    vec![
        Field::new("text", DataType::Utf8, false),
        Field::new("num_tokens", DataType::UInt32, false),
        Field::new(
            "input_ids",
            DataType::FixedSizeList(item(DataType::UInt32), n as i32),
            false,
        ),
        Field::new(
            "attention_mask",
            DataType::FixedSizeList(item(DataType::UInt8), n as i32),
            false,
        ),
        Field::new(
            "hidden",
            DataType::FixedSizeList(item(DataType::Float32), (n * d) as i32),
            false,
        ),
    ]
}

fn schema(n: usize, d: usize) -> Schema {
    Schema::new(schema_fields(n, d))
}

fn identity_from_metadata(path: &Path, md: &Metadata) -> Result<EncoderIdentity> {
    let get = |k: &str| {
        md.get(k).cloned().ok_or_else(|| {
            schema_err(
                path,
                format!("schema metadata lacks {k} (not a text cache of this version)"),
            )
        })
    };
    let version = get(K_VERSION)?;
    if version != CACHE_VERSION {
        return Err(schema_err(
            path,
            format!("layout {version:?}, this build reads {CACHE_VERSION:?}"),
        ));
    }
    let kind = match get(K_KIND)?.as_str() {
        "clip" => EncoderKind::Clip,
        "t5" => EncoderKind::T5,
        other => return Err(schema_err(path, format!("unknown encoder kind {other:?}"))),
    };
    let num = |k: &str| -> Result<usize> {
        let v = get(k)?;
        v.parse()
            .map_err(|_| schema_err(path, format!("{k} = {v:?} is not a number")))
    };
    Ok(EncoderIdentity {
        kind,
        id: get(K_ID)?,
        provenance: get(K_PROVENANCE)?,
        pretrained: get(K_PRETRAINED)? == "true",
        dim: num(K_DIM)?,
        max_length: num(K_SEQ)?,
    })
}
