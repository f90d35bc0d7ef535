//! Where the tests' fixtures are.
//!
//! The repository carries every fixture its tests read (`testdata/data`: real demonstrations; `testdata/golden`:
//! outputs of the original PyTorch code and of HF transformers), so a fresh clone passes its tests with nothing
//! beside it. `AVDC_SHARED_DATA` and `AVDC_GOLDEN_DIR` point the tests at another folder of the same layout
//! instead, e.g. a larger fixture set made by the same generators.
//!
//! A missing fixture fails the test with its path: a test never skips silently.

use std::path::{Path, PathBuf};

/// The workspace root (the folder holding `testdata/`).
///
/// Found at run time from `CARGO_MANIFEST_DIR`, which cargo sets for the test or binary it runs (a crate of
/// this workspace), rather than from the path this crate was compiled at: cargo reuses a path dependency's
/// build across checkouts that share a target folder (CI's clone, a second worktree), so the compiled-in
/// path can name another checkout. The compiled-in path is the fallback outside cargo.
pub fn repo_root() -> PathBuf {
    if let Some(d) = std::env::var_os("CARGO_MANIFEST_DIR")
        && let Some(root) = Path::new(&d)
            .ancestors()
            .find(|a| a.join("testdata").join("README.md").is_file())
    {
        return root.to_path_buf();
    }
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("testdata/ has a parent")
        .to_path_buf()
}

fn dir(var: &str, default: &str) -> PathBuf {
    match std::env::var_os(var) {
        Some(v) if !v.is_empty() => PathBuf::from(v),
        _ => repo_root().join("testdata").join(default),
    }
}

/// The demonstrations folder: `$AVDC_SHARED_DATA`, else `testdata/data`.
pub fn data_dir() -> PathBuf {
    dir("AVDC_SHARED_DATA", "data")
}

/// The golden-outputs folder: `$AVDC_GOLDEN_DIR`, else `testdata/golden`.
pub fn golden_dir() -> PathBuf {
    dir("AVDC_GOLDEN_DIR", "golden")
}

/// `data_dir()/rel`, asserted to exist.
pub fn data(rel: impl AsRef<Path>) -> PathBuf {
    existing(data_dir().join(rel), "AVDC_SHARED_DATA")
}

/// `golden_dir()/rel`, asserted to exist.
pub fn golden(rel: impl AsRef<Path>) -> PathBuf {
    existing(golden_dir().join(rel), "AVDC_GOLDEN_DIR")
}

fn existing(p: PathBuf, var: &str) -> PathBuf {
    assert!(
        p.exists(),
        "fixture missing: {} (the repository's copies are under testdata/; {var} points elsewhere)",
        p.display()
    );
    p
}

/// The device the device-aware tests run on, as `--device` names it: `$AVDC_TEST_DEVICE` lower-cased, `cpu`
/// when unset or empty (CI's software-Vulkan stage sets `vulkan`).
pub fn test_device() -> String {
    std::env::var("AVDC_TEST_DEVICE")
        .ok()
        .map(|s| s.trim().to_ascii_lowercase())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "cpu".into())
}

/// Whether [`test_device`] is a GPU (anything but the CPU backend).
pub fn test_device_is_gpu() -> bool {
    !matches!(test_device().as_str(), "cpu" | "flex")
}
