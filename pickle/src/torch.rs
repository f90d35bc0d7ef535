//! `torch.save` checkpoints (the zip format, torch ≥ 1.6), read without torch and without executing anything.
//!
//! Why: AVDC's released weights (`model-24.pt`, ...) are torch checkpoints. The archive holds
//! `<root>/data.pkl` (a protocol-2 pickle whose tensors are `_rebuild_tensor_v2` calls on persistent-id
//! storages) and one stored member `<root>/data/<key>` per storage. [`TorchCheckpoint::open`] indexes the zip,
//! unpickles `data.pkl` into a [`Value`] tree and checks every referenced storage against its record; tensor data
//! is then read lazily, one tensor at a time, so a 3 GB file costs only what is asked for.
//!
//! Storages are identified by key, so tensors that share a storage (`model` and `ema.online_model` in AVDC)
//! read the same bytes. Any location string (`cpu`, `cuda:0`) is accepted: it is recorded, never acted on.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use crate::array::{bf16_to_f32, f16_to_f32};
use crate::tensor::{TorchDtype, TorchTensor};
use crate::value::Value;
use crate::vm::{Limits, PickleError, load_with};
use crate::zip::{ZipEntry, ZipError, ZipIndex, read_member_range};

/// Why a checkpoint could not be read. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum TorchError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The checkpoint.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The zip container is malformed.
    #[error("{path}: {source}")]
    Zip {
        /// The checkpoint.
        path: PathBuf,
        /// What was wrong.
        source: ZipError,
    },
    /// The archive is not a torch.save zip (no `*/data.pkl`, or several).
    #[error("{path}: not a torch.save zip archive: {reason}")]
    Layout {
        /// The checkpoint.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// `data.pkl` failed to unpickle.
    #[error("{path}: {member}: {source}")]
    Pickle {
        /// The checkpoint.
        path: PathBuf,
        /// The member (`model-1/data.pkl`).
        member: String,
        /// The pickle error.
        source: PickleError,
    },
    /// A storage is missing, too short, or referenced with two different dtypes.
    #[error("{path}: storage {key}: {reason}")]
    Storage {
        /// The checkpoint.
        path: PathBuf,
        /// The storage key.
        key: String,
        /// What was wrong.
        reason: String,
    },
    /// A tensor view does not fit its storage, or has the wrong dtype for the requested conversion.
    #[error("{path}: tensor {name}: {reason}")]
    Tensor {
        /// The checkpoint.
        path: PathBuf,
        /// The tensor's name (dict key path) or storage key.
        name: String,
        /// What was wrong.
        reason: String,
    },
}

/// A storage as found in the archive.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StorageRecord {
    /// Element type.
    pub dtype: TorchDtype,
    /// Saved location (`cpu`, `cuda:0`, ...).
    pub location: String,
    /// Element count from the persistent id.
    pub numel: u64,
    /// The zip member holding the bytes.
    pub entry: ZipEntry,
}

/// An opened `torch.save` checkpoint: the unpickled object tree plus an index of the storages.
#[derive(Debug)]
pub struct TorchCheckpoint {
    /// The file.
    pub path: PathBuf,
    /// The archive's root folder (`model-1`, `archive`), found from `*/data.pkl`.
    pub archive_root: String,
    /// Whether the storages are big-endian (`<root>/byteorder` = `big`; missing means little).
    pub big_endian: bool,
    /// The unpickled object (AVDC: a dict with `step`, `model`, `opt`, `ema`, `scaler`, `version`).
    pub root: Value,
    /// Every referenced storage, by key.
    pub storages: BTreeMap<String, StorageRecord>,
    /// The zip members.
    pub index: ZipIndex,
}

/// Opens a checkpoint (see [`TorchCheckpoint::open`]).
pub fn load(path: impl AsRef<Path>) -> Result<TorchCheckpoint, TorchError> {
    TorchCheckpoint::open(path)
}

fn collect_tensors<'v>(v: &'v Value, out: &mut Vec<&'v TorchTensor>) {
    match v {
        Value::Tensor(t) => out.push(t),
        Value::List(x) | Value::Tuple(x) | Value::Set(x) | Value::FrozenSet(x) => {
            x.iter().for_each(|e| collect_tensors(e, out))
        }
        Value::Dict(p) => p.iter().for_each(|(k, e)| {
            collect_tensors(k, out);
            collect_tensors(e, out)
        }),
        Value::Object {
            args,
            state,
            list_items,
            dict_items,
            ..
        } => {
            collect_tensors(args, out);
            if let Some(s) = state {
                collect_tensors(s, out);
            }
            list_items.iter().for_each(|e| collect_tensors(e, out));
            dict_items.iter().for_each(|(k, e)| {
                collect_tensors(k, out);
                collect_tensors(e, out)
            });
        }
        _ => {}
    }
}

