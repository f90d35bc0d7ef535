//! End-to-end tests of what makes evaluations comparable: frozen eval sets (`avdc-data eval-set`,
//! `avdc-eval --eval-set`), byte-stable reports with every metric and a per-task table, resumable checkpoint
//! sweeps, and `avdc-sample --n` grids. They run the real binaries on the bundled Meta-World videos (ingested
//! by `avdc-ingest`) with one tiny run trained once for the module (16×16 frames, T = 4, EMA from step 2, so
//! its three checkpoints differ). Each test writes into its own folder; the run is only read.
//!
//! Why these checks: a set must fix the clips (same arguments → same file; the clips a set names are the
//! pixels the loader gives for them; another dataset is refused), a report must be re-runnable (same command
//! → same bytes apart from `timing`), a sweep must survive interruption (a partial sweep continued, and one
//! killed with SIGKILL and run again, give the CSV an uninterrupted one gives), and a grid must show
//! distinct, reproducible draws.

use crate::train_support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, OnceLock};

use train_support::*;

/// The module's run: 3 steps of the small configuration on the shared dataset, every checkpoint kept.
fn trained_run() -> PathBuf {
    static RUN: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let run_dir = dir.path().join("run");
        let mut a = args(&["--config"]);
        a.extend([p(&tiny_preset()), "--run".into(), p(&run_dir)]);
        let mut sets = small_sets();
        sets.push(format!("data.path={}", dataset().display()));
        sets.extend([
            "train.steps=3".to_string(),
            "train.keep_last=10".to_string(),
        ]);
        a.extend(set_args(&sets));
        expect_code(&run("avdc-train", &a), 0, "train");
        (dir, run_dir)
    })
    .1
    .clone()
}

/// Another dataset (other videos): the bundled sparse Meta-World sample, ingested once.
fn other_dataset() -> PathBuf {
    static DS: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    DS.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("other");
        let o = Command::new(bin("avdc-ingest"))
            .arg(avdc_testdata::data("metaworld-avdc"))
            .arg("--out")
            .arg(&out)
            .arg("-q")
            .output()
            .unwrap();
        assert!(o.status.success(), "ingest: {}", text(&o));
        (dir, out)
    })
    .1
    .clone()
}

/// `avdc-eval --run RUN --data DATA --out OUT --sampling ddim:2` plus `extra`.
fn eval_args(data: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut a = args(&["--run"]);
    a.extend([
        p(&trained_run()),
        "--data".into(),
        p(data),
        "--out".into(),
        p(out),
    ]);
    // `--sampling ddim:K`, the spelling of earlier versions, still means `--steps K`.
    a.extend(args(&["--sampling", "ddim:2"]));
    a.extend(args(extra));
    a
}

/// [`eval_args`] on the bundled dataset, run to completion.
fn eval(out: &Path, extra: &[&str]) -> std::process::Output {
    run("avdc-eval", &eval_args(&dataset(), out, extra))
}

fn eval_set_cmd(out: &Path, seed: &str) -> std::process::Output {
    let mut a = args(&["eval-set"]);
    a.extend([
        p(&dataset()),
        "--config".into(),
        p(&trained_run().join("config.toml")),
        "--out".into(),
        p(out),
    ]);
    a.extend(args(&["--count", "3", "--seed", seed]));
    run("avdc-data", &a)
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap())
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The bytes of a report before its `timing` member (the only one that may differ between runs).
fn before_timing(path: &Path) -> Vec<u8> {
    let t = std::fs::read_to_string(path).unwrap();
    let at = t.find("\"timing\"").expect("report has a timing member");
    t.as_bytes()[..at].to_vec()
}

