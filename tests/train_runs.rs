//! End-to-end tests of `avdc-train` / `avdc-finetune` as processes, on the bundled Meta-World videos ingested by
//! the real `avdc-ingest` and a tiny `--set` variant of `configs/tiny-cpu.toml` (16×16, T = 4, batch 2).
//!
//! What is proved (issue 7): exact resume (bit-identical model / EMA / Adam files and deterministic metrics
//! columns), crash safety (an abort in the middle of a checkpoint write, a `kill -9` loop), the run lock
//! (exit 3 naming the holder's pid), SIGTERM checkpointing at a step boundary, `--resume` semantics
//! (start-if-missing, refusing a changed shape key, finished runs, `--time-budget`), NaN stops, fine-tuning
//! provenance, and the `describe` parameter counts of the paper presets.

mod ingest_support;
mod train_support;

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use sha2::{Digest, Sha256};
use train_support::*;

/// `avdc-train --config tiny --run RUN <small sets> --set data.path=DS train.steps=6 <extra>`.
fn train_args(run: &Path, extra: &[&str]) -> Vec<String> {
    let mut a = args(&["--config"]);
    a.push(p(&tiny_preset()));
    a.push("--run".into());
    a.push(p(run));
    let mut sets = small_sets();
    sets.push(format!("data.path={}", dataset().display()));
    sets.push("train.steps=6".into());
    a.extend(set_args(&sets));
    a.extend(args(extra));
    a
}

fn resume_args(run: &Path, extra: &[&str]) -> Vec<String> {
    let mut a = args(&["--resume", "--run"]);
    a.push(p(run));
    a.extend(args(extra));
    a
}

fn sigterm(pid: u32) {
    let s = std::process::Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status()
        .unwrap();
    assert!(s.success(), "kill -TERM {pid}");
}

