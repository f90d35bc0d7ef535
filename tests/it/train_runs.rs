//! End-to-end tests of `avdc-train` / `avdc-finetune` as processes, on the bundled Meta-World videos ingested by
//! the real `avdc-ingest` and a tiny `--set` variant of `configs/tiny-cpu.toml` (16×16, T = 4, batch 2).
//!
//! What is proved: exact resume (bit-identical model / EMA / Adam files and deterministic metrics
//! columns), crash safety (an abort in the middle of a checkpoint write, a `kill -9` loop), the run lock
//! (exit 3 naming the holder's pid), SIGTERM checkpointing at a step boundary, `--resume` semantics
//! (start-if-missing, refusing a changed shape key, finished runs, `--time-budget`), NaN stops, fine-tuning
//! provenance, and the `describe` parameter counts of the paper presets.

use crate::ingest_support;
use crate::train_support;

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
    // Every step trained on a full batch of 2 (the loader carries the epoch boundary), and says so.
    let csv = std::fs::read_to_string(reference.join("metrics.csv")).unwrap();
    assert!(
        csv.starts_with("step,loss,grad_norm,lr,samples_per_s,seconds,samples\n"),
        "{csv}"
    );
    for row in csv.lines().skip(1) {
        assert_eq!(
            row.rsplit(',').next(),
            Some("2"),
            "samples column of {row:?}"
        );
    }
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

    // A shape-defining change on resume is a usage error, naming the key; nothing is trained.
    let o = run(
        "avdc-train",
        &resume_args(&e, &["--set", "model.model_channels=64"]),
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("model.model_channels"),
        "key not named: {}",
        text(&o)
    );
    assert_eq!(latest_step(&e), 1);
    // A --set that is not KEY=VALUE is refused when the command line is parsed.
    let o = run("avdc-train", &resume_args(&e, &["--set", "novalue"]));
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("KEY=VALUE"), "{}", text(&o));
    // A mistyped key is blamed on the --set that brought it, not on the run's config file.
    let o = run("avdc-train", &resume_args(&e, &["--set", "model.bogus=1"]));
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("--set model.bogus=1") && text(&o).contains("bogus"),
        "{}",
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
    let o = run(
        "avdc-train",
        &train_args(&n, &["--set", "train.optimizer.lr=1e30"]),
    );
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
    std::fs::copy(golden("clip-tokenizer/tokenizer.json"), &tokenizer).unwrap();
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
        &avdc_testdata::data("metaworld-avdc-dense"),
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

/// `metrics.csv` as `(step, loss, grad_norm)` strings, read by its header (older files lack later columns).
fn loss_rows(path: &Path) -> Vec<(String, String, String)> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (s, l, g) = (col("step"), col("loss"), col("grad_norm"));
    lines
        .map(|line| {
            let f: Vec<&str> = line.split(',').collect();
            (f[s].to_string(), f[l].to_string(), f[g].to_string())
        })
        .collect()
}

/// A run folder written by the code before config versions (`testdata/runs/v0-tiny`, its README says how),
/// copied to another place as a user would copy theirs. Its saved config records the old machine's absolute
/// paths and the old keys; here it resumes to its end with the old code's loss curve (the resume's steps 5 to
/// 8 of `expected-metrics.csv`, at one thread), once its paths point at files of the same contents, and
/// `avdc-eval` and `avdc-finetune` take it.
#[test]
fn an_old_run_folder_moved_to_another_machine_resumes_evaluates_and_finetunes() {
    let fixture = root().join("testdata/runs/v0-tiny");
    let tmp = tempfile::tempdir().unwrap();
    let old = tmp.path().join("old-run");
    ingest_support::copy_tree(&fixture.join("run"), &old);
    // The tokenizer at another path than the one recorded, with the same bytes.
    let tokenizer = tmp.path().join("elsewhere/tokenizer.json");
    std::fs::create_dir_all(tokenizer.parent().unwrap()).unwrap();
    std::fs::copy(golden("clip-tokenizer/tokenizer.json"), &tokenizer).unwrap();
    let here = [
        "--set".to_string(),
        format!("data.path={}", p(&dataset())),
        "--set".to_string(),
        format!("text.tokenizer={}", p(&tokenizer)),
    ];

    // A path that holds nothing is named.
    let missing = tmp.path().join("no-data-here");
    let o = run(
        "avdc-train",
        &resume_args(&old, &["--set", &format!("data.path={}", p(&missing))]),
    );
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains(&p(&missing)), "{}", text(&o));

    // Resumed at one thread from step 4 to the end: the old code's losses and gradient norms, to a relative
    // 1e-5. Another data order, noise draw or optimizer state would move them by far more; kernels that round
    // differently in f32's last bit (the fused LayerNorm, the k = 1 convs on the conv kernels) move them by about 1e-7.
    let mut a = resume_args(&old, &[]);
    a.extend(here.iter().cloned());
    let o = cmd("avdc-train", &a)
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap();
    let t = expect_code(&o, 0, "resume of the old run");
    assert!(t.contains("resumed") || t.contains("step 8"), "{t}");
    assert_eq!(latest_step(&old), 8);
    let want = loss_rows(&fixture.join("expected-metrics.csv"));
    let got = loss_rows(&old.join("metrics.csv"));
    assert_eq!(got.len(), 8, "{got:?}");
    assert_losses_close(
        &got[4..],
        &want[4..],
        1e-5,
        "steps 5 to 8: (step, loss, grad_norm)",
    );
    // The run now carries today's config, with the paths as given and its old meaning kept.
    let saved = std::fs::read_to_string(old.join("config.toml")).unwrap();
    assert!(saved.contains("version = 2"), "{saved}");
    assert!(saved.contains("last_batch = \"short\""), "{saved}");
    assert!(saved.contains(&p(&tokenizer)), "{saved}");

    // Evaluated: the checkpoint's own shapes, the text files where they are now.
    let mut e = args(&["--run"]);
    e.extend([p(&old), "--data".into(), p(&dataset())]);
    e.extend(args(&["--samples", "1", "--batch", "1", "--steps", "2"]));
    e.extend(["--out".into(), p(&tmp.path().join("eval"))]);
    e.extend(here.iter().skip(2).cloned());
    expect_code(&run("avdc-eval", &e), 0, "avdc-eval of the old run");

    // Fine-tuned from: the source's config (upgraded), the text files where they are now.
    let ft = tmp.path().join("ft");
    let mut f = args(&["--from"]);
    f.extend([
        p(&old),
        "--data".into(),
        p(&dataset()),
        "--run".into(),
        p(&ft),
    ]);
    f.extend(args(&["--steps", "1"]));
    f.extend(here.iter().skip(2).cloned());
    let t = expect_code(
        &run("avdc-finetune", &f),
        0,
        "avdc-finetune from the old run",
    );
    assert!(t.contains("fine-tuned from"), "{t}");
    let ft_cfg = std::fs::read_to_string(ft.join("config.toml")).unwrap();
    assert!(ft_cfg.contains("[provenance]"), "{ft_cfg}");
    assert!(ft_cfg.contains("weights = \"ema\""), "{ft_cfg}");
}