#[test]
fn eval_sets_are_deterministic_match_the_loader_and_refuse_another_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        tmp.path().join("a.json"),
        tmp.path().join("b.json"),
        tmp.path().join("c.json"),
    );
    expect_code(&eval_set_cmd(&a, "5"), 0, "eval-set a");
    expect_code(&eval_set_cmd(&b, "5"), 0, "eval-set b");
    expect_code(&eval_set_cmd(&c, "6"), 0, "eval-set c");
    assert_eq!(
        std::fs::read(&a).unwrap(),
        std::fs::read(&b).unwrap(),
        "same seed, different set"
    );
    let (ja, jc) = (json(&a), json(&c));
    assert_ne!(ja["clips"], jc["clips"], "another seed, the same clips");
    // The run holds every 4th video out (videos 3, 7 of 11): the set uses only those, cycling.
    let clips = ja["clips"].as_array().unwrap();
    assert_eq!(clips.len(), 3);
    for cl in clips {
        let v = cl["video"].as_u64().unwrap();
        assert_eq!(v % 4, 3, "{cl}");
        assert_eq!(
            cl["frames"].as_array().unwrap().len(),
            3,
            "T - 1 frames: {cl}"
        );
        assert!(cl["video_id"].as_str().is_some_and(|s| !s.is_empty()));
    }
    assert_eq!(ja["dataset"]["videos"], 11);
    assert_eq!(
        ja["frame_size"],
        serde_json::json!({"width": 16, "height": 16})
    );

    // The clips a set names are the pixels the training loader plans and decodes for them.
    let ds = Arc::new(avdc_datasets::Dataset::open(&dataset()).unwrap());
    let cfg = avdc_train::trainer::RunConfig::load_saved(&trained_run().join("config.toml"), &[])
        .unwrap();
    let set = avdc_train::eval::set::EvalSet::read(&a).unwrap();
    let videos = avdc_train::trainer::data::holdout_videos(ds.len(), cfg.data.holdout_every);
    let loader =
        avdc_train::trainer::data::eval_batches(Arc::clone(&ds), &cfg, videos, 3, 1, true, 5)
            .unwrap();
    let got = set.batch(&ds, 0..3, &a).unwrap();
    let per = 3 * 16 * 16;
    assert_eq!(loader.len(), 3, "one loader batch per clip of the set");
    for (i, lb) in loader.iter().enumerate() {
        assert_eq!(lb.samples[0].video, set.clips[i].video);
        assert_eq!(lb.samples[0].indices[0], set.clips[i].cond_frame);
        assert_eq!(
            lb.x_cond,
            got.x_cond[i * per..(i + 1) * per],
            "clip {i}: first frame"
        );
        assert_eq!(
            lb.x,
            got.x[i * 3 * per..(i + 1) * 3 * per],
            "clip {i}: frames"
        );
    }

    // avdc-eval scores exactly the set, and says which one.
    let out = tmp.path().join("with-set");
    let o = eval(&out, &["--eval-set", &p(&a), "--json"]);
    let t = expect_code(&o, 0, "eval --eval-set");
    let r: serde_json::Value =
        serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {t}"));
    assert_eq!(r["n"], 3, "{r}");
    assert_eq!(r["seeds"]["clips"], 5, "{r}");
    assert_eq!(r["eval_set"]["file"], p(&a), "{r}");
    assert_eq!(r["eval_set"]["digest"].as_str().unwrap().len(), 64);
    assert!(
        !out.join("eval-set.json").exists(),
        "a given set is not copied"
    );

    // Another dataset (other videos) is refused, naming the digests; nothing is reported.
    let other = eval_args(
        &other_dataset(),
        &tmp.path().join("refused"),
        &["--eval-set", &p(&a)],
    );
    let t = expect_code(&run("avdc-eval", &other), 1, "eval on another dataset");
    assert!(
        t.contains("another dataset") && t.contains("videos digest"),
        "{t}"
    );
    assert!(
        !tmp.path()
            .join("refused")
            .join("step-0000000003.json")
            .exists()
    );
    // The same videos stored differently (other shards) are accepted, with a warning.
    let resharded = eval_args(
        &sharded_dataset(),
        &tmp.path().join("resharded"),
        &["--eval-set", &p(&a)],
    );
    let t = expect_code(&run("avdc-eval", &resharded), 0, "eval on resharded copy");
    assert!(t.contains("stored differently"), "{t}");
    assert_eq!(
        json(&tmp.path().join("resharded/step-0000000003.json"))["overall"],
        r["overall"],
        "same clips from another sharding, other scores"
    );
}