fn wait_for_metrics_rows(run: &Path, rows: usize, timeout: Duration) {
    let t0 = Instant::now();
    loop {
        let n = std::fs::read_to_string(run.join("metrics.csv"))
            .map(|t| t.lines().count().saturating_sub(1))
            .unwrap_or(0);
        if n >= rows {
            return;
        }
        assert!(
            t0.elapsed() < timeout,
            "{}: no training progress",
            run.display()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// 6 uninterrupted steps are the reference; every interrupted variant must end byte-identical to it.
#[test]
fn resume_is_exact_after_stop_abort_kill_and_sigterm() {
    let tmp = tempfile::tempdir().unwrap();
    let reference = tmp.path().join("reference");
    expect_code(
        &run("avdc-train", &train_args(&reference, &[])),
        0,
        "reference run",
    );
    assert_eq!(latest_step(&reference), 6);
    let ref_ck = ckpt(&reference, 6);
    let ref_metrics = metrics_det(&reference);
    assert_eq!(ref_metrics.len(), 6, "{ref_metrics:?}");
    // The EMA really averaged (update_after_step=2): it is not a copy of the online weights.
    assert_ne!(
        std::fs::read(ref_ck.join("ema.safetensors")).unwrap(),
        std::fs::read(ref_ck.join("model.safetensors")).unwrap(),
        "EMA equals the online weights: the test would not exercise the EMA state"
    );

    // 1. Exact resume: 3 steps (--max-steps), then resume to the end.
    let a = tmp.path().join("stop-resume");
    let o = run("avdc-train", &train_args(&a, &["--max-steps", "3"]));
    let t = expect_code(&o, 0, "first half");
    assert!(t.contains("stopped at --max-steps"), "{t}");
    assert_eq!(latest_step(&a), 3);
    expect_code(&run("avdc-train", &resume_args(&a, &[])), 0, "second half");
    assert_same_weights(&ref_ck, &ckpt(&a, 6), "3 + resume 3 vs 6");
    assert_eq!(metrics_det(&a), ref_metrics, "metrics after resume");

    // 2. Abort in the middle of writing checkpoint 3 (after its first file), then resume from checkpoint 2.
    let b = tmp.path().join("abort");
    expect_code(
        &run("avdc-train", &train_args(&b, &["--max-steps", "2"])),
        0,
        "to step 2",
    );
    let o = cmd("avdc-train", &resume_args(&b, &[]))
        .env("AVDC_FAULT_CHECKPOINT_AFTER_FILES", "1")
        .output()
        .unwrap();
    assert!(
        !o.status.success(),
        "the fault hook did not abort: {}",
        text(&o)
    );
    assert_eq!(
        latest_step(&b),
        2,
        "latest moved past the interrupted checkpoint"
    );
    assert!(
        !ckpt(&b, 3).join("state.json").exists(),
        "half-written checkpoint 3 under its final name"
    );
    expect_code(
        &run("avdc-train", &resume_args(&b, &[])),
        0,
        "resume after abort",
    );
    assert_same_weights(&ref_ck, &ckpt(&b, 6), "abort + resume vs 6");
    assert_eq!(metrics_det(&b), ref_metrics, "metrics after abort + resume");

    // 3. kill -9 loop at different times, resuming each time.
    let c = tmp.path().join("kill9");
    let mut first = true;
    for (i, delay_ms) in [3500u64, 5000, 4200, 6000, 60_000].iter().enumerate() {
        let a = if first {
            train_args(&c, &[])
        } else {
            resume_args(&c, &[])
        };
        first = false;
        let mut child = cmd("avdc-train", &a)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        let mut exited = None;
        while t0.elapsed() < Duration::from_millis(*delay_ms) {
            if let Some(s) = child.try_wait().unwrap() {
                exited = Some(s);
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        match exited {
            Some(s) => {
                assert!(s.success(), "kill loop round {i}: exit {s:?}");
                break;
            }
            None => {
                child.kill().unwrap(); // SIGKILL
                child.wait().unwrap();
            }
        }
    }
    let o = run("avdc-train", &resume_args(&c, &[]));
    let t = expect_code(&o, 0, "after the kill loop");
    assert!(
        t.contains("already finished") || t.contains("finished"),
        "{t}"
    );
    assert_same_weights(&ref_ck, &ckpt(&c, 6), "kill -9 loop vs 6");
    assert_eq!(metrics_det(&c), ref_metrics, "metrics after the kill loop");

    // 4. Lock: a second process on the same run exits 3 at once naming the holder; SIGTERM checkpoints at
    //    the next step boundary and exits 0; resume then completes it exactly.
    let d = tmp.path().join("lock-sigterm");
    let child = cmd("avdc-train", &train_args(&d, &[]))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    wait_for_metrics_rows(&d, 1, Duration::from_secs(60));
    let t0 = Instant::now();
    let o = run("avdc-train", &resume_args(&d, &[]));
    let t = expect_code(&o, 3, "second concurrent process");
    assert!(
        t0.elapsed() < Duration::from_secs(15),
        "exit 3 was not immediate"
    );
    assert!(
        t.contains(&format!("pid {pid}")),
        "holder pid {pid} not named: {t}"
    );
    sigterm(pid);
    let o = child.wait_with_output().unwrap();
    let t = expect_code(&o, 0, "SIGTERM");
    assert!(t.contains("stopped by a signal"), "{t}");
    let k = latest_step(&d);
    assert!((1..6).contains(&k), "SIGTERM checkpoint at step {k}");
    assert!(ckpt(&d, k).join("state.json").is_file());
    expect_code(
        &run("avdc-train", &resume_args(&d, &[])),
        0,
        "resume after SIGTERM",
    );
    assert_same_weights(&ref_ck, &ckpt(&d, 6), "SIGTERM + resume vs 6");
    assert_eq!(
        metrics_det(&d),
        ref_metrics,
        "metrics after SIGTERM + resume"
    );
}

/// `--resume` semantics, NaN stops and fine-tuning.
#[test]
fn resume_rules_nan_and_finetune() {
    let tmp = tempfile::tempdir().unwrap();
    let e = tmp.path().join("cron");
    // --resume on a folder that does not exist yet starts it (one cron line from the first hour on).
    let a = train_args(
        &e,
        &["--resume", "--max-steps", "1", "--set", "train.steps=2"],
    );
    let t = expect_code(&run("avdc-train", &a), 0, "--resume on a new run");
    assert!(t.contains("started run"), "{t}");
    assert_eq!(latest_step(&e), 1);

    // A shape-defining change on resume is refused, naming the key; nothing is trained.
    let o = run(
        "avdc-train",
        &resume_args(&e, &["--set", "model.model_channels=64"]),
    );
    assert!(
        !o.status.success() && o.status.code() != Some(3),
        "{}",
        text(&o)
    );
    assert!(
        text(&o).contains("model.model_channels"),
        "key not named: {}",
        text(&o)
    );
    assert_eq!(latest_step(&e), 1);

    // Finish, then a finished run exits 0 saying so.
    let t = expect_code(&run("avdc-train", &resume_args(&e, &[])), 0, "finish");
    assert!(t.contains("(finished)"), "{t}");
    assert_eq!(latest_step(&e), 2);
    let t = expect_code(
        &run("avdc-train", &resume_args(&e, &[])),
        0,
        "already finished",
    );
    assert!(t.contains("already finished"), "{t}");

    // --time-budget stops with exit 0 and a checkpoint, before the (raised) target.
    let t0 = Instant::now();
    let o = run(
        "avdc-train",
        &resume_args(&e, &["--set", "train.steps=1000", "--time-budget", "6s"]),
    );
    let t = expect_code(&o, 0, "time budget");
    assert!(t.contains("time budget"), "{t}");
    assert!(
        t0.elapsed() < Duration::from_secs(60),
        "budget not respected"
    );
    let k = latest_step(&e);
    assert!(k > 2 && k < 1000, "time-budget checkpoint at {k}");
    assert!(ckpt(&e, k).join("state.json").is_file());

    // A NaN loss (lr 1e30 blows the weights up after step 1) stops with a clear error, keeping checkpoint 1.
    let n = tmp.path().join("nan");
    let o = run("avdc-train", &train_args(&n, &["--set", "train.lr=1e30"]));
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let t = text(&o);
    assert!(t.contains("NaN") || t.contains("inf"), "{t}");
    assert!(t.contains("last good checkpoint"), "{t}");
    let good = latest_step(&n);
    assert!(good >= 1, "no good checkpoint kept");
    assert!(t.contains(&p(&ckpt(&n, good))), "checkpoint not named: {t}");
    assert!(ckpt(&n, good).join("state.json").is_file());

    // Fine-tuning from the run's own checkpoint: provenance recorded, fresh optimizer.
    let f = tmp.path().join("ft");
    let mut fa = args(&["--from"]);
    fa.extend([p(&e), "--data".into(), p(&dataset()), "--run".into(), p(&f)]);
    fa.extend(args(&["--steps", "1"]));
    let t = expect_code(&run("avdc-finetune", &fa), 0, "finetune");
    assert!(t.contains(&p(&f)), "{t}");
    let cfg: toml::Table = std::fs::read_to_string(f.join("config.toml"))
        .unwrap()
        .parse()
        .unwrap();
    let prov = cfg["provenance"].as_table().expect("provenance table");
    let src = ckpt(&e, k);
    assert_eq!(prov["source"].as_str(), Some(p(&src).as_str()));
    assert_eq!(prov["step"].as_integer(), Some(k as i64));
    assert_eq!(prov["weights"].as_str(), Some("ema"));
    let sha = hex::encode(Sha256::digest(
        std::fs::read(src.join("ema.safetensors")).unwrap(),
    ));
    assert_eq!(prov["weights_sha256"].as_str(), Some(sha.as_str()));
    assert_eq!(latest_step(&f), 1);
    let opt =
        avdc_checkpoints::tensors::TensorFile::read(&ckpt(&f, 1).join("optimizer.safetensors"))
            .unwrap();
    let steps: Vec<_> = opt
        .tensors
        .iter()
        .filter(|(k, _)| k.starts_with("step/"))
        .map(|(_, t)| t.data.clone())
        .collect();
    assert!(!steps.is_empty());
    for s in steps {
        assert_eq!(
            s,
            avdc_checkpoints::tensors::TensorData::I64(vec![1]),
            "optimizer not fresh"
        );
    }

    // A model mismatch is refused naming the key, before any run folder is made.
    let f2 = tmp.path().join("ft-bad");
    let mut fa = args(&["--from"]);
    fa.extend([
        p(&e),
        "--data".into(),
        p(&dataset()),
        "--run".into(),
        p(&f2),
    ]);
    fa.extend(args(&["--steps", "1", "--set", "model.model_channels=64"]));
    let o = run("avdc-finetune", &fa);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("model.model_channels"), "{}", text(&o));
    assert!(!f2.exists(), "a refused fine-tune left {}", f2.display());
}

/// A checkpoint's loader position and weights mean what they mean only on the same videos and text features:
/// `--resume` with `data.path` at other videos, or with the text encoder's files changed, is refused naming
/// the cause, and nothing is trained; the same dataset moved elsewhere (`data.path` is resumable) is accepted.
#[test]
fn resume_refuses_other_videos_and_a_changed_text_encoder() {
    let tmp = tempfile::tempdir().unwrap();
    let tokenizer = tmp.path().join("tokenizer.json");
    std::fs::copy(
        root().join("data/clip-tokenizer/tokenizer.json"),
        &tokenizer,
    )
    .unwrap();
    let r = tmp.path().join("run");
    let tok = format!("text.tokenizer={}", p(&tokenizer));
    expect_code(
        &run(
            "avdc-train",
            &train_args(&r, &["--max-steps", "1", "--set", &tok]),
        ),
        0,
        "first step",
    );
    assert_eq!(latest_step(&r), 1);

    // Other videos: the bundled ones at another size (same ids, other frame sizes).
    let other = tmp.path().join("other");
    let o = ingest_support::ingest(
        &root().join("data/metaworld-avdc-dense"),
        &other,
        &["--resize", "32x32", "--codec", "raw"],
    );
    assert_eq!(o.code, 0, "{}", o.stderr);
    let set_data = |d: &Path| format!("data.path={}", p(d));
    let o = run(
        "avdc-train",
        &resume_args(&r, &["--max-steps", "2", "--set", &set_data(&other)]),
    );
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(
        text(&o).contains("data.path") && text(&o).contains("other videos"),
        "{}",
        text(&o)
    );
    assert_eq!(latest_step(&r), 1);

    // The same dataset, moved: resumes.
    let moved = tmp.path().join("moved");
    ingest_support::copy_tree(&dataset(), &moved);
    expect_code(
        &run(
            "avdc-train",
            &resume_args(&r, &["--max-steps", "2", "--set", &set_data(&moved)]),
        ),
        0,
        "resume on the moved dataset",
    );
    assert_eq!(latest_step(&r), 2);

    // The tokenizer file changed under the run (same path, other bytes): refused, naming the text encoder.
    let mut bytes = std::fs::read(&tokenizer).unwrap();
    bytes.extend_from_slice(b"\n");
    std::fs::write(&tokenizer, bytes).unwrap();
    let o = run("avdc-train", &resume_args(&r, &["--max-steps", "3"]));
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("text encoder"), "{}", text(&o));
    assert_eq!(latest_step(&r), 2);
}

/// `avdc-train describe --json` on the paper presets gives the paper's parameter counts.
#[test]
fn describe_cli_counts_paper_presets() {
    for (preset, want) in [
        ("metaworld", 201_087_649u64),
        ("ithor", 108_837_665),
        ("bridge", 165_638_177),
    ] {
        let cfg = root().join(format!("configs/{preset}.toml"));
        let o = run(
            "avdc-train",
            &args(&["describe", "--config", &p(&cfg), "--json"]),
        );
        let t = expect_code(&o, 0, preset);
        let j: serde_json::Value =
            serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {t}"));
        assert_eq!(j["total_params"].as_u64(), Some(want), "{preset}");
    }
}
