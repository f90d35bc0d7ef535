//! Shared helpers of the golden tests: where fixtures live, and reading them with a failure that names the file.
#![allow(dead_code)]

use std::path::PathBuf;

use safetensors::{Dtype, SafeTensors};

pub use avdc_testdata::golden_dir;

/// A fixture file; panics with the path when it is missing (tests never skip silently).
pub fn fixture(rel: &str) -> PathBuf {
    let p = golden_dir().join(rel);
    assert!(
        p.is_file(),
        "golden fixture missing: {} (set AVDC_GOLDEN_DIR)",
        p.display()
    );
    p
}

pub fn read_bytes(rel: &str) -> Vec<u8> {
    let p = fixture(rel);
    std::fs::read(&p).unwrap_or_else(|e| panic!("read {}: {e}", p.display()))
}

pub fn read_json(rel: &str) -> serde_json::Value {
    let bytes = read_bytes(rel);
    serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("parse {rel}: {e}"))
}

/// A tensor of a safetensors fixture: `(shape, values as f64)`.
pub struct Loaded {
    pub shape: Vec<usize>,
    pub f32: Vec<f32>,
    pub i64: Vec<i64>,
}

pub fn tensor(bytes: &[u8], file: &str, name: &str) -> Loaded {
    let st = SafeTensors::deserialize(bytes).unwrap_or_else(|e| panic!("{file}: {e}"));
    let v = st
        .tensor(name)
        .unwrap_or_else(|_| panic!("{file}: tensor {name} missing"));
    let shape = v.shape().to_vec();
    let data = v.data();
    match v.dtype() {
        Dtype::F32 => Loaded {
            shape,
            f32: data
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                .collect(),
            i64: vec![],
        },
        Dtype::I64 => Loaded {
            shape,
            f32: vec![],
            i64: data
                .chunks_exact(8)
                .map(|b| i64::from_le_bytes(b.try_into().unwrap()))
                .collect(),
        },
        other => panic!("{file}: tensor {name} has dtype {other:?}"),
    }
}

/// `[B, L]` int64 tensor as rows of u32.
pub fn rows_u32(t: &Loaded) -> Vec<Vec<u32>> {
    assert_eq!(t.shape.len(), 2);
    t.i64
        .chunks(t.shape[1])
        .map(|r| r.iter().map(|&x| x as u32).collect())
        .collect()
}

/// JSON array of arrays of ints as rows of u32.
pub fn json_rows(v: &serde_json::Value) -> Vec<Vec<u32>> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|r| {
            r.as_array()
                .expect("row")
                .iter()
                .map(|x| x.as_u64().expect("int") as u32)
                .collect()
        })
        .collect()
}

/// Largest absolute difference; panics on a length mismatch.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

pub fn to_vec<const D: usize>(t: burn::tensor::Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec_as::<f32>().expect("f32 data")
}

pub fn dims<const D: usize>(t: &burn::tensor::Tensor<D>) -> Vec<usize> {
    t.dims().to_vec()
}

/// Every tensor of a safetensors fixture as `(name, shape)`, sorted by name: what the file holds, for tests that
/// enumerate instead of assuming the shipped set.
pub fn listing(rel: &str) -> Vec<(String, Vec<usize>)> {
    let bytes = read_bytes(rel);
    let st = SafeTensors::deserialize(&bytes).unwrap_or_else(|e| panic!("{rel}: {e}"));
    let mut v: Vec<(String, Vec<usize>)> = st
        .iter()
        .map(|(n, t)| (n.to_string(), t.shape().to_vec()))
        .collect();
    v.sort();
    v
}

/// The shape of one tensor of a safetensors fixture.
pub fn shape_of(rel: &str, name: &str) -> Vec<usize> {
    listing(rel)
        .into_iter()
        .find(|(n, _)| n == name)
        .unwrap_or_else(|| panic!("{rel}: tensor {name} missing"))
        .1
}

/// A non-negative JSON integer, panicking with `what` when it is not one.
pub fn json_usize(v: &serde_json::Value, what: &str) -> usize {
    v.as_u64()
        .unwrap_or_else(|| panic!("{what}: expected an integer, found {v}")) as usize
}