#[test]
fn eval_report_is_byte_stable_with_every_metric_and_a_table() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("eval");
    let t = expect_code(&eval(&out, &["--samples", "4"]), 0, "first eval");
    assert!(t.contains("drawn now"), "{t}");
    let report = out.join("step-0000000003.json");
    let first = before_timing(&report);
    let t = expect_code(&eval(&out, &["--samples", "4"]), 0, "second eval");
    assert!(
        !t.contains("drawn now"),
        "the second run reuses the set: {t}"
    );
    assert!(
        first == before_timing(&report),
        "the same command wrote another report"
    );

    let r = json(&report);
    assert_eq!(r["format"], "avdc-eval-report/1");
    assert_eq!(r["step"], 3);
    assert_eq!(r["weights"], "ema");
    assert_eq!(r["sampler"]["kind"], "ddim");
    assert_eq!(r["sampler"]["steps"], 2);
    assert_eq!(r["seeds"]["noise"], 0);
    assert!(r["tool"].as_str().unwrap().starts_with("avdc "));
    assert!(
        r["text_encoder"]
            .as_str()
            .unwrap()
            .contains("NOT pretrained")
    );
    assert!(r["metrics"]["ssim"].as_str().unwrap().contains("11x11"));
    // The set the report names is the file written beside it, with the digest it cites.
    let set = avdc_train::eval::set::EvalSet::read(&out.join("eval-set.json")).unwrap();
    assert_eq!(r["eval_set"]["digest"], set.digest());
    assert_eq!(r["n"], 4);
    assert_eq!(r["mse_mean"], r["overall"]["mse_last"]["mean"]);
    let names = [
        "mse_last",
        "mse_frames",
        "psnr_last",
        "psnr_frames",
        "ssim_last",
        "ssim_frames",
    ];
    for m in names {
        let v = &r["overall"][m];
        let mean = v["mean"].as_f64().unwrap_or_else(|| panic!("{m}: {v}"));
        assert!(v["stderr"].as_f64().unwrap() >= 0.0, "{m}: {v}");
        assert_eq!(v["n"], 4);
        match &m[..4] {
            "mse_" => assert!((0.0..=1.0).contains(&mean), "{m}: {v}"),
            "psnr" => assert!(mean > 0.0 && mean.is_finite(), "{m}: {v}"),
            _ => assert!((-1.0..=1.0).contains(&mean), "{m}: {v}"),
        }
    }
    // PSNR is 10·log10(1/MSE) per frame; at the last frame it averages -10·log10 of each clip's MSE, which is
    // at least -10·log10 of the mean MSE (Jensen), so the two are tied.
    let psnr_last = r["overall"]["psnr_last"]["mean"].as_f64().unwrap();
    let mse_last = r["overall"]["mse_last"]["mean"].as_f64().unwrap();
    assert!(
        psnr_last >= -10.0 * mse_last.log10() - 1e-9,
        "{psnr_last} {mse_last}"
    );
    let per_frame = r["per_frame"].as_array().unwrap();
    assert_eq!(per_frame.len(), 3, "one entry per predicted frame");
    assert_eq!(
        per_frame[2]["mse"]["mean"], r["overall"]["mse_last"]["mean"],
        "the last frame's entry is the last-frame MSE"
    );
    let tasks = r["per_task"].as_object().unwrap();
    let n: u64 = tasks.values().map(|t| t["n"].as_u64().unwrap()).sum();
    assert_eq!(n, 4, "per-task counts add up");

    // The Markdown table: a header, one row per task, the overall row.
    let md = std::fs::read_to_string(out.join("step-0000000003.md")).unwrap();
    assert!(
        md.contains("| task | n | last-frame MSE | PSNR (dB) | SSIM |"),
        "{md}"
    );
    for task in tasks.keys() {
        assert!(md.contains(&format!("| {task} | ")), "{task}: {md}");
    }
    assert!(md.contains("| **all** | 4 | "), "{md}");

    // A folder whose set was drawn with another seed is refused rather than mixed.
    let t = expect_code(
        &eval(&out, &["--samples", "4", "--seed", "9"]),
        2,
        "other seed",
    );
    assert!(t.contains("--out") && t.contains("--eval-set"), "{t}");
    // `--help` gives the SSIM definition.
    let o = run("avdc-eval", &args(&["--help"]));
    let h = expect_code(&o, 0, "help");
    assert!(
        h.contains("11x11") && h.contains("sigma 1.5") && h.contains("0.01") && h.contains("0.03"),
        "{h}"
    );
}

fn csv(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("eval-sweep.csv")).unwrap()
}

