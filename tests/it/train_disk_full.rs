//! A full disk while a checkpoint is written: the trainer fails with an I/O error naming the file, the existing
//! checkpoints and `latest` are untouched and still verify, no partial checkpoint folder is left, and a later
//! `--resume` (with space again) continues from the last good checkpoint.
//!
//! "Full" is a real write failure, not a mock: the child runs under `ulimit -f` (RLIMIT_FSIZE) with SIGXFSZ
//! ignored, so any write that would grow a file past the limit fails with EFBIG, as a full disk fails with ENOSPC.

use crate::train_support;

use std::path::Path;
use std::process::Command;

use avdc_checkpoints::CheckpointStore;
use train_support::*;

fn train_args(run: &Path, steps: u64) -> Vec<String> {
    let mut a = args(&["--config"]);
    a.push(p(&tiny_preset()));
    a.push("--run".into());
    a.push(p(run));
    a.push("--resume".into());
    let mut sets = small_sets();
    sets.push(format!("data.path={}", dataset().display()));
    sets.push(format!("train.steps={steps}"));
    a.extend(set_args(&sets));
    a
}

#[test]
fn a_full_disk_during_a_checkpoint_harms_nothing_already_written() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    expect_code(&run_bin(&train_args(&run, 2), None), 0, "first two steps");
    assert_eq!(latest_step(&run), 2);

    // 64 KiB per file: metrics rows and the lock fit, a checkpoint's weight files (tens of MB) do not.
    let out = run_bin(&train_args(&run, 4), Some(64));
    let t = expect_code(&out, 1, "resume on a full disk");
    assert!(
        t.contains("checkpoint I/O failed") && t.contains("File too large"),
        "the error names the failed write: {t}"
    );
    assert_eq!(
        latest_step(&run),
        2,
        "latest still names the last good checkpoint"
    );
    let store = CheckpointStore::open(&run).unwrap();
    let steps: Vec<u64> = store.list().unwrap().iter().map(|c| c.step).collect();
    assert_eq!(steps, vec![1, 2], "no new checkpoint folder: {steps:?}");
    store
        .verify(&ckpt(&run, 2))
        .expect("checkpoint 2 still verifies");
    let leftovers: Vec<String> = std::fs::read_dir(run.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".tmp-"))
        .collect();
    assert!(
        leftovers.is_empty(),
        "partial folders removed: {leftovers:?}"
    );

    // With space again the run continues from step 2 and finishes.
    expect_code(&run_bin(&train_args(&run, 4), None), 0, "resume with space");
    assert_eq!(latest_step(&run), 4);
    let rows = metrics_det(&run);
    assert_eq!(
        rows.len(),
        4,
        "one metrics row per step, none duplicated: {rows:?}"
    );
}

/// Runs `avdc-train` with `args`, under `ulimit -f KIB` when given.
fn run_bin(a: &[String], limit_kib: Option<u64>) -> std::process::Output {
    match limit_kib {
        None => run("avdc-train", a),
        Some(kib) => {
            let mut c = Command::new("bash");
            c.arg("-c")
                .arg(format!("trap '' XFSZ; ulimit -f {kib}; exec \"$0\" \"$@\""))
                .arg(bin("avdc-train"))
                .args(a)
                .current_dir(root())
                .env_remove("AVDC_FAULT_CHECKPOINT_AFTER_FILES");
            c.output().unwrap()
        }
    }
}
