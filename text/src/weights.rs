//! Where model parameters come from: an HF safetensors file (by HF key) or a seeded random initialisation.
//!
//! Both encoders are built from one [`ParamSource`], so the code that walks the module tree (and so names every
//! key) exists once, and the random-init encoder used without downloaded weights has exactly the architecture the
//! real checkpoint is loaded into. Random values are drawn on the host from ChaCha8, not by the burn backend, so a
//! seed gives the same encoder on every device.

use std::collections::HashSet;
use std::fs::File;
use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safetensors::{Dtype, SafeTensors};

use crate::error::{Result, TextError};

/// How a parameter is initialised when no checkpoint is loaded (ignored when reading a file).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Init {
    /// Normal(0, std).
    Normal(f32),
    /// All zeros (biases).
    Zeros,
    /// All ones (norm gains).
    Ones,
}

/// A supplier of named f32 parameters with known shapes.
pub trait ParamSource {
    /// Returns the row-major values of parameter `name` with `shape`, or a typed error naming the key.
    fn fetch(&mut self, name: &str, shape: &[usize], init: Init) -> Result<Vec<f32>>;

    /// Returns the first of `names` that exists (checkpoints differ in how they spell tied weights).
    fn fetch_any(&mut self, names: &[&str], shape: &[usize], init: Init) -> Result<Vec<f32>> {
        let mut last = None;
        for name in names {
            match self.fetch(name, shape, init) {
                Err(e @ TextError::MissingTensor { .. }) => last = Some(e),
                other => return other,
            }
        }
        Err(last.unwrap_or_else(|| TextError::Input("fetch_any called without names".into())))
    }
}

/// A memory-mapped HF safetensors file. Keys the model does not ask for (CLIP's vision tower, T5's decoder) are
/// never read.
pub struct SafetensorsSource {
    path: PathBuf,
    map: memmap2::Mmap,
    read: HashSet<String>,
}

impl SafetensorsSource {
    /// Maps `path` and checks that its header parses.
    pub fn open(path: &Path) -> Result<Self> {
        let file = File::open(path).map_err(|e| TextError::io("open", path, e))?;
        // SAFETY: the map is read-only; the weights file is not expected to change while the model loads. A
        // concurrent truncation would be a user error that at worst faults this process, never corrupts data.
        let map =
            unsafe { memmap2::Mmap::map(&file) }.map_err(|e| TextError::io("mmap", path, e))?;
        SafeTensors::deserialize(&map).map_err(|e| TextError::Weights {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            map,
            read: HashSet::new(),
        })
    }

    /// The file this source reads.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Keys read so far (for diagnostics).
    pub fn keys_read(&self) -> usize {
        self.read.len()
    }
}

impl ParamSource for SafetensorsSource {
    fn fetch(&mut self, name: &str, shape: &[usize], _init: Init) -> Result<Vec<f32>> {
        // The header was validated in `open`; parsing it again is cheap (no tensor data is touched).
        let st = SafeTensors::deserialize(&self.map).map_err(|e| TextError::Weights {
            path: self.path.clone(),
            reason: e.to_string(),
        })?;
        let view = st.tensor(name).map_err(|_| TextError::MissingTensor {
            path: self.path.clone(),
            name: name.to_string(),
        })?;
        if view.shape() != shape {
            return Err(TextError::TensorShape {
                path: self.path.clone(),
                name: name.to_string(),
                expected: shape.to_vec(),
                found: view.shape().to_vec(),
            });
        }
        let values =
            bytes_to_f32(view.dtype(), view.data()).ok_or_else(|| TextError::TensorDtype {
                path: self.path.clone(),
                name: name.to_string(),
                dtype: format!("{:?}", view.dtype()),
            })?;
        self.read.insert(name.to_string());
        Ok(values)
    }
}

/// Converts little-endian safetensors bytes of a float dtype to f32; `None` for other dtypes.
fn bytes_to_f32(dtype: Dtype, data: &[u8]) -> Option<Vec<f32>> {
    Some(match dtype {
        Dtype::F32 => data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
        Dtype::F64 => data
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32)
            .collect(),
        Dtype::BF16 => data
            .chunks_exact(2)
            .map(|b| f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16))
            .collect(),
        Dtype::F16 => data
            .chunks_exact(2)
            .map(|b| f16_to_f32(u16::from_le_bytes([b[0], b[1]])))
            .collect(),
        _ => return None,
    })
}