/// `(step, loss, grad_norm)` of two runs agree to `rel` (relative, per value).
fn assert_losses_close(
    a: &[(String, String, String)],
    b: &[(String, String, String)],
    rel: f64,
    what: &str,
) {
    assert_eq!(a.len(), b.len(), "{what}: {a:?} vs {b:?}");
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.0, y.0, "{what}: steps");
        for (u, v) in [(&x.1, &y.1), (&x.2, &y.2)] {
            let (u, v): (f64, f64) = (u.parse().unwrap(), v.parse().unwrap());
            assert!(
                (u - v).abs() <= rel * u.abs().max(v.abs()),
                "{what}: step {}: {u} vs {v}",
                x.0
            );
        }
    }
}

/// The largest absolute difference between two checkpoints' online weights.
fn weights_diff(a: &Path, b: &Path) -> f32 {
    use avdc_checkpoints::tensors::{TensorData, TensorFile};
    let read = |p: &Path| TensorFile::read(&p.join("model.safetensors")).unwrap();
    let (x, y) = (read(a), read(b));
    assert_eq!(
        x.tensors.keys().collect::<Vec<_>>(),
        y.tensors.keys().collect::<Vec<_>>()
    );
    let mut worst = 0f32;
    for (name, t) in &x.tensors {
        let (TensorData::F32(u), TensorData::F32(v)) = (&t.data, &y.tensors[name].data) else {
            panic!("{name}: not f32");
        };
        for (p, q) in u.iter().zip(v) {
            worst = worst.max((p - q).abs());
        }
    }
    worst
}

