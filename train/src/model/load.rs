//! Weights by name: load a state dict (map or safetensors file) into the model, export it back.
//!
//! Why our own visitor instead of burn-store: the module tree already *is* the PyTorch key path
//! (field names, `Vec`/tuple indices = `nn.ModuleList`/`nn.Sequential` indices; the only extra
//! level, the [`super::unet::Layer`] enum variant, is dropped), and every tensor keeps PyTorch's
//! layout, so a checkpoint loads by exact name with no remapping table, no transposes and no extra
//! dependency. Loading is strict: a missing key, an unexpected key or a wrong shape is a typed
//! [`WeightsError`] naming the tensor (and both shapes). Parameters that are loaded are never
//! initialised randomly first (burn's lazy init), so loading a 200M-parameter checkpoint allocates
//! each tensor once.
//!
//! Checkpoint prefixes (see the unet-tiny fixture README): the online weights are
//! `ckpt['model']['model.unet.' + key]`, the EMA weights `ckpt['ema']['ema_model.model.unet.' + key]`.
//! Pass the prefix; keys outside it are ignored, keys inside it must all match.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::Write;
use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Tensor, TensorData};
use safetensors::{Dtype, SafeTensors};

/// A host-side float32 tensor with its shape (row-major).
#[derive(Debug, Clone, PartialEq)]
pub struct HostTensor {
    /// Dimensions.
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values.
    pub data: Vec<f32>,
}

/// Why a set of weights does not fit the model, or cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The model has a parameter the weights lack.
    #[error("missing tensor `{name}` (expected shape {expected:?})")]
    Missing {
        /// Full key, prefix included.
        name: String,
        /// The model's shape for it.
        expected: Vec<usize>,
    },
    /// The weights hold a tensor under the prefix that the model has no parameter for.
    #[error("unexpected tensor `{name}`: the model has no parameter of that name")]
    Unexpected {
        /// Full key, prefix included.
        name: String,
    },
    /// Same name, different shape.
    #[error("tensor `{name}`: model expects shape {expected:?}, weights have {found:?}")]
    Shape {
        /// Full key, prefix included.
        name: String,
        /// The model's shape.
        expected: Vec<usize>,
        /// The stored shape.
        found: Vec<usize>,
    },
    /// The stored element type is not a float type we convert.
    #[error("tensor `{name}`: unsupported dtype {dtype} (expected F32, F64, F16 or BF16)")]
    Dtype {
        /// Full key.
        name: String,
        /// The stored dtype.
        dtype: String,
    },
    /// A host tensor whose value count does not match its shape.
    #[error("tensor `{name}`: {len} values do not fill shape {shape:?}")]
    Length {
        /// Full key.
        name: String,
        /// Number of values.
        len: usize,
        /// Declared shape.
        shape: Vec<usize>,
    },
    /// Reading a tensor back from the device failed.
    #[error("tensor `{name}`: reading back from the device failed: {reason}")]
    Readback {
        /// The parameter name.
        name: String,
        /// The backend's message.
        reason: String,
    },
    /// File I/O.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Not a valid safetensors file (or serialisation failed).
    #[error("{path}: safetensors: {source}")]
    Safetensors {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: safetensors::SafeTensorError,
    },
}

/// Tracks the dotted key of the parameter being visited; enum variants add no segment.
#[derive(Default)]
pub(crate) struct KeyPath(Vec<Option<String>>);

impl KeyPath {
    pub(crate) fn enter(&mut self, name: &str, container_type: &str) {
        let skip = container_type.starts_with("Enum:");
        self.0.push((!skip).then(|| name.to_string()));
    }
    pub(crate) fn exit(&mut self) {
        self.0.pop();
    }
    pub(crate) fn key(&self) -> String {
        let parts: Vec<&str> = self.0.iter().flatten().map(String::as_str).collect();
        parts.join(".")
    }
}