impl TorchCheckpoint {
    /// Indexes the zip, unpickles `<root>/data.pkl` and checks every storage reference against its record.
    pub fn open(path: impl AsRef<Path>) -> Result<TorchCheckpoint, TorchError> {
        let path = path.as_ref().to_path_buf();
        let io = |source| TorchError::Io {
            path: path.clone(),
            source,
        };
        let mut f = File::open(&path).map_err(io)?;
        let index = ZipIndex::read(&mut f).map_err(|source| TorchError::Zip {
            path: path.clone(),
            source,
        })?;
        let pkls: Vec<&ZipEntry> = index
            .entries
            .iter()
            .filter(|e| e.name.ends_with("/data.pkl") && e.name.matches('/').count() == 1)
            .collect();
        let pkl = match pkls.as_slice() {
            [one] => (*one).clone(),
            [] => {
                return Err(TorchError::Layout {
                    path,
                    reason: "no <root>/data.pkl member".into(),
                });
            }
            many => {
                let names: Vec<&str> = many.iter().map(|e| e.name.as_str()).collect();
                return Err(TorchError::Layout {
                    path,
                    reason: format!("several data.pkl members: {names:?}"),
                });
            }
        };
        let archive_root = pkl.name.trim_end_matches("/data.pkl").to_string();
        let zip_err = |source| TorchError::Zip {
            path: path.clone(),
            source,
        };
        let bytes = read_member_range(&mut f, &pkl, 0, pkl.size).map_err(zip_err)?;
        let root = load_with(&bytes, &Limits::default()).map_err(|source| TorchError::Pickle {
            path: path.clone(),
            member: pkl.name.clone(),
            source,
        })?;
        let big_endian = match index.get(&format!("{archive_root}/byteorder")) {
            Some(e) => {
                let b = read_member_range(&mut f, e, 0, e.size.min(16)).map_err(zip_err)?;
                match String::from_utf8_lossy(&b).trim() {
                    "little" => false,
                    "big" => true,
                    other => {
                        return Err(TorchError::Layout {
                            path,
                            reason: format!("byteorder record says {other:?}"),
                        });
                    }
                }
            }
            None => false,
        };
        let mut tensors = Vec::new();
        collect_tensors(&root, &mut tensors);
        let mut storages: BTreeMap<String, StorageRecord> = BTreeMap::new();
        for t in tensors {
            let s = &t.storage;
            let err = |reason: String| TorchError::Storage {
                path: path.clone(),
                key: s.key.clone(),
                reason,
            };
            if let Some(prev) = storages.get(&s.key) {
                if prev.dtype != s.dtype || prev.numel != s.numel {
                    return Err(err(format!(
                        "referenced as {} × {} and as {} × {}",
                        prev.numel,
                        prev.dtype.name(),
                        s.numel,
                        s.dtype.name()
                    )));
                }
                continue;
            }
            let name = format!("{archive_root}/data/{}", s.key);
            let entry = index
                .get(&name)
                .ok_or_else(|| err(format!("no zip member {name}")))?
                .clone();
            let need = s
                .numel
                .checked_mul(s.dtype.size() as u64)
                .ok_or_else(|| err("numel overflows".into()))?;
            if entry.size < need {
                return Err(err(format!(
                    "{} × {} needs {need} bytes, record has {}",
                    s.numel,
                    s.dtype.name(),
                    entry.size
                )));
            }
            storages.insert(
                s.key.clone(),
                StorageRecord {
                    dtype: s.dtype,
                    location: s.location.clone(),
                    numel: s.numel,
                    entry,
                },
            );
        }
        Ok(TorchCheckpoint {
            path,
            archive_root,
            big_endian,
            root,
            storages,
            index,
        })
    }

    /// The tensors of the dict `root[key]` (a state dict), in order, keyed by name. Non-tensor entries are skipped.
    pub fn state_dict(&self, key: &str) -> Result<Vec<(String, TorchTensor)>, TorchError> {
        let d = self
            .root
            .get(key)
            .and_then(Value::as_dict)
            .ok_or_else(|| TorchError::Layout {
                path: self.path.clone(),
                reason: format!("no dict under key {key:?}"),
            })?;
        Ok(d.iter()
            .filter_map(|(k, v)| Some((k.as_str()?.to_string(), v.as_tensor()?.clone())))
            .collect())
    }