/// Data parallel on the CPU backend (`--devices cpu,cpu`, two replicas, each on half of the global batch of 4)
/// trains like one device: the same losses and gradient norms step by step and the same final weights, up to
/// the order of float sums, because the loader gives the same global batches and the random draws are made
/// for the whole batch before it is split. A run saved on two devices resumes on one and the other way round,
/// and sees the same samples. A bad `--devices` is a usage error.
#[test]
fn two_devices_train_like_one_and_a_run_resumes_on_any_device_count() {
    let tmp = tempfile::tempdir().unwrap();
    let base = |dir: &Path, steps: u64, extra: &[&str]| {
        let mut a = args(&["--config"]);
        a.extend([p(&tiny_preset()), "--run".into(), p(dir), "--resume".into()]);
        let mut sets = small_sets();
        sets.push(format!("data.path={}", dataset().display()));
        sets.push("train.batch_size=4".into());
        sets.push("train.steps=6".into());
        a.extend(set_args(&sets));
        a.extend(["--max-steps".into(), steps.to_string()]);
        a.extend(args(extra));
        a
    };
    let go = |dir: &Path, steps: u64, extra: &[&str], what: &str| {
        let t = expect_code(&run("avdc-train", &base(dir, steps, extra)), 0, what);
        assert_eq!(latest_step(dir), steps, "{what}: {t}");
        t
    };
    let one = tmp.path().join("one");
    go(&one, 6, &[], "one device");
    let two = tmp.path().join("two");
    let t = go(&two, 6, &["--devices", "cpu,cpu"], "two devices");
    assert!(
        t.contains("data parallel over 2 devices: global batch 4, 2 per device"),
        "{t}"
    );
    let two_then_one = tmp.path().join("two-then-one");
    go(
        &two_then_one,
        3,
        &["--devices", "cpu,cpu"],
        "two devices, first half",
    );
    go(&two_then_one, 6, &[], "one device, second half");
    let one_then_two = tmp.path().join("one-then-two");
    go(&one_then_two, 3, &[], "one device, first half");
    go(
        &one_then_two,
        6,
        &["--devices", "cpu,cpu"],
        "two devices, second half",
    );

    let reference = loss_rows(&one.join("metrics.csv"));
    assert_eq!(reference.len(), 6);
    // Float sums in another order only: a relative 1e-4 on the loss and the gradient norm.
    for dir in [&two, &two_then_one, &one_then_two] {
        assert_losses_close(
            &reference,
            &loss_rows(&dir.join("metrics.csv")),
            1e-4,
            &p(dir),
        );
        let d = weights_diff(&ckpt(&one, 6), &ckpt(dir, 6));
        assert!(d < 1e-5, "{}: final weights differ by {d}", p(dir));
        // Every step saw full global batches, the same samples.
        let m = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
        assert!(m.lines().skip(1).all(|l| l.ends_with(",4")), "{m}");
    }

    // Every training tool's --help lists the device forms.
    for tool in ["avdc-train", "avdc-finetune"] {
        let t = expect_code(&run(tool, &args(&["--help"])), 0, tool);
        assert!(
            t.contains("possible values: cpu, flex, vulkan, vulkan:N, wgpu, wgpu:N, cuda, cuda:N"),
            "{tool}: {t}"
        );
    }
    // Bad lists and a global batch that does not split are usage errors, before anything is written.
    let bad = tmp.path().join("bad");
    for (extra, needle) in [
        (vec!["--devices", "cpu,tpu"], "tpu"),
        (vec!["--devices", "cpu,"], "empty"),
        (vec!["--devices", "cpu,cpu,cpu"], "train.batch_size = 4"),
        (vec!["--devices", "cpu", "--device", "cpu"], "--device"),
    ] {
        let o = run("avdc-train", &base(&bad, 1, &extra));
        let t = expect_code(&o, 2, &format!("{extra:?}"));
        assert!(t.contains(needle), "{extra:?}: {t}");
        assert!(!bad.join("config.toml").exists(), "{extra:?} wrote a run");
    }
}

/// [`small_sets`] with the model, frames and batch of the golden UNet fixture (`unet-tiny/meta.json`:
/// `unet_config` and `data.B`, `data.F`) and a random text encoder as wide as its task tokens, and that batch.
fn golden_unet_sets() -> (Vec<String>, u64) {
    let path = avdc_testdata::golden("unet-tiny/meta.json");
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).unwrap()).expect("meta.json is JSON");
    let what = format!("{} unet_config", path.display());
    let mut sets = golden_unet_model_sets(&meta["unet_config"], &what);
    let num = |key: &str| {
        meta["data"][key]
            .as_u64()
            .unwrap_or_else(|| panic!("{}: data.{key}", path.display()))
    };
    let batch = num("B");
    sets.push(format!("model.sample_per_seq={}", num("F") + 1));
    sets.push(format!("train.batch_size={batch}"));
    let key = |s: &str| s.split('=').next().unwrap_or_default().to_string();
    let ours: Vec<String> = sets.iter().map(|s| key(s)).collect();
    let mut all: Vec<String> = small_sets()
        .into_iter()
        .filter(|s| !ours.contains(&key(s)))
        .collect();
    all.extend(sets);
    (all, batch)
}