/// One parameter of a module: its state-dict key and shape (no tensor is initialised).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ParamInfo {
    /// The state-dict key, e.g. `input_blocks.1.0.in_layers.2.temporal_conv.weight`.
    pub name: String,
    /// Its shape.
    pub shape: Vec<usize>,
}

struct ShapeLister {
    path: KeyPath,
    out: Vec<ParamInfo>,
}

impl ModuleVisitor for ShapeLister {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path.enter(name, container_type);
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.exit();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.out.push(ParamInfo {
            name: self.path.key(),
            shape: param.lazy_shape().to_vec(),
        });
    }
}

/// Every float parameter of `module` in visit order, with its key and shape; initialises nothing.
pub fn param_infos<M: Module>(module: &M) -> Vec<ParamInfo> {
    let mut lister = ShapeLister {
        path: KeyPath::default(),
        out: Vec::new(),
    };
    module.visit(&mut lister);
    lister.out
}

/// Where the loader takes tensors from.
trait TensorSource {
    /// Removes and converts the tensor stored under `key`, if any.
    fn take(&mut self, key: &str) -> Option<Result<HostTensor, WeightsError>>;
    /// Keys starting with `prefix` that were not taken, sorted.
    fn leftover(&self, prefix: &str) -> Vec<String>;
}

impl TensorSource for HashMap<String, HostTensor> {
    fn take(&mut self, key: &str) -> Option<Result<HostTensor, WeightsError>> {
        self.remove(key).map(Ok)
    }
    fn leftover(&self, prefix: &str) -> Vec<String> {
        let mut keys: Vec<String> = self
            .keys()
            .filter(|k| k.starts_with(prefix))
            .cloned()
            .collect();
        keys.sort();
        keys
    }
}

struct SafetensorsSource<'a> {
    file: SafeTensors<'a>,
    taken: HashSet<String>,
}

impl TensorSource for SafetensorsSource<'_> {
    fn take(&mut self, key: &str) -> Option<Result<HostTensor, WeightsError>> {
        let view = self.file.tensor(key).ok()?;
        self.taken.insert(key.to_string());
        Some(
            decode_floats(key, view.dtype(), view.data()).map(|data| HostTensor {
                shape: view.shape().to_vec(),
                data,
            }),
        )
    }
    fn leftover(&self, prefix: &str) -> Vec<String> {
        let mut keys: Vec<String> = self
            .file
            .names()
            .into_iter()
            .filter(|k| k.starts_with(prefix) && !self.taken.contains(*k))
            .map(str::to_string)
            .collect();
        keys.sort();
        keys
    }
}

/// Converts little-endian float bytes of a supported dtype to f32.
fn decode_floats(name: &str, dtype: Dtype, bytes: &[u8]) -> Result<Vec<f32>, WeightsError> {
    let out = match dtype {
        Dtype::F32 => bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
        Dtype::F64 => bytes
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32)
            .collect(),
        Dtype::BF16 => bytes
            .chunks_exact(2)
            .map(|b| f32::from_bits(u32::from(u16::from_le_bytes([b[0], b[1]])) << 16))
            .collect(),
        Dtype::F16 => bytes
            .chunks_exact(2)
            .map(|b| f16_to_f32(u16::from_le_bytes([b[0], b[1]])))
            .collect(),
        other => {
            return Err(WeightsError::Dtype {
                name: name.to_string(),
                dtype: format!("{other:?}"),
            });
        }
    };
    Ok(out)
}

/// IEEE 754 binary16 → binary32 (exact).
fn f16_to_f32(h: u16) -> f32 {
    let sign = u32::from(h >> 15) << 31;
    let exp = u32::from((h >> 10) & 0x1f);
    let frac = u32::from(h & 0x3ff);
    let bits = match (exp, frac) {
        (0, 0) => sign,
        (0, _) => {
            // Subnormal: value = frac · 2^-24.
            let v = frac as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -v } else { v };
        }
        (0x1f, 0) => sign | 0x7f80_0000,
        (0x1f, _) => sign | 0x7fc0_0000 | (frac << 13),
        _ => sign | ((exp + 112) << 23) | (frac << 13),
    };
    f32::from_bits(bits)
}

