//! End-to-end tests of `avdc-eval`, `avdc-sample`, `avdc-ablate first-frame` and `avdc-demo` as processes
//! on the bundled Meta-World videos ingested by the real `avdc-ingest` and a tiny `--set` variant of
//! `configs/tiny-cpu.toml` (16×16, T = 4). Outputs are checked for content: JSON keys and ranges, determinism,
//! GIF frame counts and sizes, the ablation's CSV rows, PNG colours and SVG polylines, and that the demo learns.

use crate::train_support;

use std::path::Path;

use train_support::*;

fn small_with_data(extra: &[&str]) -> Vec<String> {
    let mut sets = small_sets();
    sets.push(format!("data.path={}", dataset().display()));
    sets.extend(extra.iter().map(|s| s.to_string()));
    set_args(&sets)
}

/// A first frame of the demo data's size (320×240), a colour gradient.
fn write_frame(path: &Path) {
    let img = image::RgbImage::from_fn(320, 240, |x, y| {
        image::Rgb([(x % 256) as u8, (y % 256) as u8, 128])
    });
    img.save(path).unwrap();
}

#[test]
fn eval_json_is_deterministic_and_sample_writes_gif_and_png() {
    let tmp = tempfile::tempdir().unwrap();
    let r = tmp.path().join("run");
    let mut a = args(&["--config"]);
    a.extend([p(&tiny_preset()), "--run".into(), p(&r)]);
    a.extend(small_with_data(&["train.steps=2"]));
    expect_code(&run("avdc-train", &a), 0, "train");

    let eval = |seed: &str| eval_json(&r, &["--seed", seed], "eval");
    let j = eval("0");
    let mse = j["mse_mean"].as_f64().expect("mse_mean");
    assert!((0.0..=1.0).contains(&mse), "{j}");
    let se = j["mse_stderr"].as_f64().expect("mse_stderr");
    assert!(se >= 0.0 && se.is_finite(), "{j}");
    assert_eq!(j["n"].as_u64(), Some(2), "{j}");
    let tasks = j["per_task"].as_object().expect("per_task");
    assert!(!tasks.is_empty(), "{j}");
    for (task, v) in tasks {
        let m = v["mse_last"]["mean"]
            .as_f64()
            .unwrap_or_else(|| panic!("per_task.{task}: {v}"));
        assert!((0.0..=1.0).contains(&m), "{task}: {v}");
    }
    let j2 = eval("0");
    assert_eq!(j["mse_mean"], j2["mse_mean"], "same seed, different MSE");
    assert_eq!(
        j["per_task"], j2["per_task"],
        "same seed, different per-task MSE"
    );

    // avdc-sample: one video from a first frame and a text, as GIF and PNG strip.
    let frame = tmp.path().join("first.png");
    write_frame(&frame);
    let gif = tmp.path().join("video.gif");
    let mut a = args(&["--run"]);
    a.extend([p(&r), "--image".into(), p(&frame), "--out".into(), p(&gif)]);
    a.extend(args(&["--text", "door open", "--steps", "2"]));
    expect_code(&run("avdc-sample", &a), 0, "sample");
    let decoder = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(
        std::fs::File::open(&gif).unwrap(),
    ))
    .unwrap();
    let frames = image::AnimationDecoder::into_frames(decoder)
        .collect_frames()
        .unwrap();
    // T = 4: the first frame + 3 predicted ones; avdc-sample upscales 16×16 by 256 / 16 = 16 (sample.rs).
    assert_eq!(frames.len(), 4, "GIF frames");
    for f in &frames {
        assert_eq!(f.buffer().dimensions(), (256, 256), "GIF frame size");
    }
    // Values out of range are usage errors (exit 2) naming the flag and the valid range, and write nothing.
    let bad_gif = tmp.path().join("bad.gif");
    for (flag, value, range) in [
        ("--guidance", "NaN", "finite number"),
        ("--guidance", "inf", "finite number"),
        ("--steps", "101", "1..=100"),
        ("--steps", "0", "1 or more"),
        ("--steps", "ddim", "ddpm"),
    ] {
        let mut a = args(&["--run"]);
        a.extend([
            p(&r),
            "--image".into(),
            p(&frame),
            "--out".into(),
            p(&bad_gif),
        ]);
        a.extend(args(&["--text", "door open", flag, value]));
        let t = expect_code(
            &run("avdc-sample", &a),
            2,
            &format!("sample {flag} {value}"),
        );
        assert!(t.contains(flag) && t.contains(range), "{flag} {value}: {t}");
        assert!(!bad_gif.exists() && !bad_gif.with_extension("png").exists());
    }
    for (flag, value, range) in [
        ("--batch", "0", "1 or more"),
        ("--guidance", "NaN", "finite number"),
        ("--steps", "ddim:500", "1..=100"),
        ("--steps", "500", "1..=100"),
    ] {
        let mut a = args(&["--run"]);
        a.extend([p(&r), "--data".into(), p(&dataset())]);
        a.extend(args(&["--samples", "1", flag, value]));
        let t = expect_code(&run("avdc-eval", &a), 2, &format!("eval {flag} {value}"));
        assert!(t.contains(flag) && t.contains(range), "{flag} {value}: {t}");
    }

    let strip = image::open(gif.with_extension("png")).unwrap().to_rgb8();
    // The strip is the 4 frames side by side with thin separators.
    assert_eq!(strip.height(), 256, "strip {:?}", strip.dimensions());
    assert!(
        (4 * 256..5 * 256).contains(&strip.width()),
        "strip {:?}",
        strip.dimensions()
    );
}