/// A run moves between devices and continues: 2 steps on the test device, 2 more resumed on the CPU, then
/// evaluated and benchmarked on the test device. Checkpoints hold the weights as host f32 tensors, and every
/// random draw of a step comes from the run's host RNG, so the moved run follows a CPU-only run: exactly when
/// the test device is the CPU; on a GPU within the float tolerance of other summation orders (relative 1e-3 on
/// loss and gradient norm; 1e-3 absolute on the weights, where Adam turns a near-zero gradient's rounding
/// into an update of up to the learning rate's size per step).
///
/// The model is the golden UNet fixture's ([`golden_unet_sets`]). On a GPU the test then runs the kernels, at
/// the shapes, that the golden tests ran before it: lavapipe, CI's software Vulkan device, spends seconds to a
/// minute compiling each one, mostly the autotuner's matmul candidates, and keeps them in Mesa's cache for
/// later processes (docs/gpu.md).
#[test]
fn a_run_moves_between_devices_and_continues() {
    // The device of the golden tests of avdc-train: `AVDC_TEST_DEVICE`, the CPU when unset.
    let dev = avdc_testdata::test_device();
    let on_gpu = avdc_testdata::test_device_is_gpu();
    let tmp = tempfile::tempdir().unwrap();
    let (model_sets, batch) = golden_unet_sets();
    let base = |dir: &Path, steps: u64, device: &str| {
        let mut a = args(&["--config"]);
        a.extend([p(&tiny_preset()), "--run".into(), p(dir), "--resume".into()]);
        let mut sets = model_sets.clone();
        sets.push(format!("data.path={}", dataset().display()));
        sets.push("train.steps=4".into());
        a.extend(set_args(&sets));
        a.extend(["--max-steps".into(), steps.to_string()]);
        a.extend(["--device".into(), device.to_string()]);
        a
    };
    let go = |dir: &Path, steps: u64, device: &str| {
        let what = format!("{} to step {steps} on {device}", p(dir));
        let t = expect_code(&run("avdc-train", &base(dir, steps, device)), 0, &what);
        assert_eq!(latest_step(dir), steps, "{what}: {t}");
        // The tool says which adapter it opened.
        assert!(t.contains(&format!("device {device}: ")), "{what}: {t}");
        t
    };
    let reference = tmp.path().join("cpu-only");
    go(&reference, 4, "cpu");
    let moved = tmp.path().join("moved");
    go(&moved, 2, &dev);
    go(&moved, 4, "cpu");

    let (want, got) = (
        loss_rows(&reference.join("metrics.csv")),
        loss_rows(&moved.join("metrics.csv")),
    );
    assert_eq!(want.len(), 4);
    if on_gpu {
        assert_losses_close(&want, &got, 1e-3, &dev);
        let d = weights_diff(&ckpt(&reference, 4), &ckpt(&moved, 4));
        assert!(d < 1e-3, "{dev} then cpu: final weights differ by {d}");
    } else {
        assert_eq!(want, got, "cpu then cpu");
        assert_same_weights(&ckpt(&reference, 4), &ckpt(&moved, 4), "cpu then cpu");
    }

    // Evaluated on the test device and on the CPU: the same numbers, within the same tolerance.
    let eval = |device: &str| {
        let j = eval_json(
            &moved,
            &["--seed", "0", "--device", device],
            &format!("eval on {device}"),
        );
        j["mse_mean"].as_f64().expect("mse_mean")
    };
    let (on_dev, on_cpu) = (eval(&dev), eval("cpu"));
    assert!((0.0..=1.0).contains(&on_dev), "{on_dev}");
    let tol = if on_gpu { 1e-3 * on_cpu.abs() } else { 0.0 };
    assert!(
        (on_dev - on_cpu).abs() <= tol,
        "eval MSE on {dev} {on_dev} vs cpu {on_cpu}"
    );

    // The benchmark runs there (the training's shapes, so a GPU reuses its compiled kernels) and reports the
    // device.
    let batch_arg = batch.to_string();
    let mut a = args(&["bench", "--config"]);
    a.push(p(&tiny_preset()));
    a.extend(set_args(&model_sets));
    a.extend(args(&[
        "--batch",
        &batch_arg,
        "--steps",
        "1",
        "--sample-steps",
        "2",
        "--device",
        &dev,
    ]));
    let o = run("avdc-train", &a);
    let t = expect_code(&o, 0, "bench");
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
    let reported = r["runs"][0][1]["device"].as_str().unwrap_or_default();
    assert!(reported.starts_with(&format!("{dev}: ")), "{reported}: {t}");
    assert!(t.contains(&format!("device {dev}: ")), "{t}");
    assert_eq!(
        r["runs"][0][1]["device_memory_mb"].is_number(),
        on_gpu,
        "device memory is reported on a GPU only: {t}"
    );
    // A GPU takes the whole batch in each kernel: the batch is not split into per-thread replicas there.
    let train_replicas = r["runs"][0][1]["train_replicas"].as_u64();
    if on_gpu {
        assert_eq!(train_replicas, Some(1), "{t}");
    } else {
        assert!(
            train_replicas.is_some_and(|n| (1..=batch).contains(&n)),
            "{t}"
        );
    }
}

/// A Vulkan device that cannot be opened is an error (exit 1) that names what to install, not a panic: here
/// the loader is pointed at a driver manifest that does not exist, as on a machine without a Vulkan driver.
/// A build without the vulkan feature says which feature to build with instead (exit 2, a usage error).
#[test]
fn a_vulkan_device_without_a_driver_is_an_error_naming_the_package() {
    let mut a = args(&["bench", "--config"]);
    a.push(p(&tiny_preset()));
    a.extend(set_args(&small_sets()));
    a.extend(args(&[
        "--batch", "1", "--steps", "1", "--device", "vulkan",
    ]));
    let none = "/nonexistent/avdc-no-driver.json";
    let o = cmd("avdc-train", &a)
        .env("VK_ICD_FILENAMES", none)
        .env("VK_DRIVER_FILES", none)
        .output()
        .unwrap();
    let t = text(&o);
    if t.contains("this build has no vulkan backend") {
        expect_code(&o, 2, "vulkan in a build without it");
        assert!(t.contains("--features vulkan"), "{t}");
    } else {
        expect_code(&o, 1, "vulkan without a driver");
        assert!(
            t.contains("device vulkan: ") && t.contains("mesa-vulkan-drivers"),
            "{t}"
        );
        assert!(!t.contains("panicked"), "{t}");
    }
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

// ---------------------------------------------------------------------------------------------------------------
// Trust nothing read: damaged datasets and checkpoints, on real files derived from the fixtures.
// The `avdc-data` cases live here because they share the damaged datasets with the training tools.

/// Runs `avdc-data ARGS`.
fn data(a: &[String]) -> std::process::Output {
    run("avdc-data", a)
}

/// The README's `avdc-data sample` and `embed-text` commands: the clips the loader plans, from a preset (its
/// sampler, clip length and preprocessing) or from `--sampler`/`--frames`, with strips; and the text cache a
/// preset's encoder writes, which a run with the same encoder then uses.
#[test]
fn data_sample_and_embed_text_take_a_preset_or_typed_flags() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    ingest_support::copy_tree(&dataset(), &ds);
    let strips = tmp.path().join("strips");
    let mut a = args(&["sample"]);
    a.extend([p(&ds), "--config".into(), p(&tiny_preset())]);
    a.extend(args(&["--count", "3", "--json", "--out"]));
    a.push(p(&strips));
    let o = data(&a);
    let t = expect_code(&o, 0, "sample --config");
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert_eq!(lines.len(), 3, "{t}");
    // tiny-cpu: adaptive sampling of model.sample_per_seq = 8 frames, ending on the video's last frame.
    for l in &lines {
        let idx = l["indices"].as_array().unwrap();
        assert_eq!(idx.len(), 8, "{l}");
        assert_eq!(
            idx.last().unwrap().as_u64(),
            Some(l["length"].as_u64().unwrap() - 1),
            "{l}"
        );
    }
    let png = std::fs::read_dir(&strips).unwrap().count();
    assert_eq!(png, 3, "one strip per clip");
    // The same through the typed flags; a bad sampler name is a usage error listing the choices.
    let mut a = args(&["sample"]);
    a.push(p(&ds));
    a.extend(args(&[
        "--sampler",
        "uniform",
        "--frames",
        "7",
        "--count",
        "2",
    ]));
    expect_code(&data(&a), 0, "sample --sampler uniform");
    let mut a = args(&["sample"]);
    a.push(p(&ds));
    a.extend(args(&["--sampler", "unifrom", "--frames", "7"]));
    let t = expect_code(&data(&a), 2, "bad --sampler");
    assert!(t.contains("adaptive") && t.contains("frameskip"), "{t}");

    // embed-text with the preset's encoder (tiny-cpu: the random CLIP) writes the dataset's text cache.
    let mut a = args(&["embed-text"]);
    a.extend([p(&ds), "--config".into(), p(&tiny_preset())]);
    let t = expect_code(&data(&a), 0, "embed-text --config");
    assert!(t.contains("distinct texts encoded"), "{t}");
    let caches: Vec<_> = std::fs::read_dir(&ds)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("text-cache-"))
        .collect();
    assert_eq!(caches.len(), 1, "one cache file");
    // A run with the same encoder uses it.
    let r = tmp.path().join("run");
    let t = expect_code(
        &run("avdc-train", &train_on(&ds, &r, &["--max-steps", "1"])),
        0,
        "train on the cached texts",
    );
    assert!(t.contains("cached embeddings"), "{t}");
}