struct Loader<'s, S: TensorSource> {
    path: KeyPath,
    prefix: &'s str,
    source: &'s mut S,
    error: Option<WeightsError>,
}

impl<S: TensorSource> ModuleMapper for Loader<'_, S> {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path.enter(name, container_type);
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.exit();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        if self.error.is_some() {
            return param;
        }
        let name = format!("{}{}", self.prefix, self.path.key());
        let expected = param.lazy_shape().to_vec();
        let stored = match self.source.take(&name) {
            None => {
                self.error = Some(WeightsError::Missing { name, expected });
                return param;
            }
            Some(Err(e)) => {
                self.error = Some(e);
                return param;
            }
            Some(Ok(t)) => t,
        };
        if stored.shape != expected {
            self.error = Some(WeightsError::Shape {
                name,
                expected,
                found: stored.shape,
            });
            return param;
        }
        if stored.data.len() != expected.iter().product::<usize>() {
            self.error = Some(WeightsError::Length {
                name,
                len: stored.data.len(),
                shape: expected,
            });
            return param;
        }
        let device = param.lazy_device();
        let shape = stored.shape;
        let tensor = device.memory_persistent_allocations(stored.data, |data| {
            Tensor::<D>::from_data(TensorData::new(data, shape.clone()), &device)
        });
        let id = param.id;
        param.transform_for_load(tensor, id)
    }
}

fn load_from<M: Module, S: TensorSource>(
    module: M,
    source: &mut S,
    prefix: &str,
) -> Result<M, WeightsError> {
    let mut loader = Loader {
        path: KeyPath::default(),
        prefix,
        source,
        error: None,
    };
    let module = module.map(&mut loader);
    if let Some(e) = loader.error {
        return Err(e);
    }
    if let Some(name) = source.leftover(prefix).into_iter().next() {
        return Err(WeightsError::Unexpected { name });
    }
    Ok(module)
}

/// Loads every parameter of `module` from `tensors[prefix + key]`, strictly.
///
/// Keys not starting with `prefix` are ignored; under the prefix, missing, unexpected and
/// wrongly shaped tensors are errors (the first one in module order; unexpected keys last).
pub fn load_tensors<M: Module>(
    module: M,
    mut tensors: HashMap<String, HostTensor>,
    prefix: &str,
) -> Result<M, WeightsError> {
    load_from(module, &mut tensors, prefix)
}

/// [`load_tensors`] from a safetensors file (F32, F64, F16 or BF16 tensors).
pub fn load_safetensors<M: Module>(
    module: M,
    path: &Path,
    prefix: &str,
) -> Result<M, WeightsError> {
    let bytes = std::fs::read(path).map_err(|source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let file = SafeTensors::deserialize(&bytes).map_err(|source| WeightsError::Safetensors {
        path: path.to_path_buf(),
        source,
    })?;
    let mut source = SafetensorsSource {
        file,
        taken: HashSet::new(),
    };
    load_from(module, &mut source, prefix)
}

struct Exporter {
    path: KeyPath,
    out: BTreeMap<String, HostTensor>,
    error: Option<WeightsError>,
}

impl ModuleVisitor for Exporter {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path.enter(name, container_type);
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.exit();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if self.error.is_some() {
            return;
        }
        let name = self.path.key();
        let tensor = param.val();
        let shape = tensor.dims().to_vec();
        match tensor.into_data().try_into_vec_as::<f32>() {
            Ok(data) => {
                self.out.insert(name, HostTensor { shape, data });
            }
            Err(e) => {
                self.error = Some(WeightsError::Readback {
                    name,
                    reason: format!("{e:?}"),
                })
            }
        }
    }
}