/// IEEE 754 binary16 → binary32 (exact; subnormals, infinities and NaN included).
fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let frac = (h & 0x3ff) as u32;
    let bits = match (exp, frac) {
        (0, 0) => sign,
        (0, _) => {
            // Subnormal: value = frac · 2^-24; normalise it.
            let mut e = 113u32; // 127 - 15 + 1
            let mut f = frac;
            while f & 0x400 == 0 {
                f <<= 1;
                e -= 1;
            }
            sign | (e << 23) | ((f & 0x3ff) << 13)
        }
        (0x1f, _) => sign | 0x7f80_0000 | (frac << 13),
        _ => sign | ((exp + 112) << 23) | (frac << 13),
    };
    f32::from_bits(bits)
}

/// Seeded random parameters following the HF init rules each model passes in as [`Init`].
pub struct RandomSource {
    rng: ChaCha8Rng,
}

impl RandomSource {
    /// A source whose draws depend only on `seed` and on the order in which parameters are fetched.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl ParamSource for RandomSource {
    fn fetch(&mut self, _name: &str, shape: &[usize], init: Init) -> Result<Vec<f32>> {
        let n: usize = shape.iter().product();
        Ok(match init {
            Init::Zeros => vec![0.0; n],
            Init::Ones => vec![1.0; n],
            Init::Normal(std) => {
                let mut out = Vec::with_capacity(n);
                while out.len() < n {
                    // Box–Muller: two uniforms in (0,1] → two independent standard normals.
                    let u1: f32 = 1.0 - self.rng.random::<f32>();
                    let u2: f32 = self.rng.random::<f32>();
                    let r = (-2.0 * u1.ln()).sqrt();
                    let (s, c) = (std::f32::consts::TAU * u2).sin_cos();
                    out.push(std * r * c);
                    if out.len() < n {
                        out.push(std * r * s);
                    }
                }
                out
            }
        })
    }
}

/// Loads a PyTorch `nn.Linear` weight `[out, in]` and returns it transposed to `[in, out]`, so `x.matmul(w)`.
pub(crate) fn linear_weight(
    src: &mut dyn ParamSource,
    name: &str,
    d_in: usize,
    d_out: usize,
    init: Init,
    device: &Device,
) -> Result<Tensor<2>> {
    let w = src.fetch(name, &[d_out, d_in], init)?;
    let mut t = vec![0.0f32; w.len()];
    for o in 0..d_out {
        for i in 0..d_in {
            t[i * d_out + o] = w[o * d_in + i];
        }
    }
    Ok(Tensor::from_data(TensorData::new(t, [d_in, d_out]), device))
}

/// Loads a 1-D parameter (bias, norm gain).
pub(crate) fn vector(
    src: &mut dyn ParamSource,
    name: &str,
    n: usize,
    init: Init,
    device: &Device,
) -> Result<Tensor<1>> {
    let v = src.fetch(name, &[n], init)?;
    Ok(Tensor::from_data(TensorData::new(v, [n]), device))
}

/// Loads a 2-D parameter as stored (embedding tables `[rows, dim]`).
pub(crate) fn matrix(
    src: &mut dyn ParamSource,
    names: &[&str],
    rows: usize,
    cols: usize,
    init: Init,
    device: &Device,
) -> Result<Tensor<2>> {
    let v = src.fetch_any(names, &[rows, cols], init)?;
    Ok(Tensor::from_data(TensorData::new(v, [rows, cols]), device))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f16_conversion_matches_known_values() {
        // 0x3c00 = 1.0, 0xc000 = -2.0, 0x7bff = 65504 (max), 0x0001 = 2^-24 (min subnormal), 0x7c00 = inf.
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x7bff), 65504.0);
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
        assert_eq!(f16_to_f32(0x0200), 2f32.powi(-15));
        assert!(f16_to_f32(0x7c00).is_infinite());
        assert!(f16_to_f32(0x7e00).is_nan());
    }

    #[test]
    fn random_source_is_seeded_and_has_the_requested_std() {
        let a = RandomSource::new(7)
            .fetch("x", &[4000], Init::Normal(0.5))
            .unwrap();
        let b = RandomSource::new(7)
            .fetch("x", &[4000], Init::Normal(0.5))
            .unwrap();
        let c = RandomSource::new(8)
            .fetch("x", &[4000], Init::Normal(0.5))
            .unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        let mean = a.iter().sum::<f32>() / a.len() as f32;
        let var = a.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / a.len() as f32;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var.sqrt() - 0.5).abs() < 0.03, "std {}", var.sqrt());
    }
}
