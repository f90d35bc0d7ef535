//! Named tensors in safetensors files, written with a deterministic layout.
//!
//! The `safetensors` crate reads our files (and HF's); the writer is our own because byte-identical output for
//! the same state is a requirement of exact resume (the crate's writer orders optional metadata through a
//! `HashMap`). Tensors are laid out in name order, the header is JSON with sorted keys padded to 8 bytes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Element data of a tensor.
#[derive(Debug, Clone, PartialEq)]
pub enum TensorData {
    /// 32-bit floats.
    F32(Vec<f32>),
    /// 64-bit signed integers.
    I64(Vec<i64>),
}

impl TensorData {
    fn len(&self) -> usize {
        match self {
            TensorData::F32(v) => v.len(),
            TensorData::I64(v) => v.len(),
        }
    }
    fn dtype(&self) -> &'static str {
        match self {
            TensorData::F32(_) => "F32",
            TensorData::I64(_) => "I64",
        }
    }
    fn byte_len(&self) -> usize {
        match self {
            TensorData::F32(v) => v.len() * 4,
            TensorData::I64(v) => v.len() * 8,
        }
    }
}

/// One tensor of a safetensors file (its name is its key in [`TensorFile`]).
#[derive(Debug, Clone, PartialEq)]
pub struct FileTensor {
    /// Shape (row-major).
    pub shape: Vec<usize>,
    /// Elements, `shape.iter().product()` of them.
    pub data: TensorData,
}

impl FileTensor {
    /// An f32 tensor.
    pub fn f32(shape: Vec<usize>, data: Vec<f32>) -> FileTensor {
        FileTensor {
            shape,
            data: TensorData::F32(data),
        }
    }
    /// The f32 data, if this is an f32 tensor.
    pub fn as_f32(&self) -> Option<&[f32]> {
        match &self.data {
            TensorData::F32(v) => Some(v),
            TensorData::I64(_) => None,
        }
    }
}

/// Errors reading or writing tensor files.
#[derive(Debug, thiserror::Error)]
pub enum TensorError {
    /// The tensor's element count does not match its shape.
    #[error("tensor {name}: shape {shape:?} needs {expected} elements, got {got}")]
    ShapeMismatch {
        /// Tensor name.
        name: String,
        /// Declared shape.
        shape: Vec<usize>,
        /// Elements the shape needs.
        expected: usize,
        /// Elements given.
        got: usize,
    },
    /// The file is not a valid safetensors file.
    #[error("{path}: not a valid safetensors file: {reason}")]
    Format {
        /// File (or `<memory>`).
        path: String,
        /// Parser message.
        reason: String,
    },
    /// A tensor has a dtype we do not read.
    #[error("{path}: tensor {name} has unsupported dtype {dtype}")]
    Dtype {
        /// File.
        path: String,
        /// Tensor name.
        name: String,
        /// Its dtype.
        dtype: String,
    },
    /// Reading the file failed.
    #[error("cannot read {path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
}

/// A set of named tensors plus string metadata: the content of one safetensors file.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TensorFile {
    /// Tensors by name.
    pub tensors: BTreeMap<String, FileTensor>,
    /// `__metadata__` entries.
    pub metadata: BTreeMap<String, String>,
}

impl TensorFile {
    /// Adds an f32 tensor, checking its element count.
    pub fn insert_f32(
        &mut self,
        name: &str,
        shape: Vec<usize>,
        data: Vec<f32>,
    ) -> Result<(), TensorError> {
        self.insert(name, FileTensor::f32(shape, data))
    }

    /// Adds a tensor, checking its element count.
    pub fn insert(&mut self, name: &str, t: FileTensor) -> Result<(), TensorError> {
        let expected: usize = t.shape.iter().product();
        if expected != t.data.len() {
            return Err(TensorError::ShapeMismatch {
                name: name.to_string(),
                shape: t.shape.clone(),
                expected,
                got: t.data.len(),
            });
        }
        self.tensors.insert(name.to_string(), t);
        Ok(())
    }

    /// Serialises to safetensors bytes; the same content always gives the same bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut header = serde_json::Map::new();
        if !self.metadata.is_empty() {
            let m: serde_json::Map<String, serde_json::Value> = self
                .metadata
                .iter()
                .map(|(k, v)| (k.clone(), serde_json::Value::String(v.clone())))
                .collect();
            header.insert("__metadata__".into(), serde_json::Value::Object(m));
        }
        let mut offset = 0usize;
        for (name, t) in &self.tensors {
            let n = t.data.byte_len();
            header.insert(
                name.clone(),
                serde_json::json!({
                    "dtype": t.data.dtype(),
                    "shape": t.shape,
                    "data_offsets": [offset, offset + n],
                }),
            );
            offset += n;
        }
        let mut head = serde_json::Value::Object(header).to_string().into_bytes();
        head.resize(head.len().next_multiple_of(8), b' ');
        let mut out = Vec::with_capacity(8 + head.len() + offset);
        out.extend_from_slice(&(head.len() as u64).to_le_bytes());
        out.extend_from_slice(&head);
        for t in self.tensors.values() {
            match &t.data {
                TensorData::F32(v) => v
                    .iter()
                    .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
                TensorData::I64(v) => v
                    .iter()
                    .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
            }
        }
        out
    }

    /// Parses safetensors bytes (F32, F64 → f32, I64 and I32 → i64 are accepted). `what` names the source in errors.
    pub fn from_bytes(bytes: &[u8], what: &str) -> Result<TensorFile, TensorError> {
        use safetensors::Dtype;
        let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| TensorError::Format {
            path: what.to_string(),
            reason: e.to_string(),
        })?;
        let (_, meta) =
            safetensors::SafeTensors::read_metadata(bytes).map_err(|e| TensorError::Format {
                path: what.to_string(),
                reason: e.to_string(),
            })?;
        let mut out = TensorFile::default();
        if let Some(m) = meta.metadata() {
            out.metadata = m.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        }
        for (name, view) in st.iter() {
            let d = view.data();
            let data = match view.dtype() {
                Dtype::F32 => TensorData::F32(
                    d.chunks_exact(4)
                        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                        .collect(),
                ),
                Dtype::F64 => TensorData::F32(
                    d.chunks_exact(8)
                        .map(|c| {
                            let mut b = [0u8; 8];
                            b.copy_from_slice(c);
                            f64::from_le_bytes(b) as f32
                        })
                        .collect(),
                ),
                Dtype::I64 => TensorData::I64(
                    d.chunks_exact(8)
                        .map(|c| {
                            let mut b = [0u8; 8];
                            b.copy_from_slice(c);
                            i64::from_le_bytes(b)
                        })
                        .collect(),
                ),
                Dtype::I32 => TensorData::I64(
                    d.chunks_exact(4)
                        .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as i64)
                        .collect(),
                ),
                other => {
                    return Err(TensorError::Dtype {
                        path: what.to_string(),
                        name: name.to_string(),
                        dtype: format!("{other:?}"),
                    });
                }
            };
            out.tensors.insert(
                name.to_string(),
                FileTensor {
                    shape: view.shape().to_vec(),
                    data,
                },
            );
        }
        Ok(out)
    }

    /// Reads a safetensors file.
    pub fn read(path: &Path) -> Result<TensorFile, TensorError> {
        let bytes = std::fs::read(path).map_err(|source| TensorError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        TensorFile::from_bytes(&bytes, &path.display().to_string())
    }
}