/// Every parameter of `module` by state-dict key (no prefix), read back as f32.
pub fn export_tensors<M: Module>(module: &M) -> Result<BTreeMap<String, HostTensor>, WeightsError> {
    let mut exporter = Exporter {
        path: KeyPath::default(),
        out: BTreeMap::new(),
        error: None,
    };
    module.visit(&mut exporter);
    match exporter.error {
        Some(e) => Err(e),
        None => Ok(exporter.out),
    }
}

struct GradExporter<'g> {
    path: KeyPath,
    grads: &'g burn::tensor::Gradients,
    out: BTreeMap<String, HostTensor>,
    error: Option<WeightsError>,
}

impl ModuleVisitor for GradExporter<'_> {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path.enter(name, container_type);
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.exit();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if self.error.is_some() || !param.is_initialized() {
            return;
        }
        let Some(grad) = param.val().grad(self.grads) else {
            return;
        };
        let name = self.path.key();
        let shape = grad.dims().to_vec();
        match grad.into_data().try_into_vec_as::<f32>() {
            Ok(data) => {
                self.out.insert(name, HostTensor { shape, data });
            }
            Err(e) => {
                self.error = Some(WeightsError::Readback {
                    name,
                    reason: format!("{e:?}"),
                })
            }
        }
    }
}

/// The gradients `grads` (from `loss.backward()`) holds for `module`'s parameters, by state-dict
/// key; parameters without a gradient (untouched or frozen) are absent.
pub fn export_grads<M: Module>(
    module: &M,
    grads: &burn::tensor::Gradients,
) -> Result<BTreeMap<String, HostTensor>, WeightsError> {
    let mut exporter = GradExporter {
        path: KeyPath::default(),
        grads,
        out: BTreeMap::new(),
        error: None,
    };
    module.visit(&mut exporter);
    match exporter.error {
        Some(e) => Err(e),
        None => Ok(exporter.out),
    }
}

/// Writes `tensors` (keys prefixed with `prefix`) as an F32 safetensors file, atomically: a
/// temporary file in the same folder, fsync, rename.
pub fn save_safetensors(
    tensors: &BTreeMap<String, HostTensor>,
    prefix: &str,
    path: &Path,
) -> Result<(), WeightsError> {
    let io_err = |source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    };
    let bytes: Vec<(String, Vec<u8>)> = tensors
        .iter()
        .map(|(k, t)| {
            let raw = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
            (format!("{prefix}{k}"), raw)
        })
        .collect();
    let mut views = Vec::with_capacity(bytes.len());
    for ((name, raw), t) in bytes.iter().zip(tensors.values()) {
        let view = safetensors::tensor::TensorView::new(Dtype::F32, t.shape.clone(), raw).map_err(
            |source| WeightsError::Safetensors {
                path: path.to_path_buf(),
                source,
            },
        )?;
        views.push((name.as_str(), view));
    }
    let buffer =
        safetensors::serialize(views, None).map_err(|source| WeightsError::Safetensors {
            path: path.to_path_buf(),
            source,
        })?;

    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "weights".into());
    let tmp = path.with_file_name(format!(".{file_name}.tmp-{}", std::process::id()));
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(&buffer)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            // Persist the rename itself; not every platform can open a directory for sync.
            if let Ok(d) = std::fs::File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(())
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io_err(e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f16_conversion_is_exact_on_known_values() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
        assert_eq!(f16_to_f32(0x0001), 5.960_464_5e-8);
        assert_eq!(f16_to_f32(0x7c00), f32::INFINITY);
        assert!(f16_to_f32(0x7e00).is_nan());
    }

    #[test]
    fn enum_variants_add_no_key_segment() {
        let mut p = KeyPath::default();
        p.enter("input_blocks", "Struct:UNetModel");
        p.enter("1", "Vec");
        p.enter("0", "Vec");
        p.enter("Res", "Enum:Layer");
        p.enter("in_layers", "Struct:ResBlock");
        p.enter("2", "Tuple");
        assert_eq!(p.key(), "input_blocks.1.0.in_layers.2");
        p.exit();
        assert_eq!(p.key(), "input_blocks.1.0.in_layers");
    }
}
