//! Shared helpers of the end-to-end tests of the training-side binaries (`avdc-train`, `avdc-finetune`,
//! `avdc-eval`, `avdc-sample`, `avdc-ablate`, `avdc-demo`): a dataset ingested once per test binary from the
//! bundled Meta-World videos with the real `avdc-ingest`, a tiny `--set` configuration small enough for a
//! loaded 2-core CI machine, and process helpers.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The workspace root (the root package's manifest folder).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A golden fixture (`testdata/golden/<rel>` unless `AVDC_GOLDEN_DIR` is set); panics naming the path if it is
/// missing (never skips).
pub use avdc_testdata::golden;

/// The tiny-cpu preset.
pub fn tiny_preset() -> PathBuf {
    let p = root().join("configs/tiny-cpu.toml");
    assert!(p.is_file(), "preset missing: {}", p.display());
    p
}

/// `--set` overrides that make tiny-cpu fast: 16×16 frames, T = 4, batch 2, 2-step DDIM milestones of 1 clip,
/// and an EMA that starts averaging after step 2 at every step (so a few steps exercise the real EMA path).
pub fn small_sets() -> Vec<String> {
    [
        "model.image_size=[16,16]",
        "model.sample_per_seq=4",
        "train.batch_size=2",
        "train.save_every=1",
        "train.sample_every=0",
        "train.ema.update_every=1",
        "train.ema.update_after_step=2",
        "sample.steps=2",
        "sample.clips=1",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// `["--set", s]` for every override.
pub fn set_args(sets: &[String]) -> Vec<String> {
    sets.iter()
        .flat_map(|s| ["--set".to_string(), s.clone()])
        .collect()
}

static DATASET: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();

/// The bundled Meta-World demo videos ingested by the real `avdc-ingest` (once per test binary).
pub fn dataset() -> PathBuf {
    DATASET.get_or_init(|| ingest_bundled(&[])).1.clone()
}

/// The bundled Meta-World demo videos ingested by the real `avdc-ingest` with `extra` flags, into a temporary
/// folder that lives as long as the returned guard.
fn ingest_bundled(extra: &[&str]) -> (tempfile::TempDir, PathBuf) {
    let src = avdc_testdata::data("metaworld-avdc-dense");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let o = Command::new(env!("CARGO_BIN_EXE_avdc-ingest"))
        .arg(&src)
        .arg("--out")
        .arg(&out)
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "avdc-ingest failed: {}", text(&o));
    (dir, out)
}

/// A binary's path by name.
pub fn bin(name: &str) -> &'static str {
    match name {
        "avdc-train" => env!("CARGO_BIN_EXE_avdc-train"),
        "avdc-finetune" => env!("CARGO_BIN_EXE_avdc-finetune"),
        "avdc-eval" => env!("CARGO_BIN_EXE_avdc-eval"),
        "avdc-sample" => env!("CARGO_BIN_EXE_avdc-sample"),
        "avdc-ablate" => env!("CARGO_BIN_EXE_avdc-ablate"),
        "avdc-demo" => env!("CARGO_BIN_EXE_avdc-demo"),
        "avdc-data" => env!("CARGO_BIN_EXE_avdc-data"),
        "avdc-ingest" => env!("CARGO_BIN_EXE_avdc-ingest"),
        other => panic!("unknown binary {other}"),
    }
}

/// A command for binary `name`, run in the workspace root, with the fault hook cleared.
pub fn cmd(name: &str, args: &[String]) -> Command {
    let mut c = Command::new(bin(name));
    c.args(args)
        .current_dir(root())
        .env_remove("AVDC_FAULT_CHECKPOINT_AFTER_FILES")
        .env_remove("SLURM_ARRAY_TASK_ID");
    c
}

/// Runs binary `name` to completion.
pub fn run(name: &str, args: &[String]) -> Output {
    cmd(name, args).output().unwrap()
}