#[test]
fn sweeps_resume_to_the_csv_of_an_uninterrupted_sweep() {
    let tmp = tempfile::tempdir().unwrap();
    let (part, whole) = (tmp.path().join("part"), tmp.path().join("whole"));
    let sw = |out: &Path, sel: &str| eval(out, &["--samples", "2", "--checkpoints", sel]);
    // A sweep stopped after steps 1 and 3, then continued, ...
    let t = expect_code(&sw(&part, "1,3"), 0, "partial sweep");
    assert!(t.contains("evaluated steps: 1, 3"), "{t}");
    let t = expect_code(&sw(&part, "all"), 0, "continued sweep");
    assert!(
        t.contains("evaluated steps: 2") && t.contains("already in the CSV: 1, 3"),
        "{t}"
    );
    // ... gives the CSV of one uninterrupted sweep.
    expect_code(&sw(&whole, "all"), 0, "whole sweep");
    let c = csv(&whole);
    assert_eq!(csv(&part), c, "resumed sweep differs");
    // A sweep killed (SIGKILL) once its first step's rows are in the CSV, then run again, gives it too.
    let killed = tmp.path().join("killed");
    let a = eval_args(
        &dataset(),
        &killed,
        &["--samples", "2", "--checkpoints", "all"],
    );
    let mut child = cmd("avdc-eval", &a)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    let rows_at_kill = loop {
        let rows = std::fs::read_to_string(killed.join("eval-sweep.csv"))
            .map(|t| t.lines().count().saturating_sub(1))
            .unwrap_or(0);
        if rows >= 6 {
            break rows;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "the sweep ended before its first step's rows were seen"
        );
        assert!(t0.elapsed().as_secs() < 300, "no sweep progress");
        std::thread::sleep(std::time::Duration::from_millis(10));
    };
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        rows_at_kill < 18,
        "the sweep was done ({rows_at_kill} rows) before it could be killed"
    );
    let t = expect_code(&sw(&killed, "all"), 0, "sweep after the kill");
    assert!(t.contains("already in the CSV: 1"), "{t}");
    assert_eq!(csv(&killed), c, "sweep resumed after SIGKILL differs");
    let lines: Vec<&str> = c.lines().collect();
    assert_eq!(lines[0], "step,metric,mean,stderr,n");
    assert_eq!(
        lines.len(),
        1 + 3 * 6,
        "six metrics for each of 3 steps: {c}"
    );
    for (i, l) in lines[1..].iter().enumerate() {
        let f: Vec<&str> = l.split(',').collect();
        assert_eq!(f.len(), 5, "{l}");
        assert_eq!(f[0], (i / 6 + 1).to_string(), "{l}");
        assert!(f[2].parse::<f64>().unwrap().is_finite(), "{l}");
        assert_eq!(f[4], "2", "{l}");
    }
    // The EMA starts averaging after step 2, so the checkpoints differ and so do their rows.
    let mse_at = |step: &str| {
        lines
            .iter()
            .find(|l| l.starts_with(&format!("{step},mse_last,")))
            .unwrap()
            .split(',')
            .nth(2)
            .unwrap()
            .to_string()
    };
    assert_ne!(mse_at("2"), mse_at("3"), "{c}");
    // A rerun evaluates nothing and changes nothing.
    let t = expect_code(&sw(&whole, "all"), 0, "rerun");
    assert!(t.contains("evaluated steps: none"), "{t}");
    assert_eq!(csv(&whole), c);
    // every:N takes the steps that are multiples of N, with the same rows.
    let even = tmp.path().join("even");
    expect_code(&sw(&even, "every:2"), 0, "every:2");
    let want: String = lines[0..1]
        .iter()
        .chain(lines.iter().filter(|l| l.starts_with("2,")))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_eq!(csv(&even), want);
    // One plot per metric family, last frame and mean over frames.
    for fam in ["mse", "psnr", "ssim"] {
        let svg = std::fs::read_to_string(whole.join(format!("eval-sweep-{fam}.svg"))).unwrap();
        assert_eq!(svg.matches("<polyline").count(), 2, "{fam}");
        let png = image::open(whole.join(format!("eval-sweep-{fam}.png"))).unwrap();
        assert!(png.width() > 100 && png.height() > 100);
    }
    // Each step's report is beside the CSV.
    for s in 1..=3 {
        assert_eq!(
            json(&whole.join(format!("step-{s:010}.json")))["step"],
            s,
            "report of step {s}"
        );
    }
    // Other settings into the same folder are refused instead of mixed into the CSV.
    let t = expect_code(
        &eval(
            &whole,
            &[
                "--samples",
                "2",
                "--checkpoints",
                "all",
                "--weights",
                "online",
            ],
        ),
        2,
        "other settings",
    );
    assert!(t.contains("other settings"), "{t}");
    // A listed step the run does not keep is an error naming the kept ones.
    let t = expect_code(&sw(&tmp.path().join("missing"), "7"), 1, "missing step");
    assert!(
        t.contains("no checkpoint at step 7") && t.contains("1, 2, 3"),
        "{t}"
    );
}