/// `avdc-train` args for a new run on dataset `ds` (tiny, small sets) plus `extra`.
fn train_on(ds: &Path, run_dir: &Path, extra: &[&str]) -> Vec<String> {
    let mut a = args(&["--config"]);
    a.push(p(&tiny_preset()));
    a.push("--run".into());
    a.push(p(run_dir));
    let mut sets = small_sets();
    sets.push(format!("data.path={}", ds.display()));
    sets.push("train.steps=6".into());
    a.extend(set_args(&sets));
    a.extend(args(extra));
    a
}

/// `avdc-data verify` checks every shard: each kind of damage alone exits 4 naming the shard (truncated,
/// deleted and footer-corrupt shards included, none stops it with exit 1), all four at once are each reported in one
/// run, the good shards are not, and verify writes nothing. `list`, `stats` and `export` on a dataset whose
/// shard does not open fail naming it and pointing at `avdc-data verify`, and export leaves no output.
#[test]
fn verify_checks_every_shard_and_the_data_tools_name_the_damaged_one() {
    let tmp = tempfile::tempdir().unwrap();
    let good = sharded_dataset();
    let kinds = [
        Damage::Truncate,
        Damage::Delete,
        Damage::FooterCorrupt,
        Damage::FlipByte,
    ];
    for (k, how) in kinds.into_iter().enumerate() {
        let ds = copy_dataset(&good, &tmp.path().join(format!("one-{k}")));
        let name = damage(&ds, 1, how);
        let before = tree(&ds);
        let t = expect_code(
            &data(&args(&["verify", &p(&ds)])),
            4,
            &format!("verify, {how:?}"),
        );
        assert!(
            t.lines()
                .any(|l| l.starts_with("problem: ") && l.contains(&name)),
            "{how:?}: {name} not named: {t}"
        );
        assert_eq!(tree(&ds), before, "verify changed the dataset folder");
        if how == Damage::FlipByte {
            continue; // the shard still opens: only a checksum (verify, the trainer) finds it
        }
        for sub in ["list", "stats"] {
            let t = expect_code(&data(&args(&[sub, &p(&ds)])), 1, sub);
            assert!(
                t.contains(&name) && t.contains("avdc-data verify"),
                "{sub}, {how:?}: {t}"
            );
        }
        let out = tmp.path().join(format!("export-{k}"));
        let t = expect_code(
            &data(&args(&[
                "export",
                &p(&ds),
                "--video",
                "0",
                "--out",
                &p(&out),
            ])),
            1,
            "export",
        );
        assert!(t.contains(&name), "export, {how:?}: {t}");
        assert!(!out.exists(), "export left {}", out.display());
    }

    let ds = copy_dataset(&good, &tmp.path().join("all"));
    let names: Vec<String> = kinds
        .into_iter()
        .enumerate()
        .map(|(i, how)| damage(&ds, i, how))
        .collect();
    let o = data(&args(&["verify", &p(&ds)]));
    let t = expect_code(&o, 4, "verify, four damaged shards");
    let stdout = String::from_utf8_lossy(&o.stdout);
    let problems: Vec<&str> = stdout
        .lines()
        .filter(|l| l.starts_with("problem: "))
        .collect();
    for (name, how) in names.iter().zip(kinds) {
        assert!(
            problems.iter().any(|l| l.contains(name.as_str())),
            "{how:?} shard {name} not reported: {t}"
        );
    }
    for i in names.len()..manifest(&ds)["shards"].as_array().unwrap().len() {
        let fine = shard_name(&ds, i);
        assert!(
            !problems.iter().any(|l| l.contains(&fine)),
            "good shard {fine} reported: {t}"
        );
    }
    assert!(
        stdout.contains(&format!("{} problems in", problems.len())),
        "{t}"
    );
}