/// stdout + stderr of a finished process, for messages.
pub fn text(o: &Output) -> String {
    format!(
        "status {:?}\n--- stdout\n{}\n--- stderr\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Asserts exit code `code`, returning stdout + stderr.
pub fn expect_code(o: &Output, code: i32, what: &str) -> String {
    let t = text(o);
    assert_eq!(o.status.code(), Some(code), "{what}: {t}");
    t
}

/// Converts `&str`s to owned args.
pub fn args(a: &[&str]) -> Vec<String> {
    a.iter().map(|s| s.to_string()).collect()
}

/// Path as an arg.
pub fn p(path: &Path) -> String {
    path.display().to_string()
}

/// `avdc-eval --json` of run `run` on [`dataset`]: 2 samples, 2 DDIM steps, plus `extra`; the parsed report
/// (`what` names the call in a failure).
pub fn eval_json(run_dir: &Path, extra: &[&str], what: &str) -> serde_json::Value {
    let mut a = args(&["--run"]);
    a.extend([p(run_dir), "--data".into(), p(&dataset())]);
    a.extend(args(&["--samples", "2", "--steps", "2", "--json"]));
    a.extend(args(extra));
    let o = run("avdc-eval", &a);
    let t = expect_code(&o, 0, what);
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{what}: {e}: {t}"))
}

/// The step of a run's `latest` checkpoint pointer.
pub fn latest_step(run: &Path) -> u64 {
    let l = std::fs::read_to_string(run.join("checkpoints/latest")).unwrap();
    l.trim().trim_start_matches('0').parse().unwrap_or(0)
}

/// The checkpoint folder of `step`.
pub fn ckpt(run: &Path, step: u64) -> PathBuf {
    run.join("checkpoints").join(format!("{step:010}"))
}

/// The deterministic columns (step, loss, grad_norm, lr) of `metrics.csv`; timings differ between runs.
pub fn metrics_det(run: &Path) -> Vec<String> {
    let t = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let mut lines = t.lines();
    let header = lines.next().unwrap();
    assert!(
        header.starts_with("step,loss,grad_norm,lr,"),
        "metrics.csv header: {header}"
    );
    lines
        .map(|l| l.split(',').take(4).collect::<Vec<_>>().join(","))
        .collect()
}

/// Asserts the model, EMA and optimizer files of two checkpoint folders are byte-identical.
pub fn assert_same_weights(a: &Path, b: &Path, what: &str) {
    for f in [
        "model.safetensors",
        "ema.safetensors",
        "optimizer.safetensors",
    ] {
        let x = std::fs::read(a.join(f)).unwrap_or_else(|e| panic!("{}: {e}", a.join(f).display()));
        let y = std::fs::read(b.join(f)).unwrap_or_else(|e| panic!("{}: {e}", b.join(f).display()));
        assert!(
            x == y,
            "{what}: {f} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
}

static SHARDED: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();

/// The bundled Meta-World videos ingested by the real `avdc-ingest` into several small shards
/// (`--shard-size 3M`), once per test binary: a dataset where one damaged shard sits among good ones.
pub fn sharded_dataset() -> PathBuf {
    SHARDED
        .get_or_init(|| {
            let (dir, out) = ingest_bundled(&["--shard-size", "3M", "-q"]);
            let m = manifest(&out);
            let n = m["shards"].as_array().map_or(0, Vec::len);
            assert!(n >= 4, "expected at least 4 shards, got {n}");
            (dir, out)
        })
        .1
        .clone()
}

/// A dataset's `manifest.json`, parsed.
pub fn manifest(ds: &Path) -> serde_json::Value {
    let path = ds.join("manifest.json");
    serde_json::from_slice(&std::fs::read(&path).unwrap())
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The file name of shard `i` of a dataset, from its manifest.
pub fn shard_name(ds: &Path, i: usize) -> String {
    manifest(ds)["shards"][i]["file"]
        .as_str()
        .unwrap_or_else(|| panic!("{}: no shard {i}", ds.display()))
        .to_string()
}

/// Copies a dataset folder (its files; a dataset folder is flat) to `dst`.
pub fn copy_dataset(src: &Path, dst: &Path) -> PathBuf {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap().flatten() {
        if e.path().is_file() {
            std::fs::copy(e.path(), dst.join(e.file_name())).unwrap();
        }
    }
    dst.to_path_buf()
}

/// What happens to a shard file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Damage {
    /// Cut to half its length.
    Truncate,
    /// Removed.
    Delete,
    /// Its Arrow footer (the flatbuffer before the trailing length and magic) overwritten.
    FooterCorrupt,
    /// One byte in the middle flipped (same size; the sha256 no longer matches).
    FlipByte,
}

/// Damages shard `i` of the dataset at `ds` in place; returns the shard's file name.
pub fn damage(ds: &Path, i: usize, how: Damage) -> String {
    let name = shard_name(ds, i);
    let path = ds.join(&name);
    match how {
        Damage::Delete => std::fs::remove_file(&path).unwrap(),
        Damage::Truncate => {
            let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
            let len = f.metadata().unwrap().len();
            f.set_len(len / 2).unwrap();
        }
        Damage::FooterCorrupt => {
            let mut b = std::fs::read(&path).unwrap();
            let len = b.len();
            let footer = u32::from_le_bytes(b[len - 10..len - 6].try_into().unwrap()) as usize;
            b[len - 10 - footer..len - 10].fill(0xAB);
            std::fs::write(&path, b).unwrap();
        }
        Damage::FlipByte => {
            let mut b = std::fs::read(&path).unwrap();
            let mid = b.len() / 2;
            b[mid] ^= 0xFF;
            std::fs::write(&path, b).unwrap();
        }
    }
    name
}

/// Every path under `dir` (relative, sorted), for "nothing was left behind" checks.
pub fn tree(dir: &Path) -> Vec<String> {
    fn walk(base: &Path, dir: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let p = e.path();
            out.push(p.strip_prefix(base).unwrap().display().to_string());
            if p.is_dir() {
                walk(base, &p, out);
            }
        }
    }
    let mut out = Vec::new();
    if dir.exists() {
        walk(dir, dir, &mut out);
    }
    out.sort();
    out
}

/// `--set` values that give a preset the UNet of a golden fixture's config `c` (its `UNetModel` arguments:
/// image_size, model_channels, num_res_blocks, attention_resolutions, channel_mult, num_head_channels) and a
/// random text encoder as wide as its task tokens (`task_token_channels`). `what` names the file in a failure.
pub fn golden_unet_model_sets(c: &serde_json::Value, what: &str) -> Vec<String> {
    let mut sets = Vec::new();
    for key in [
        "image_size",
        "model_channels",
        "channel_mult",
        "num_res_blocks",
        "attention_resolutions",
        "num_head_channels",
    ] {
        assert!(!c[key].is_null(), "{what}: {key}");
        sets.push(format!("model.{key}={}", c[key]));
    }
    let width = c["task_token_channels"]
        .as_u64()
        .unwrap_or_else(|| panic!("{what}: task_token_channels"));
    sets.push(format!("text.width={width}"));
    sets
}