fn read_results(dir: &Path) -> Vec<Vec<String>> {
    let t = std::fs::read_to_string(dir.join("results.csv")).unwrap();
    let mut lines = t.lines();
    assert_eq!(
        lines.next(),
        Some("arm,step,mse_mean,mse_stderr,n,psnr_mean,psnr_stderr,ssim_mean,ssim_stderr")
    );
    lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect()
}

fn file_bytes_under(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let e = e.unwrap();
            let path = e.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.file_name().is_some_and(|n| n != "lock") {
                out.push((p(&path), std::fs::read(&path).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn ablate_first_frame_writes_results_plots_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let ablate_args = |out: &Path, extra: &[&str]| {
        let mut a = args(&["first-frame", "--config"]);
        a.extend([
            p(&tiny_preset()),
            "--data".into(),
            p(&dataset()),
            "--out".into(),
            p(out),
        ]);
        a.extend(args(&[
            "--steps",
            "2",
            "--eval-every",
            "1",
            "--eval-samples",
            "2",
            "--eval-steps",
            "2",
        ]));
        a.extend(small_with_data(&[]));
        a.extend(args(extra));
        a
    };
    let ablate = |out: &Path, extra: &[&str]| run("avdc-ablate", &ablate_args(out, extra));
    // An --arm-set for an arm the ablation does not have is a usage error, before anything is written.
    let typo = tmp.path().join("typo");
    let t = expect_code(
        &ablate(&typo, &["--arm-set", "cat_x:train.optimizer.lr=0.001"]),
        2,
        "unknown arm",
    );
    assert!(t.contains("cat_x") && t.contains("cat_c, cat_t"), "{t}");
    assert!(!typo.exists(), "nothing is created for a usage error");

    let out = tmp.path().join("abl");
    let t = expect_code(&ablate(&out, &[]), 0, "ablate");
    assert!(t.contains("finished"), "{t}");
    let rows = read_results(&out);
    let mut keys: Vec<(String, String)> =
        rows.iter().map(|r| (r[0].clone(), r[1].clone())).collect();
    keys.sort();
    let want: Vec<(String, String)> = ["cat_c", "cat_t"]
        .iter()
        .flat_map(|a| {
            ["1", "2"]
                .iter()
                .map(move |s| (a.to_string(), s.to_string()))
        })
        .collect();
    assert_eq!(keys, want, "rows: {rows:?}");
    for r in &rows {
        assert_eq!(r.len(), 9, "{r:?}");
        let m: f64 = r[2].parse().unwrap();
        let se: f64 = r[3].parse().unwrap();
        assert!((0.0..=1.0).contains(&m) && se >= 0.0, "{r:?}");
        assert_eq!(r[4], "2", "{r:?}");
        // PSNR of an MSE in (0, 1] is positive; SSIM lies in [-1, 1].
        let psnr: f64 = r[5].parse().unwrap();
        let ssim: f64 = r[7].parse().unwrap();
        assert!(psnr > 0.0 && psnr.is_finite(), "{r:?}");
        assert!((-1.0..=1.0).contains(&ssim), "{r:?}");
        assert!(r[6].parse::<f64>().unwrap() >= 0.0 && r[8].parse::<f64>().unwrap() >= 0.0);
    }
    // The printed table has the same columns.
    assert!(t.contains("psnr") && t.contains("ssim"), "{t}");
    // Each arm is an ordinary run folder with the other conditioning.
    for (arm, cond) in [("cat_c", "cat_c"), ("cat_t", "cat_t")] {
        let cfg = std::fs::read_to_string(out.join(arm).join("config.toml")).unwrap();
        assert!(
            cfg.contains(&format!("conditioning = \"{cond}\"")),
            "{arm}: {cfg}"
        );
        assert_eq!(latest_step(&out.join(arm)), 2);
    }
    // plot.png: a real PNG holding both series' colours (the two most frequent non-grey colours differ).
    let png = image::open(out.join("plot.png"))
        .expect("plot.png decodes")
        .to_rgb8();
    let mut counts = std::collections::HashMap::new();
    for px in png.pixels() {
        let [r, g, b] = px.0;
        let grey = r.abs_diff(g) < 24 && g.abs_diff(b) < 24 && r.abs_diff(b) < 24;
        if !grey {
            *counts.entry((r / 32, g / 32, b / 32)).or_insert(0usize) += 1;
        }
    }
    let mut by = counts.into_iter().collect::<Vec<_>>();
    by.sort_by_key(|(_, n)| std::cmp::Reverse(*n));
    assert!(
        by.len() >= 2 && by[1].1 >= 20,
        "plot.png lacks two coloured series: {:?}",
        &by[..by.len().min(4)]
    );
    let svg = std::fs::read_to_string(out.join("plot.svg")).unwrap();
    assert!(
        svg.starts_with("<?xml") || svg.starts_with("<svg"),
        "plot.svg"
    );
    assert_eq!(svg.matches("<polyline").count(), 2, "plot.svg polylines");
    assert!(svg.contains("cat_c") && svg.contains("cat_t"), "legend");

    // Re-running a finished ablation only redraws: run folders byte-identical, same results.
    let before = file_bytes_under(&out.join("cat_c"));
    let before_t = file_bytes_under(&out.join("cat_t"));
    expect_code(&ablate(&out, &[]), 0, "re-run");
    assert!(
        file_bytes_under(&out.join("cat_c")) == before,
        "re-run changed cat_c"
    );
    assert!(
        file_bytes_under(&out.join("cat_t")) == before_t,
        "re-run changed cat_t"
    );
    assert_eq!(read_results(&out), rows);

    // A --time-budget interruption, then a re-run, completes it with the same numbers.
    let out2 = tmp.path().join("abl-budget");
    let t = expect_code(&ablate(&out2, &["--time-budget", "1s"]), 0, "budgeted");
    assert!(t.contains("stopped early"), "{t}");
    let t = expect_code(&ablate(&out2, &[]), 0, "continued");
    assert!(t.contains("finished"), "{t}");
    assert_eq!(
        read_results(&out2),
        rows,
        "interrupted ablation differs from the uninterrupted one"
    );

    // As a job array: one arm per job (--arm, or the index a Slurm array gives), then `collect`. The same
    // numbers as the arms run one after the other.
    let jobs = tmp.path().join("abl-jobs");
    let t = expect_code(&ablate(&jobs, &["--arm", "cat_t"]), 0, "arm cat_t");
    assert!(t.contains("no evaluation yet for arm(s): cat_c"), "{t}");
    assert!(
        !jobs.join("lock").exists(),
        "one arm does not lock the ablation folder"
    );
    let o = cmd("avdc-ablate", &ablate_args(&jobs, &[]))
        .env("SLURM_ARRAY_TASK_ID", "0")
        .output()
        .unwrap();
    expect_code(&o, 0, "SLURM_ARRAY_TASK_ID=0 (cat_c)");
    let t = expect_code(
        &run("avdc-ablate", &args(&["collect", &p(&jobs)])),
        0,
        "collect",
    );
    assert!(!t.contains("no evaluation yet"), "{t}");
    assert_eq!(
        read_results(&jobs),
        rows,
        "job array differs from one process"
    );
    // An arm the ablation does not have, by name or by array index, is a usage error.
    let t = expect_code(&ablate(&jobs, &["--arm", "clip"]), 2, "--arm clip");
    assert!(t.contains("cat_c, cat_t"), "{t}");
    let o = cmd("avdc-ablate", &ablate_args(&jobs, &[]))
        .env("SLURM_ARRAY_TASK_ID", "2")
        .output()
        .unwrap();
    let t = expect_code(&o, 2, "SLURM_ARRAY_TASK_ID=2");
    assert!(t.contains("SLURM_ARRAY_TASK_ID"), "{t}");
    let t = expect_code(
        &run(
            "avdc-ablate",
            &args(&["collect", &p(&tmp.path().join("typo2"))]),
        ),
        2,
        "collect of nothing",
    );
    assert!(t.contains("no arm folder"), "{t}");
}

#[test]
fn demo_learns() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let mut a = args(&["--out"]);
    a.push(p(&out));
    a.extend(args(&[
        "--steps",
        "30",
        "--eval-samples",
        "4",
        "--train-time",
        "4m",
    ]));
    let mut sets = small_sets();
    // The demo keeps the preset's EMA and checkpoint interval; only the sizes shrink.
    sets.retain(|s| {
        !s.starts_with("train.batch_size")
            && !s.starts_with("train.ema")
            && !s.starts_with("train.save_every")
    });
    sets.push("train.batch_size=4".into());
    a.extend(set_args(&sets));
    let o = run("avdc-demo", &a);
    let t = expect_code(&o, 0, "demo");
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    let (u, tr) = (
        s["mse_untrained"].as_f64().unwrap(),
        s["mse_trained"].as_f64().unwrap(),
    );
    assert!(u.is_finite() && tr.is_finite() && tr >= 0.0, "{s}");
    assert!(
        tr < 0.8 * u,
        "no learning: untrained {u}, trained {tr}\n{t}"
    );
    assert_eq!(s["steps"].as_u64(), Some(30), "{s}");
    let files = s["files"].as_array().expect("files");
    assert!(!files.is_empty());
    for f in files {
        let f = Path::new(f.as_str().unwrap());
        assert!(f.exists(), "listed file missing: {}", f.display());
        assert!(t.contains(&p(f)), "not printed: {}", f.display());
    }
}