/// `avdc-data export` never writes an undecodable PNG: a stored PNG frame whose compressed data was zeroed
/// (header and trailer intact) fails naming the shard, the row and the frame, and nothing is written; a good
/// video exports to PNG files that all decode.
#[test]
fn export_decodes_every_frame_before_writing_any() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = copy_dataset(&dataset(), &tmp.path().join("ds"));
    let (file, start, len, frames0) = {
        let d = avdc_datasets::Dataset::open(&ds).unwrap();
        let map = d.shards()[0].mapped().as_ptr() as usize;
        let row = d.row(3).unwrap();
        let f = row.frame(5).unwrap();
        let frames0 = d.row(0).unwrap().num_frames();
        (
            ds.join(&d.manifest().shards[0].file),
            f.as_ptr() as usize - map,
            f.len(),
            frames0,
        )
    };
    let mut bytes = std::fs::read(&file).unwrap();
    bytes[start + 200..start + len - 200].fill(0);
    std::fs::write(&file, &bytes).unwrap();

    let out = tmp.path().join("bad");
    let t = expect_code(
        &data(&args(&[
            "export",
            &p(&ds),
            "--video",
            "3",
            "--out",
            &p(&out),
        ])),
        1,
        "export of a video with an undecodable frame",
    );
    assert!(
        t.contains("shard-00000.arrow row 3") && t.contains("frame 5"),
        "shard, row and frame not named: {t}"
    );
    assert!(!out.exists(), "export left {}", out.display());

    let out = tmp.path().join("good");
    expect_code(
        &data(&args(&[
            "export",
            &p(&ds),
            "--video",
            "0",
            "--out",
            &p(&out),
        ])),
        0,
        "export of a good video",
    );
    let files = tree(&out);
    assert_eq!(files.len(), frames0, "{files:?}");
    for f in files {
        image::open(out.join(&f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    }
}

/// `avdc-data list` prints one record per line whatever the names hold: tab, newline, carriage return, an
/// escape sequence and a backslash in a task text are escaped in the table, and `--json` is valid JSON that
/// gives the text back exactly.
#[test]
fn list_escapes_control_characters_in_names() {
    use avdc_datasets::shard::ShardWriterOptions;
    use avdc_datasets::{Manifest, ShardWriter};

    let tmp = tempfile::tempdir().unwrap();
    let src = avdc_datasets::Dataset::open(&dataset()).unwrap();
    let hostile = "door\topen\nnow\r\u{1b}[31m red \\ end";
    let mut records: Vec<_> = (0..src.len())
        .map(|i| src.row(i).unwrap().to_record().unwrap())
        .collect();
    records[0].task = hostile.to_string();
    let ds = tmp.path().join("ds");
    std::fs::create_dir_all(&ds).unwrap();
    let mut w = ShardWriter::new(&ds, ShardWriterOptions::default());
    let mut shards = w.write(&records, src.codec_of(0).unwrap()).unwrap();
    shards.extend(w.finish().unwrap());
    Manifest::new("test", "0", serde_json::json!({}), shards)
        .write(&ds)
        .unwrap();

    let o = data(&args(&["list", &p(&ds)]));
    let t = expect_code(&o, 0, "list");
    let stdout = String::from_utf8(o.stdout.clone()).unwrap();
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 1 + records.len(), "one line per record: {t}");
    for l in &lines {
        assert_eq!(l.matches('\t').count(), 7, "8 fields: {l:?}");
        assert!(!l.contains('\r') && !l.contains('\u{1b}'), "{l:?}");
    }
    assert!(
        lines[1].contains("door\\topen\\nnow\\r\\u{1b}[31m red \\\\ end"),
        "{:?}",
        lines[1]
    );

    let o = data(&args(&["list", &p(&ds), "--json"]));
    expect_code(&o, 0, "list --json");
    let stdout = String::from_utf8(o.stdout.clone()).unwrap();
    let rows: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l:?}")))
        .collect();
    assert_eq!(rows.len(), records.len());
    assert_eq!(rows[0]["task"].as_str(), Some(hostile));
}

