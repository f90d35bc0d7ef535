//! Shared helpers of the diffusion / EMA / optimizer golden tests: locating `$AVDC_GOLDEN_DIR`,
//! reading safetensors fixtures into burn tensors, and comparing with a named tolerance.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::PathBuf;

use burn::tensor::{Device, Int, Tensor, TensorData};
use safetensors::{Dtype, SafeTensors};

pub use avdc_testdata::golden_dir;

/// A fixture file's path, failing (never skipping) when it is missing.
pub fn fixture_path(sub: &str) -> PathBuf {
    let p = golden_dir().join(sub);
    assert!(
        p.is_file(),
        "golden fixture missing: {} (set AVDC_GOLDEN_DIR to a folder with the golden layout)",
        p.display()
    );
    p
}

/// A host tensor of one fixture entry.
#[derive(Debug, Clone)]
pub struct Host {
    pub shape: Vec<usize>,
    pub f32: Vec<f32>,
    pub f64: Vec<f64>,
    pub i64: Vec<i64>,
}

/// All tensors of one safetensors file.
pub struct Fixture {
    pub path: PathBuf,
    pub tensors: HashMap<String, Host>,
}

impl Fixture {
    pub fn open(sub: &str) -> Self {
        let path = fixture_path(sub);
        let bytes =
            std::fs::read(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
        let st = SafeTensors::deserialize(&bytes)
            .unwrap_or_else(|e| panic!("parsing {}: {e}", path.display()));
        let mut tensors = HashMap::new();
        for (name, view) in st.iter() {
            let d = view.data();
            let mut h = Host {
                shape: view.shape().to_vec(),
                f32: vec![],
                f64: vec![],
                i64: vec![],
            };
            match view.dtype() {
                Dtype::F32 => {
                    h.f32 = d
                        .chunks_exact(4)
                        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                        .collect()
                }
                Dtype::F64 => {
                    h.f64 = d
                        .chunks_exact(8)
                        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                        .collect()
                }
                Dtype::I64 => {
                    h.i64 = d
                        .chunks_exact(8)
                        .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
                        .collect()
                }
                other => panic!(
                    "{}: tensor `{name}` has unsupported dtype {other:?}",
                    path.display()
                ),
            }
            tensors.insert(name.to_string(), h);
        }
        Self { path, tensors }
    }

    pub fn get(&self, name: &str) -> &Host {
        self.tensors
            .get(name)
            .unwrap_or_else(|| panic!("{}: tensor `{name}` missing", self.path.display()))
    }

    pub fn f32(&self, name: &str) -> &[f32] {
        let h = self.get(name);
        assert!(
            !h.f32.is_empty() || h.shape.iter().product::<usize>() == 0,
            "{}: `{name}` is not f32",
            self.path.display()
        );
        &h.f32
    }

    pub fn f64(&self, name: &str) -> &[f64] {
        &self.get(name).f64
    }

    pub fn i64(&self, name: &str) -> &[i64] {
        &self.get(name).i64
    }

    pub fn shape(&self, name: &str) -> Vec<usize> {
        self.get(name).shape.clone()
    }

    /// Timesteps stored as int64, as `usize`.
    pub fn timesteps(&self, name: &str) -> Vec<usize> {
        self.i64(name).iter().map(|&v| v as usize).collect()
    }

    pub fn t<const D: usize>(&self, name: &str, device: &Device) -> Tensor<D> {
        let h = self.get(name);
        assert_eq!(
            h.shape.len(),
            D,
            "{}: `{name}` has rank {}, test wants {D}",
            self.path.display(),
            h.shape.len()
        );
        Tensor::from_data(TensorData::new(h.f32.clone(), h.shape.clone()), device)
    }

    /// Entry `index` along the first axis of a `[N, ...]` f32 tensor, as a rank-`D` tensor.
    pub fn slice<const D: usize>(&self, name: &str, index: usize, device: &Device) -> Tensor<D> {
        let h = self.get(name);
        let inner: Vec<usize> = h.shape[1..].to_vec();
        assert_eq!(
            inner.len(),
            D,
            "{}: `{name}` slices have rank {}",
            self.path.display(),
            inner.len()
        );
        let n: usize = inner.iter().product();
        Tensor::from_data(
            TensorData::new(h.f32[index * n..(index + 1) * n].to_vec(), inner),
            device,
        )
    }

    pub fn int1(&self, name: &str, device: &Device) -> Tensor<1, Int> {
        let h = self.get(name);
        Tensor::from_data(TensorData::new(h.i64.clone(), h.shape.clone()), device)
    }
}

/// A tensor's values on the host.
pub fn vals<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec_as::<f32>().expect("f32 data")
}

