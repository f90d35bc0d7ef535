//! One error type for the crate, so callers (the trainer, the `embed-text` CLI) can print a message that names the
//! file, tensor, key or text that failed, and match on the variant when they need to react (a stale cache is an
//! error the user must resolve, a missing weight file is a setup problem).

use std::path::PathBuf;

/// Everything that can go wrong while loading, tokenizing, encoding or caching.
#[derive(Debug, thiserror::Error)]
pub enum TextError {
    /// A file could not be opened, read, written or renamed.
    #[error("{op} {path}: {source}")]
    Io {
        /// What was being done ("read", "write", "rename", ...).
        op: &'static str,
        /// The file concerned.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A `config.json` could not be parsed or has an unsupported value.
    #[error("config {path}: {reason}")]
    Config {
        /// The config file (or a description of where the config came from).
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// The safetensors header of a weight file is malformed.
    #[error("weights {path}: {reason}")]
    Weights {
        /// The weight file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A tensor the model needs is absent from the weight file.
    #[error("weights {path}: cannot find tensor {name}")]
    MissingTensor {
        /// The weight file.
        path: PathBuf,
        /// The HF key that was looked up.
        name: String,
    },
    /// A tensor has a different shape than the config implies.
    #[error("weights {path}: tensor {name} has shape {found:?}, the config implies {expected:?}")]
    TensorShape {
        /// The weight file.
        path: PathBuf,
        /// The HF key.
        name: String,
        /// Shape the config implies.
        expected: Vec<usize>,
        /// Shape stored in the file.
        found: Vec<usize>,
    },
    /// A tensor has a dtype this loader does not convert to f32.
    #[error(
        "weights {path}: tensor {name} has unsupported dtype {dtype} (F32, F16, BF16 and F64 are read)"
    )]
    TensorDtype {
        /// The weight file.
        path: PathBuf,
        /// The HF key.
        name: String,
        /// The stored dtype, as safetensors names it.
        dtype: String,
    },
    /// The `tokenizers` crate failed to load a `tokenizer.json` or to encode a text.
    #[error("tokenizer {path}: {reason}")]
    Tokenizer {
        /// The tokenizer file.
        path: PathBuf,
        /// The message of the `tokenizers` crate, or what is wrong.
        reason: String,
    },
    /// Token ids or masks handed to a model do not fit it.
    #[error("invalid input: {0}")]
    Input(String),
    /// A cache file was written for another encoder than the one in use.
    #[error(
        "text cache {path} was built by encoder {found} but the encoder in use is {expected}; \
         rebuild it (avdc-data embed-text) or delete it"
    )]
    CacheIdentity {
        /// The cache file.
        path: PathBuf,
        /// The identity of the encoder in use.
        expected: String,
        /// The identity stored in the file.
        found: String,
    },
    /// A cache file does not have the layout this version writes.
    #[error("text cache {path}: {reason}")]
    CacheSchema {
        /// The cache file.
        path: PathBuf,
        /// What differs.
        reason: String,
    },
    /// Arrow failed to write or read a cache file.
    #[error("text cache {path}: arrow: {source}")]
    Arrow {
        /// The cache file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: arrow_schema::ArrowError,
    },
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, TextError>;

impl TextError {
    /// Reads a `config.json` and parses it with `parse`, naming `path` in either error.
    pub(crate) fn read_config<T>(
        path: &std::path::Path,
        parse: impl FnOnce(&str) -> std::result::Result<T, String>,
    ) -> Result<T> {
        let text = std::fs::read_to_string(path).map_err(|e| TextError::io("read", path, e))?;
        parse(&text).map_err(|reason| TextError::Config {
            path: path.to_path_buf(),
            reason,
        })
    }

    pub(crate) fn io(op: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        TextError::Io {
            op,
            path: path.into(),
            source,
        }
    }
}
