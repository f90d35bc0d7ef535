//! Fixture paths (`avdc_testdata`: the repository's `testdata/`, or `AVDC_SHARED_DATA` / `AVDC_GOLDEN_DIR`).
//! A missing fixture fails the test with its path (never a silent skip).
#![allow(dead_code)]

use std::path::PathBuf;

pub use avdc_testdata::{data, golden};

/// The bridge-sample raw trajectory folder of `task/dated`, trajectory `n`.
pub fn bridge_traj(task: &str, dated: &str, n: u32) -> PathBuf {
    data(format!(
        "bridge-sample/raw/bridge_data_v1/berkeley/toysink2_bww/{task}/{dated}/raw/traj_group0/traj{n}"
    ))
}

/// The bridge-sample numpy file of `task`, `split` = train | val.
pub fn bridge_npy(task: &str, split: &str) -> PathBuf {
    data(format!(
        "bridge-sample/numpy/bridge_data_v1/berkeley/toysink2_bww/{task}/{split}/out.npy"
    ))
}

pub const CARROT: &str = "put_carrot_on_plate";
pub const CARROT_DATED: &str = "2021-07-21_16-20-11";
