//! Helpers shared by the end-to-end tests: fixture paths, running the binaries, comparing folders.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// A demonstrations fixture (`testdata/data/<name>` unless `AVDC_SHARED_DATA` is set); a missing one fails
/// naming the path.
pub use avdc_testdata::data as shared_data;

/// The rows of a fixture's `episodes.csv` (header names -> values; the fixtures' CSVs quote nothing).
pub fn csv_rows(path: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<String> = lines
        .next()
        .unwrap_or_else(|| panic!("{}: empty", path.display()))
        .split(',')
        .map(str::to_owned)
        .collect();
    lines
        .map(|l| {
            header
                .iter()
                .cloned()
                .zip(l.split(',').map(str::to_owned))
                .collect()
        })
        .collect()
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

/// A damaged copy of a fixture, so that a new bad-input case is one line:
/// `Corpus::of("bridge-sample", "raw", tmp).truncate("…/images0/im_3.jpg", 0.5)`. Paths are relative to the
/// copy's root ([`Corpus::root`], what the test ingests); each edit panics naming the file when it cannot be made.
pub struct Corpus {
    pub root: PathBuf,
}

impl Corpus {
    /// Copies `sub` of fixture `fixture` (`""` for all of it) to `<tmp>/in`.
    pub fn of(fixture: &str, sub: &str, tmp: &Path) -> Corpus {
        let src = shared_data(fixture);
        let src = if sub.is_empty() { src } else { src.join(sub) };
        let root = tmp.join("in");
        copy_tree(&src, &root);
        Corpus { root }
    }

    /// An existing folder as the corpus (for trees the test builds itself).
    pub fn at(root: &Path) -> Corpus {
        Corpus {
            root: root.to_path_buf(),
        }
    }

    /// The path of `rel` in the copy.
    pub fn path(&self, rel: &str) -> PathBuf {
        self.root.join(rel)
    }

    fn bytes(&self, rel: &str) -> Vec<u8> {
        std::fs::read(self.path(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
    }

    fn put(&self, rel: &str, bytes: &[u8]) {
        std::fs::write(self.path(rel), bytes).unwrap_or_else(|e| panic!("{rel}: {e}"));
    }

    /// Cuts `rel` to `fraction` of its length (0.0: an empty file).
    pub fn truncate(self, rel: &str, fraction: f64) -> Corpus {
        let b = self.bytes(rel);
        let keep = (b.len() as f64 * fraction) as usize;
        self.put(rel, &b[..keep]);
        self
    }

    /// Flips (XOR 0xFF) `n` bytes of `rel` starting at `fraction` of its length.
    pub fn flip(self, rel: &str, fraction: f64, n: usize) -> Corpus {
        let mut b = self.bytes(rel);
        let at = (b.len() as f64 * fraction) as usize;
        let end = (at + n).min(b.len());
        b[at..end].iter_mut().for_each(|x| *x ^= 0xFF);
        self.put(rel, &b);
        self
    }

    /// Overwrites `rel` with `bytes`, creating its folder.
    pub fn write(self, rel: &str, bytes: &[u8]) -> Corpus {
        if let Some(dir) = self.path(rel).parent() {
            std::fs::create_dir_all(dir).unwrap();
        }
        self.put(rel, bytes);
        self
    }

    /// Deletes the file or folder `rel`.
    pub fn delete(self, rel: &str) -> Corpus {
        let p = self.path(rel);
        let r = if p.is_dir() {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        r.unwrap_or_else(|e| panic!("{rel}: {e}"));
        self
    }

    /// Copies the file or folder `from` to `to` (both in the copy).
    pub fn duplicate(self, from: &str, to: &str) -> Corpus {
        let (f, t) = (self.path(from), self.path(to));
        if f.is_dir() {
            copy_tree(&f, &t);
        } else {
            std::fs::copy(&f, &t).unwrap_or_else(|e| panic!("{from}: {e}"));
        }
        self
    }

    fn remove_if_there(&self, rel: &str) {
        let p = self.path(rel);
        if p.is_dir() && !p.is_symlink() {
            std::fs::remove_dir_all(&p).unwrap();
        } else if std::fs::symlink_metadata(&p).is_ok() {
            std::fs::remove_file(&p).unwrap();
        }
    }

    /// Replaces `rel` with a symbolic link to `target` (absolute, or relative to the link's folder).
    pub fn symlink(self, rel: &str, target: impl AsRef<Path>) -> Corpus {
        self.remove_if_there(rel);
        std::os::unix::fs::symlink(target.as_ref(), self.path(rel))
            .unwrap_or_else(|e| panic!("{rel}: {e}"));
        self
    }

    /// Replaces `rel` with a FIFO (`mkfifo`): a reader that opens it for reading without care blocks forever.
    pub fn fifo(self, rel: &str) -> Corpus {
        self.remove_if_there(rel);
        let st = Command::new("mkfifo")
            .arg(self.path(rel))
            .status()
            .expect("mkfifo runs");
        assert!(st.success(), "mkfifo {rel}");
        self
    }
}

/// The names in `dir` ending in `.tmp` (a failed run must leave none), and whether it holds a manifest.
pub fn leftovers(dir: &Path) -> (Vec<String>, bool) {
    let tmps = std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".tmp"))
                .collect()
        })
        .unwrap_or_default();
    (tmps, dir.join("manifest.json").exists())
}
