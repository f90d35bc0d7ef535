//! A small pickle virtual machine that understands the opcodes and the numpy/torch globals our inputs use and
//! executes nothing else: unknown globals become opaque values, never calls.
//!
//! Why our own: the inputs AVDC users have are Python pickles (Bridge `obs_dict.pkl`/`policy_out.pkl`,
//! Meta-World `action.pkl`, Bridge `out.npy` object arrays, torch checkpoints). Existing Rust readers either
//! refuse numpy globals or drop the dtype, and a general unpickler is a code-execution hazard. This crate:
//!
//! - [`load`]: protocols 0–5 → [`Value`], with every declared length checked against the bytes left and every
//!   resource capped ([`Limits`]); malformed input is a typed [`PickleError`] with the opcode and byte offset.
//! - [`npy`]: `.npy` v1/v2/v3 headers and payloads, including object arrays whose payload is a pickle.
//! - [`torch`]: `torch.save` zip checkpoints with lazily read tensors.
//! - [`load_action_lists`]: the Meta-World `action.pkl` helper.
#![deny(missing_docs)]

pub mod array;
mod build;
mod error;
mod globals;
pub mod npy;
mod opcodes;
pub mod tensor;
mod text;
pub mod torch;
pub mod value;
mod vm;
pub mod zip;

use std::path::{Path, PathBuf};

pub use array::{ArrayData, ArrayError, NdArray};
pub use tensor::{TorchDtype, TorchStorage, TorchTensor};
pub use value::{ByteOrder, Dtype, DtypeKind, Value};
pub use vm::{Limits, PickleError, load, load_with, load_with_len};

/// A file-level failure: which file, and why.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The pickle is malformed or hostile.
    #[error("{path}: {source}")]
    Pickle {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        source: PickleError,
    },
    /// The `.npy` is malformed.
    #[error("{path}: {source}")]
    Npy {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        source: npy::NpyError,
    },
    /// The file parsed, but its content is not laid out as expected.
    #[error("{path}: {what}")]
    Layout {
        /// The file.
        path: PathBuf,
        /// What was expected and what was found (names the key or index).
        what: String,
    },
}

fn read(path: &Path) -> Result<Vec<u8>, Error> {
    std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads and unpickles a `.pkl` file with the default [`Limits`].
pub fn load_file(path: impl AsRef<Path>) -> Result<Value, Error> {
    let path = path.as_ref();
    let bytes = read(path)?;
    load(&bytes).map_err(|source| Error::Pickle {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads an `.npy` file (numeric or object array) with the default [`Limits`].
pub fn load_npy_file(path: impl AsRef<Path>) -> Result<Value, Error> {
    let path = path.as_ref();
    let bytes = read(path)?;
    npy::load(&bytes, &Limits::default()).map_err(|source| Error::Npy {
        path: path.to_path_buf(),
        source,
    })
}

/// Converts one action/state vector: a numeric ndarray (any shape, flattened in C order), or a list/tuple of
/// numbers. `what` names the item in errors.
pub fn vector_f32(v: &Value, path: &Path, what: &str) -> Result<Vec<f32>, Error> {
    let layout = |w: String| Error::Layout {
        path: path.to_path_buf(),
        what: w,
    };
    match v {
        Value::NdArray(a) => a.to_f32_vec().map_err(|e| layout(format!("{what}: {e}"))),
        Value::List(x) | Value::Tuple(x) => x
            .iter()
            .enumerate()
            .map(|(i, e)| {
                e.as_f64()
                    .map(|f| f as f32)
                    .ok_or_else(|| layout(format!("{what}[{i}] is a {}", e.type_name())))
            })
            .collect(),
        other => Err(layout(format!(
            "{what} is a {}, not an array or list of numbers",
            other.type_name()
        ))),
    }
}

/// Reads an AVDC Meta-World `action.pkl`: a list of episodes, each a list of action vectors (float64 `(4,)`
/// arrays in AVDC's files), as `episodes[e][t][k]` in f32.
///
/// An episode may also be a 2-d ndarray (one row per step). Anything else is [`Error::Layout`] naming the index.
pub fn load_action_lists(path: impl AsRef<Path>) -> Result<Vec<Vec<Vec<f32>>>, Error> {
    let path = path.as_ref();
    let root = load_file(path)?;
    let layout = |w: String| Error::Layout {
        path: path.to_path_buf(),
        what: w,
    };
    let episodes = root.as_seq().ok_or_else(|| {
        layout(format!(
            "top level is a {}, not a list of action lists",
            root.type_name()
        ))
    })?;
    let mut out = Vec::with_capacity(episodes.len());
    for (e, ep) in episodes.iter().enumerate() {
        let steps = match ep {
            Value::List(x) | Value::Tuple(x) => x
                .iter()
                .enumerate()
                .map(|(t, a)| vector_f32(a, path, &format!("episode {e} action {t}")))
                .collect::<Result<Vec<_>, _>>()?,
            Value::NdArray(a) if a.shape.len() == 2 => {
                let flat = a
                    .to_f32_vec()
                    .map_err(|err| layout(format!("episode {e}: {err}")))?;
                let k = a.shape[1].max(1);
                flat.chunks(k).map(<[f32]>::to_vec).collect()
            }
            other => {
                return Err(layout(format!(
                    "episode {e} is a {}, not a list of actions",
                    other.type_name()
                )));
            }
        };
        out.push(steps);
    }
    Ok(out)
}
