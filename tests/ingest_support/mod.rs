//! Helpers shared by the end-to-end tests: fixture paths, running the binaries, comparing folders.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// `$AVDC_SHARED_DATA` or `../shared/data` beside the workspace; a missing fixture fails naming the path.
pub fn shared_data(name: &str) -> PathBuf {
    let base = std::env::var_os("AVDC_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    let p = base.join(name);
    assert!(
        p.exists(),
        "fixture missing: {} (set AVDC_SHARED_DATA)",
        p.display()
    );
    p
}

/// Output of one binary run.
pub struct Run {
    pub code: i32,
    pub stdout: String,
    pub stderr: String,
}

pub fn run(bin: &str, args: &[&dyn AsRef<std::ffi::OsStr>], envs: &[(&str, &str)]) -> Run {
    let mut cmd = Command::new(bin);
    for a in args {
        cmd.arg(a.as_ref());
    }
    for k in [
        "SLURM_ARRAY_TASK_ID",
        "SLURM_ARRAY_TASK_COUNT",
        "SLURM_ARRAY_TASK_MIN",
        "JOB_COMPLETION_INDEX",
    ] {
        cmd.env_remove(k);
    }
    for (k, v) in envs {
        cmd.env(k, v);
    }
    let out = cmd.output().expect("binary runs");
    Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

pub const INGEST: &str = env!("CARGO_BIN_EXE_avdc-ingest");
pub const DATA: &str = env!("CARGO_BIN_EXE_avdc-data");

/// Runs `avdc-ingest INPUT --out OUT -q EXTRA...`.
pub fn ingest(input: &Path, out: &Path, extra: &[&str]) -> Run {
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&input, &"--out", &out, &"-q"];
    for e in extra {
        args.push(e);
    }
    run(INGEST, &args, &[])
}

/// `avdc-data list DIR --json` parsed.
pub fn list(dir: &Path) -> Vec<serde_json::Value> {
    let r = run(DATA, &[&"list", &dir, &"--json"], &[]);
    assert_eq!(r.code, 0, "list failed: {}", r.stderr);
    r.stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON line"))
        .collect()
}

/// Every regular file of a folder (name → bytes), without the lock file.
pub fn files(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name() != ".avdc.lock")
        .map(|e| {
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect()
}

/// Copies a folder tree.
pub fn copy_tree(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap().flatten() {
        let to = dst.join(e.file_name());
        if e.path().is_dir() {
            copy_tree(&e.path(), &to);
        } else {
            std::fs::copy(e.path(), &to).unwrap();
        }
    }
}
