//! Fixture paths: `AVDC_SHARED_DATA` / `AVDC_GOLDEN_DIR`, defaulting to `../shared/{data,golden}` beside the
//! workspace root. A missing fixture fails the test with its path (never a silent skip).
#![allow(dead_code)]

use std::path::{Path, PathBuf};

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("crate has a parent")
        .to_path_buf()
}

fn dir(var: &str, default: &str) -> PathBuf {
    match std::env::var_os(var) {
        Some(v) => PathBuf::from(v),
        None => workspace_root().join(default),
    }
}

/// `$AVDC_SHARED_DATA/<rel>`, asserted to exist.
pub fn data(rel: &str) -> PathBuf {
    let p = dir("AVDC_SHARED_DATA", "../shared/data").join(rel);
    assert!(
        p.exists(),
        "missing fixture {} (set AVDC_SHARED_DATA)",
        p.display()
    );
    p
}

/// `$AVDC_GOLDEN_DIR/<rel>`, asserted to exist.
pub fn golden(rel: &str) -> PathBuf {
    let p = dir("AVDC_GOLDEN_DIR", "../shared/golden").join(rel);
    assert!(
        p.exists(),
        "missing golden file {} (set AVDC_GOLDEN_DIR)",
        p.display()
    );
    p
}

/// The bridge-sample raw trajectory folder of `task/dated`, trajectory `n`.
pub fn bridge_traj(task: &str, dated: &str, n: u32) -> PathBuf {
    data(&format!(
        "bridge-sample/raw/bridge_data_v1/berkeley/toysink2_bww/{task}/{dated}/raw/traj_group0/traj{n}"
    ))
}

/// The bridge-sample numpy file of `task`, `split` = train | val.
pub fn bridge_npy(task: &str, split: &str) -> PathBuf {
    data(&format!(
        "bridge-sample/numpy/bridge_data_v1/berkeley/toysink2_bww/{task}/{split}/out.npy"
    ))
}

pub const CARROT: &str = "put_carrot_on_plate";
pub const CARROT_DATED: &str = "2021-07-21_16-20-11";