/// Max |got − want|, asserting equal lengths.
pub fn max_abs(what: &str, got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(
        got.len(),
        want.len(),
        "{what}: {} values, expected {}",
        got.len(),
        want.len()
    );
    got.iter()
        .zip(want)
        .map(|(a, b)| {
            assert!(a.is_finite() == b.is_finite(), "{what}: got {a}, want {b}");
            if a == b { 0.0 } else { (a - b).abs() }
        })
        .fold(0.0, f32::max)
}

/// Asserts max |got − want| ≤ atol and returns the maximum.
pub fn assert_close(what: &str, got: &[f32], want: &[f32], atol: f32) -> f32 {
    let m = max_abs(what, got, want);
    let atol = crate::test_device::tol(atol);
    assert!(m <= atol, "{what}: max abs diff {m:e} > {atol:e}");
    eprintln!("{what}: max abs diff {m:e} (tol {atol:e})");
    m
}

/// Asserts |got − want| ≤ rtol·|want| elementwise (and exact zeros stay zero-ish).
pub fn assert_rel(what: &str, got: &[f32], want: &[f32], rtol: f32) -> f32 {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let rtol = crate::test_device::tol(rtol);
    let mut worst = 0.0f32;
    for (i, (a, b)) in got.iter().zip(want).enumerate() {
        let err = (a - b).abs();
        let bound = rtol * b.abs();
        assert!(
            err <= bound || err <= f32::MIN_POSITIVE,
            "{what}[{i}]: got {a:e}, want {b:e} (rel {:e} > {rtol:e})",
            err / b.abs()
        );
        if b.abs() > 0.0 {
            worst = worst.max(err / b.abs());
        }
    }
    eprintln!("{what}: max rel diff {worst:e} (tol {rtol:e})");
    worst
}

/// The test device ([`crate::test_device`]).
pub fn device() -> Device {
    crate::test_device::device()
}

/// A JSON fixture (`meta.json`, `ddim_pairs.json`, …), failing with its path.
pub fn json(sub: &str) -> serde_json::Value {
    let path = fixture_path(sub);
    serde_json::from_slice(
        &std::fs::read(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display())),
    )
    .unwrap_or_else(|e| panic!("parsing {}: {e}", path.display()))
}

/// `diffusion/meta.json` `config` (the `GoalGaussianDiffusion` kwargs the fixture was made with) as our
/// config: `timesteps`, `min_snr_gamma`, `ddim_sampling_eta`; the schedule, objective and loss must be the ones
/// the port implements (cosine, pred_v, l2 with the min-SNR weight). The sampling steps are an argument of
/// each sample.
pub fn diffusion_config() -> avdc_train::diffusion::DiffusionConfig {
    let meta = json("diffusion/meta.json");
    let c = &meta["config"];
    for (key, want) in [
        ("beta_schedule", serde_json::json!("cosine")),
        ("objective", serde_json::json!("pred_v")),
        ("loss_type", serde_json::json!("l2")),
        ("min_snr_loss_weight", serde_json::json!(true)),
        ("auto_normalize", serde_json::json!(true)),
    ] {
        assert_eq!(c[key], want, "diffusion/meta.json config.{key}");
    }
    let timesteps = c["timesteps"]
        .as_u64()
        .expect("diffusion/meta.json config.timesteps") as usize;
    avdc_train::diffusion::DiffusionConfig {
        timesteps,
        ddim_eta: c["ddim_sampling_eta"]
            .as_f64()
            .expect("diffusion/meta.json config.ddim_sampling_eta"),
        min_snr_gamma: c["min_snr_gamma"]
            .as_f64()
            .expect("diffusion/meta.json config.min_snr_gamma"),
        ..Default::default()
    }
}

impl Fixture {
    /// The names of the tensors, sorted.
    pub fn names(&self) -> Vec<&str> {
        let mut v: Vec<&str> = self.tensors.keys().map(String::as_str).collect();
        v.sort();
        v
    }

    /// Every `(middle, name)` with `name = prefix + middle + suffix`, sorted by name: the keys that a
    /// README pattern such as `t<t>_x` or `loop_S<S>_w<w>_init_noise` matches.
    pub fn matching(&self, prefix: &str, suffix: &str) -> Vec<(String, String)> {
        self.names()
            .into_iter()
            .filter_map(|n| {
                n.strip_prefix(prefix)
                    .and_then(|r| r.strip_suffix(suffix))
                    .map(|m| (m.to_string(), n.to_string()))
            })
            .collect()
    }
}