    /// Reads the elements of `t` in C order as raw little-endian-normalised element bytes.
    fn read_elements(
        &self,
        t: &TorchTensor,
        name: &str,
    ) -> Result<(TorchDtype, Vec<u8>), TorchError> {
        let terr = |reason: String| TorchError::Tensor {
            path: self.path.clone(),
            name: name.to_string(),
            reason,
        };
        let rec = self
            .storages
            .get(&t.storage.key)
            .ok_or_else(|| terr(format!("storage {} not indexed", t.storage.key)))?;
        let es = rec.dtype.size() as u64;
        let numel = t
            .shape
            .iter()
            .try_fold(1u64, |a, &d| a.checked_mul(d))
            .ok_or_else(|| terr("shape overflows".into()))?;
        if numel == 0 {
            return Ok((rec.dtype, Vec::new()));
        }
        // Last element touched by the view, in storage elements.
        let mut last = t.offset;
        for (&d, &s) in t.shape.iter().zip(&t.stride) {
            last = (d - 1)
                .checked_mul(s)
                .and_then(|x| x.checked_add(last))
                .ok_or_else(|| terr("view overflows".into()))?;
        }
        if last >= rec.numel {
            return Err(terr(format!(
                "view (offset {}, size {:?}, stride {:?}) reaches element {last} of a {}-element storage",
                t.offset, t.shape, t.stride, rec.numel
            )));
        }
        let mut f = File::open(&self.path).map_err(|source| TorchError::Io {
            path: self.path.clone(),
            source,
        })?;
        let zip_err = |source| TorchError::Zip {
            path: self.path.clone(),
            source,
        };
        let span = (last - t.offset + 1) * es;
        let raw = read_member_range(&mut f, &rec.entry, t.offset * es, span).map_err(zip_err)?;
        let es = es as usize;
        let mut out = if t.is_contiguous() {
            raw
        } else {
            let mut out = Vec::with_capacity(numel as usize * es);
            let nd = t.shape.len();
            let mut idx = vec![0u64; nd];
            for _ in 0..numel {
                let off: u64 = idx.iter().zip(&t.stride).map(|(i, s)| i * s).sum();
                let o = off as usize * es;
                out.extend_from_slice(&raw[o..o + es]);
                for ax in (0..nd).rev() {
                    idx[ax] += 1;
                    if idx[ax] < t.shape[ax] {
                        break;
                    }
                    idx[ax] = 0;
                }
            }
            out
        };
        if self.big_endian && es > 1 {
            out.chunks_exact_mut(es).for_each(|c| c.reverse());
        }
        Ok((rec.dtype, out))
    }

    /// Reads a floating-point tensor as f32 in C order (f16/bf16 widen exactly, f64 rounds). `name` is used in
    /// errors only.
    pub fn read_f32(&self, t: &TorchTensor, name: &str) -> Result<Vec<f32>, TorchError> {
        let (dtype, b) = self.read_elements(t, name)?;
        Ok(match dtype {
            TorchDtype::F32 => b
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            TorchDtype::F16 => b
                .chunks_exact(2)
                .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
                .collect(),
            TorchDtype::BF16 => b
                .chunks_exact(2)
                .map(|c| bf16_to_f32(u16::from_le_bytes([c[0], c[1]])))
                .collect(),
            TorchDtype::F64 => b
                .chunks_exact(8)
                .map(|c| {
                    f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32
                })
                .collect(),
            other => {
                return Err(TorchError::Tensor {
                    path: self.path.clone(),
                    name: name.to_string(),
                    reason: format!(
                        "dtype {} is not floating point (use read_i64)",
                        other.name()
                    ),
                });
            }
        })
    }

    /// Reads an integer or bool tensor as i64 in C order. `name` is used in errors only.
    pub fn read_i64(&self, t: &TorchTensor, name: &str) -> Result<Vec<i64>, TorchError> {
        let (dtype, b) = self.read_elements(t, name)?;
        Ok(match dtype {
            TorchDtype::I64 => b
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect(),
            TorchDtype::I32 => b
                .chunks_exact(4)
                .map(|c| i64::from(i32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            TorchDtype::I16 => b
                .chunks_exact(2)
                .map(|c| i64::from(i16::from_le_bytes([c[0], c[1]])))
                .collect(),
            TorchDtype::I8 => b.iter().map(|&x| i64::from(x as i8)).collect(),
            TorchDtype::U8 | TorchDtype::Bool => b.iter().map(|&x| i64::from(x)).collect(),
            other => {
                return Err(TorchError::Tensor {
                    path: self.path.clone(),
                    name: name.to_string(),
                    reason: format!(
                        "dtype {} is not an integer type (use read_f32)",
                        other.name()
                    ),
                });
            }
        })
    }
}