/// The training tools check every shard against the manifest's sha256 when they open a dataset: a run records
/// the result per shard (by size and modification time) in its folder, a resume takes it from there instead of
/// re-hashing, and a shard changed since is hashed again and refused by `avdc-train --resume`, `avdc-eval`,
/// `avdc-finetune`, `avdc-ablate` and a new `avdc-train` run, each naming the shard and `avdc-data verify`,
/// training nothing and leaving no run folder behind.
#[test]
fn training_tools_refuse_a_damaged_dataset_and_resume_from_the_checksum_cache() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = copy_dataset(&sharded_dataset(), &tmp.path().join("ds"));
    let n = manifest(&ds)["shards"].as_array().unwrap().len();
    let r = tmp.path().join("run");
    let t = expect_code(
        &run("avdc-train", &train_on(&ds, &r, &["--max-steps", "1"])),
        0,
        "first step",
    );
    assert!(
        t.contains(&format!("{n} shards hashed, 0 from the checksum cache")),
        "{t}"
    );
    assert!(r.join("dataset-checks.json").is_file());
    let t = expect_code(
        &run("avdc-train", &resume_args(&r, &["--max-steps", "2"])),
        0,
        "resume",
    );
    assert!(
        t.contains(&format!("0 shards hashed, {n} from the checksum cache")),
        "{t}"
    );
    assert_eq!(latest_step(&r), 2);

    let name = damage(&ds, 2, Damage::FlipByte);
    let refused = |what: &str, o: &std::process::Output| {
        let t = expect_code(o, 1, what);
        assert!(
            t.contains(&name) && t.contains("sha256") && t.contains("avdc-data verify"),
            "{what}: shard not named: {t}"
        );
    };
    refused(
        "resume",
        &run("avdc-train", &resume_args(&r, &["--max-steps", "3"])),
    );
    assert_eq!(latest_step(&r), 2, "a refused resume trained");

    let mut a = args(&["--run"]);
    a.extend([p(&r), "--data".into(), p(&ds)]);
    a.extend(args(&["--samples", "1", "--steps", "2"]));
    refused("eval", &run("avdc-eval", &a));

    let ft = tmp.path().join("ft");
    let mut a = args(&["--from"]);
    a.extend([p(&r), "--data".into(), p(&ds), "--run".into(), p(&ft)]);
    a.extend(args(&["--steps", "1"]));
    refused("finetune", &run("avdc-finetune", &a));
    assert!(!ft.exists(), "a refused fine-tune left {:?}", tree(&ft));

    let abl = tmp.path().join("abl");
    let mut a = args(&["first-frame", "--config"]);
    a.extend([
        p(&tiny_preset()),
        "--data".into(),
        p(&ds),
        "--out".into(),
        p(&abl),
    ]);
    a.extend(args(&["--steps", "1", "--eval-samples", "1"]));
    a.extend(set_args(&small_sets()));
    refused("ablate", &run("avdc-ablate", &a));
    assert!(!abl.exists(), "a refused ablation left {:?}", tree(&abl));

    let fresh = tmp.path().join("fresh");
    refused("new run", &run("avdc-train", &train_on(&ds, &fresh, &[])));
    assert!(!fresh.exists(), "a refused start left {:?}", tree(&fresh));

    // A truncated shard is refused by its size, without hashing.
    let cut = damage(&ds, 0, Damage::Truncate);
    let t = expect_code(
        &run("avdc-train", &resume_args(&r, &["--max-steps", "3"])),
        1,
        "resume on a truncated shard",
    );
    assert!(t.contains(&cut) && t.contains("truncated"), "{t}");
}

/// A frame that fails to decode during training names the shard file, the row in it and the video; a start
/// that fails so (before its first checkpoint) leaves no run folder.
#[test]
fn a_frame_that_fails_to_decode_in_training_names_shard_row_and_video() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = copy_dataset(&dataset(), &tmp.path().join("ds"));
    let (file, spans) = {
        let d = avdc_datasets::Dataset::open(&ds).unwrap();
        let map = d.shards()[0].mapped().as_ptr() as usize;
        let mut spans = Vec::new();
        for i in 0..d.len() {
            let row = d.row(i).unwrap();
            for t in 0..row.num_frames() {
                let f = row.frame(t).unwrap();
                spans.push((f.as_ptr() as usize - map, f.len()));
            }
        }
        (ds.join(&d.manifest().shards[0].file), spans)
    };
    let mut bytes = std::fs::read(&file).unwrap();
    for (start, len) in spans {
        bytes[start + 200..start + len - 200].fill(0);
    }
    std::fs::write(&file, &bytes).unwrap();
    // The manifest is made to match, so only decoding finds the damage.
    let mpath = ds.join("manifest.json");
    let mut m = manifest(&ds);
    m["shards"][0]["sha256"] = hex::encode(Sha256::digest(&bytes)).into();
    std::fs::write(&mpath, serde_json::to_vec_pretty(&m).unwrap()).unwrap();

    let r = tmp.path().join("run");
    let t = expect_code(
        &run("avdc-train", &train_on(&ds, &r, &[])),
        1,
        "training on undecodable frames",
    );
    assert!(
        t.contains("shard-00000.arrow row ") && t.contains(", video ") && t.contains(" frame "),
        "shard, row and video not named: {t}"
    );
    assert!(!r.exists(), "a failed start left {:?}", tree(&r));
}

