//! Shared helpers of the Bridge raw/numpy reader tests: the fixture path (`avdc_testdata`), `episodes.csv` rows,
//! and copying a trajectory into a temp tree.
//! `copy_tree` (editable copies of read-only fixtures) serves the other pipeline tests too.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use avdc_ingest::source::{Loaded, SourceReader, Unit};

/// The `bridge-sample` fixture folder, asserted to exist.
pub fn sample() -> PathBuf {
    let p = avdc_testdata::data("bridge-sample");
    assert!(
        p.join("episodes.csv").is_file(),
        "fixture incomplete: {} has no episodes.csv",
        p.display()
    );
    p
}

/// One row of `bridge-sample/episodes.csv`.
#[derive(Debug, Clone)]
pub struct Row {
    pub instruction: String,
    /// Relative to the sample root.
    pub raw_traj: String,
    pub dated_folder: String,
    pub latency_shift: bool,
    pub n_frames: usize,
    pub n_views: usize,
    pub n_actions: usize,
    /// Relative to the sample root.
    pub numpy_file: String,
    pub numpy_index: usize,
    pub numpy_transitions: usize,
}

pub fn rows() -> Vec<Row> {
    let path = sample().join("episodes.csv");
    let csv = std::fs::read_to_string(&path).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| {
        header
            .iter()
            .position(|h| *h == n)
            .unwrap_or_else(|| panic!("{}: no column {n}", path.display()))
    };
    lines
        .filter(|l| !l.is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Row {
                instruction: f[col("instruction")].to_string(),
                raw_traj: f[col("raw_traj")].to_string(),
                dated_folder: f[col("dated_folder")].to_string(),
                latency_shift: f[col("latency_shift")] == "True",
                n_frames: f[col("n_frames")].parse().unwrap(),
                n_views: f[col("n_views")].parse().unwrap(),
                n_actions: f[col("n_actions")].parse().unwrap(),
                numpy_file: f[col("numpy_file")].to_string(),
                numpy_index: f[col("numpy_index")].parse().unwrap(),
                numpy_transitions: f[col("numpy_transitions")].parse().unwrap(),
            }
        })
        .collect()
}

/// Discovers and loads everything under `root`.
pub fn load_all(reader: &dyn SourceReader, root: &Path) -> (Vec<Unit>, Vec<Loaded>) {
    let (units, rejects) = reader.discover(root);
    assert!(rejects.is_empty(), "{rejects:?}");
    let loaded = units.iter().map(|u| reader.load(u)).collect();
    (units, loaded)
}

/// Copies the files of `src` (recursively) to `dst`.
pub fn copy_tree(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        let to = dst.join(e.file_name());
        if e.path().is_dir() {
            copy_tree(&e.path(), &to);
        } else {
            std::fs::copy(e.path(), &to).unwrap();
            // Fixture files are read-only; copies must be editable.
            let mut perm = std::fs::metadata(&to).unwrap().permissions();
            #[allow(clippy::permissions_set_readonly_false)]
            perm.set_readonly(false);
            std::fs::set_permissions(&to, perm).unwrap();
        }
    }
}

/// Copies the raw trajectory of `row` into `<tmp>/<task>/<dated>/raw/traj_group0/traj0` and returns that folder.
pub fn copy_traj(row: &Row, tmp: &Path) -> PathBuf {
    let src = sample().join(&row.raw_traj);
    let dated = src.parent().unwrap().parent().unwrap().parent().unwrap();
    let task = dated.parent().unwrap();
    let dst = tmp
        .join(task.file_name().unwrap())
        .join(dated.file_name().unwrap())
        .join("raw/traj_group0/traj0");
    copy_tree(&src, &dst);
    dst
}

/// The rows of a 2-D numpy array (any numeric dtype) as f32 vectors.
pub fn f32_rows(v: &avdc_pickle::Value) -> Vec<Vec<f32>> {
    let a = v.as_ndarray().unwrap();
    let flat = a.to_f64_vec().unwrap();
    flat.chunks(a.shape[1])
        .map(|r| r.iter().map(|&x| x as f32).collect())
        .collect()
}