/// The pixels of the `w × h` block of `img` whose top-left corner is `(x0, y0)`, row by row.
fn block(img: &image::RgbImage, x0: u32, y0: u32, w: u32, h: u32) -> Vec<u8> {
    let mut v = Vec::new();
    for y in y0..y0 + h {
        for x in x0..x0 + w {
            v.extend_from_slice(&img.get_pixel(x, y).0);
        }
    }
    v
}

#[test]
fn sample_grids_hold_one_distinct_recorded_draw_per_row() {
    let tmp = tempfile::tempdir().unwrap();
    // Ground truth: four frames of a held-out video, as avdc-data export writes them.
    let frames = tmp.path().join("frames");
    let mut a = args(&["export"]);
    a.extend([
        p(&dataset()),
        "--video".into(),
        "3".into(),
        "--out".into(),
        p(&frames),
    ]);
    expect_code(&run("avdc-data", &a), 0, "export");
    let truth = tmp.path().join("truth");
    std::fs::create_dir_all(&truth).unwrap();
    for f in ["00000.png", "00008.png", "00016.png", "00023.png"] {
        std::fs::copy(frames.join(f), truth.join(f)).unwrap();
    }
    let sample = |out: &Path, seed: &str, extra: &[&str]| {
        let mut a = args(&["--run"]);
        a.extend([
            p(&trained_run()),
            "--image".into(),
            p(&frames.join("00000.png")),
            "--out".into(),
            p(out),
        ]);
        a.extend(args(&[
            "--text",
            "button press",
            "--steps",
            "2",
            "--seed",
            seed,
        ]));
        a.extend(args(extra));
        run("avdc-sample", &a)
    };
    let grid = tmp.path().join("grid.png");
    let t = expect_code(
        &sample(&grid, "10", &["--n", "3", "--truth", &p(&truth)]),
        0,
        "grid",
    );
    assert!(t.contains("seeds 10, 11, 12"), "{t}");
    // 16×16 frames scaled 16× (256 px), 2-px gaps: 4 columns (T = 4), 4 rows (truth + 3 draws).
    let img = image::open(&grid).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (4 * 256 + 3 * 2, 4 * 256 + 3 * 2));
    let cell = |r: u32, c: u32| block(&img, c * 258, r * 258, 256, 256);
    // Every draw starts from the first frame the truth row starts from.
    for r in 1..4 {
        assert_eq!(cell(r, 0), cell(0, 0), "row {r}: first frame");
    }
    // Each draw is a different draw: no two rows' predicted frames are equal, nor equal to the truth.
    for c in 1..4 {
        for r in 0..4 {
            for q in r + 1..4 {
                assert_ne!(cell(r, c), cell(q, c), "rows {r} and {q}, frame {c}");
            }
        }
    }
    // The GIF animates the whole grid: T frames of the stacked rows.
    let decoder = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(
        std::fs::File::open(tmp.path().join("grid.gif")).unwrap(),
    ))
    .unwrap();
    let gif = image::AnimationDecoder::into_frames(decoder)
        .collect_frames()
        .unwrap();
    assert_eq!(gif.len(), 4);
    assert_eq!(gif[0].buffer().dimensions(), (256, 4 * 256 + 3 * 2));
    // The record names each row and seed.
    let rec = json(&tmp.path().join("grid.json"));
    assert_eq!(
        rec["rows"],
        serde_json::json!(["truth", "sample", "sample", "sample"])
    );
    assert_eq!(rec["seeds"], serde_json::json!([10, 11, 12]));
    assert_eq!(rec["step"], 3);
    // Row i is the draw `--n 1 --seed <seed + i>` gives on its own.
    let one = tmp.path().join("one.gif");
    expect_code(&sample(&one, "11", &[]), 0, "single draw");
    let single = image::open(one.with_extension("png")).unwrap().to_rgb8();
    assert_eq!(single.height(), 256);
    for c in 0..4 {
        assert_eq!(
            block(&single, c * 258, 0, 256, 256),
            cell(2, c),
            "frame {c} of the seed-11 row"
        );
    }
    // --n 0 and a truth of the wrong length are refused.
    let t = expect_code(
        &sample(&tmp.path().join("z.png"), "10", &["--n", "0"]),
        2,
        "--n 0",
    );
    assert!(t.contains("--n"), "{t}");
    let t = expect_code(
        &sample(&tmp.path().join("w.png"), "10", &["--truth", &p(&frames)]),
        1,
        "long truth",
    );
    assert!(t.contains("24 frames"), "{t}");
}