/// A failed start leaves nothing that blocks the next correct one: a dataset with no videos is refused
/// before `config.toml` is written and the run folder it created is removed, so the corrected command (same
/// `--run`, no `--resume`) starts. A `--run` that is an existing folder of something else is refused as a
/// usage error and left exactly as it was (no lock file, no `checkpoints/`).
#[test]
fn a_failed_start_leaves_nothing_behind_and_foreign_folders_get_no_lock() {
    let tmp = tempfile::tempdir().unwrap();
    let empty = copy_dataset(&dataset(), &tmp.path().join("empty"));
    let mut m = manifest(&empty);
    for s in m["shards"].as_array().unwrap() {
        std::fs::remove_file(empty.join(s["file"].as_str().unwrap())).unwrap();
    }
    m["shards"] = serde_json::json!([]);
    m["videos"] = 0.into();
    m["frames"] = 0.into();
    std::fs::write(
        empty.join("manifest.json"),
        serde_json::to_vec_pretty(&m).unwrap(),
    )
    .unwrap();

    let r = tmp.path().join("run");
    let t = expect_code(
        &run("avdc-train", &train_on(&empty, &r, &["--max-steps", "1"])),
        1,
        "start on a dataset with no videos",
    );
    assert!(t.contains(&p(&empty)), "dataset not named: {t}");
    assert!(!r.exists(), "a failed start left {:?}", tree(&r));
    expect_code(
        &run(
            "avdc-train",
            &train_on(&dataset(), &r, &["--max-steps", "1"]),
        ),
        0,
        "the corrected start",
    );
    assert_eq!(latest_step(&r), 1);

    let foreign = tmp.path().join("photos");
    std::fs::create_dir(&foreign).unwrap();
    std::fs::write(foreign.join("holiday.jpg"), b"not a run").unwrap();
    let t = expect_code(
        &run(
            "avdc-train",
            &train_on(&dataset(), &foreign, &["--max-steps", "1"]),
        ),
        2,
        "--run at a foreign folder",
    );
    assert!(
        t.contains(&p(&foreign)) && t.contains("not a run folder"),
        "{t}"
    );
    assert_eq!(tree(&foreign), vec!["holiday.jpg".to_string()]);
}

/// A checkpoint whose safetensors header is broken but whose checksum in `state.json` matches is damage like
/// any other: `--resume` falls back to the previous checkpoint, says which one it skipped and why, and
/// continues from there.
#[test]
fn a_broken_safetensors_header_with_a_matching_checksum_falls_back() {
    let tmp = tempfile::tempdir().unwrap();
    let r = tmp.path().join("run");
    expect_code(
        &run("avdc-train", &train_args(&r, &["--max-steps", "2"])),
        0,
        "two steps",
    );
    let ck = ckpt(&r, 2);
    let victim = ck.join("model.safetensors");
    let mut bytes = std::fs::read(&victim).unwrap();
    // The header's length now runs past the end of the file.
    let too_long = bytes.len() as u64 * 2;
    bytes[..8].copy_from_slice(&too_long.to_le_bytes());
    std::fs::write(&victim, &bytes).unwrap();
    let sp = ck.join("state.json");
    let mut state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&sp).unwrap()).unwrap();
    state["files"]["model.safetensors"]["sha256"] = hex::encode(Sha256::digest(&bytes)).into();
    std::fs::write(&sp, serde_json::to_vec_pretty(&state).unwrap()).unwrap();

    let t = expect_code(
        &run("avdc-train", &resume_args(&r, &["--max-steps", "3"])),
        0,
        "resume past a broken header",
    );
    assert!(
        t.contains("skipped damaged checkpoint")
            && t.contains(&p(&ck))
            && t.contains("not a valid safetensors"),
        "{t}"
    );
    assert!(t.contains("at step 1"), "did not resume from step 1: {t}");
    assert_eq!(latest_step(&r), 3);
}

/// `avdc-train bench --threads 1,2` runs each count (in its own process), reports the thread count and the
/// replicas each ran with, and the summary's speed-up is relative to the first count.
#[test]
fn bench_measures_each_thread_count_side_by_side() {
    let mut a = args(&["bench", "--config"]);
    a.push(p(&tiny_preset()));
    a.extend(set_args(&small_sets()));
    a.extend(args(&[
        "--batch",
        "2",
        "--steps",
        "1",
        "--sample-steps",
        "1",
        "--threads",
        "1,2",
    ]));
    let o = run("avdc-train", &a);
    let t = expect_code(&o, 0, "bench");
    assert!(
        t.contains("threads  train step s"),
        "no table on stderr: {t}"
    );
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
    let summary = r["summary"].as_array().expect("summary");
    let counts: Vec<u64> = summary
        .iter()
        .map(|s| s["threads"].as_u64().unwrap())
        .collect();
    assert_eq!(counts, [1, 2]);
    assert_eq!(summary[0]["train_speedup"].as_f64(), Some(1.0));
    // Other processes' CPU time and the host's steal, each apart, so a reader can tell a busy machine.
    assert!(t.contains("others' cpu s  steal s"), "{t}");
    assert!(
        summary
            .iter()
            .all(|s| s["others_cpu_s"].as_f64().is_some_and(|v| v >= 0.0)
                && s["steal_s"].as_f64().is_some_and(|v| v >= 0.0)),
        "{summary:?}"
    );
    let runs = r["runs"].as_array().expect("runs");
    let seen: Vec<(u64, u64)> = runs
        .iter()
        .map(|x| {
            (
                x[1]["threads"].as_u64().unwrap(),
                x[1]["train_replicas"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(seen, [(1, 1), (2, 2)]);
    assert!(
        runs.iter()
            .all(|x| x[1]["train_step_median_s"].as_f64().unwrap() > 0.0)
    );
    // A thread count of 0 is a usage error naming the flag.
    let mut bad = a.clone();
    let i = bad.iter().position(|s| s == "1,2").unwrap();
    bad[i] = "0".into();
    let t = expect_code(&run("avdc-train", &bad), 2, "--threads 0");
    assert!(t.contains("--threads"), "{t}");
}
