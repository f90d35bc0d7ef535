//! The evaluation's scores (`avdc_train::eval::metrics`) on the scikit-image reference pairs of
//! `testdata/quality/reference.json`, laid out as the model lays out videos: each clip's per-frame MSE, PSNR
//! and SSIM must be the reference values, `_last` the last frame's and `_frames` their mean; and the
//! aggregates' conventions: standard error, `inf` PSNR written as `"inf"` and read back, undefined values
//! written as `null`, per-task grouping and per-frame positions, and the sweep's checkpoint selections.
//!
//! Why here and not only in `quality`: the evaluation slices frame-major `[3F, H, W]` buffers, clips
//! predictions and averages over frames and clips; a wrong slice would still pass the single-frame tests.

use avdc_train::eval::metrics::{ClipScores, MeanErr, Metric, Scores};
use avdc_train::eval::sweep::Selection;

struct Pair {
    name: String,
    h: usize,
    w: usize,
    a: Vec<f32>,
    b: Vec<f32>,
    mse: f64,
    psnr: f64,
    ssim: f64,
}

/// The reference pairs as planar `[3, H, W]` f32 frames on [0, 1].
fn pairs() -> Vec<Pair> {
    let path = avdc_testdata::repo_root().join("testdata/quality/reference.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    doc["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let (h, w) = (
                c["height"].as_u64().unwrap() as usize,
                c["width"].as_u64().unwrap() as usize,
            );
            let planar = |key: &str| {
                let v: Vec<f64> = c[key]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect();
                let mut out = vec![0f32; 3 * h * w];
                for y in 0..h {
                    for x in 0..w {
                        for ch in 0..3 {
                            out[ch * h * w + y * w + x] = (v[(y * w + x) * 3 + ch] / 255.0) as f32;
                        }
                    }
                }
                out
            };
            Pair {
                name: c["name"].as_str().unwrap().to_string(),
                h,
                w,
                a: planar("a"),
                b: planar("b"),
                mse: c["mse"].as_f64().unwrap(),
                psnr: match c["psnr"].as_str() {
                    Some("inf") => f64::INFINITY,
                    _ => c["psnr"].as_f64().unwrap(),
                },
                ssim: c["ssim"].as_f64().unwrap(),
            }
        })
        .collect()
}

fn close(got: f64, want: f64, tol: f64) -> bool {
    (got.is_infinite() && got == want) || (got - want).abs() <= tol
}

#[test]
fn clip_scores_are_the_reference_values_frame_by_frame() {
    let all = pairs();
    // Clips of two frames built from two reference pairs of the same size: frame 1 = pair i, frame 2 = pair j.
    let mut checked = 0;
    for i in &all {
        for j in all.iter().filter(|j| (j.h, j.w) == (i.h, i.w)) {
            let pred = [i.a.clone(), j.a.clone()].concat();
            let truth = [i.b.clone(), j.b.clone()].concat();
            let s = ClipScores::of("t", &pred, &truth, 2, i.h, i.w).unwrap();
            let what = format!("{} then {}", i.name, j.name);
            for (k, p) in [i, j].iter().enumerate() {
                assert!(
                    close(s.mse[k], p.mse, 1e-6 * p.mse.max(1e-12)),
                    "{what}: mse {k}"
                );
                assert!(close(s.psnr[k], p.psnr, 1e-5), "{what}: psnr {k}");
                assert!(close(s.ssim[k], p.ssim, 1e-6), "{what}: ssim {k}");
            }
            assert_eq!(s.get(Metric::MseLast), s.mse[1], "{what}");
            assert_eq!(s.get(Metric::SsimLast), s.ssim[1], "{what}");
            assert!(
                close(s.get(Metric::MseFrames), (j.mse + i.mse) / 2.0, 1e-6),
                "{what}"
            );
            assert!(
                close(s.get(Metric::PsnrFrames), (i.psnr + j.psnr) / 2.0, 1e-5),
                "{what}"
            );
            checked += 1;
        }
    }
    assert!(checked >= 5, "only {checked} clips");
}

#[test]
fn predictions_are_clipped_and_identical_frames_give_inf_and_one() {
    let p = pairs().into_iter().find(|p| p.name == "identical").unwrap();
    let s = ClipScores::of("t", &p.a, &p.b, 1, p.h, p.w).unwrap();
    assert_eq!(s.psnr[0], f64::INFINITY);
    assert!((s.ssim[0] - 1.0).abs() < 1e-12);
    // A prediction above 1 scores like 1: against a truth of 1, MSE 0.
    let ones = vec![1f32; 3 * 16 * 16];
    let over = vec![1.5f32; 3 * 16 * 16];
    let s = ClipScores::of("t", &over, &ones, 1, 16, 16).unwrap();
    assert_eq!(s.mse[0], 0.0);
    // Frames smaller than the SSIM window have no SSIM (NaN, reported as null), but MSE and PSNR.
    let small = vec![0.5f32; 3 * 8 * 8];
    let s = ClipScores::of("t", &small, &vec![0.25f32; 3 * 8 * 8], 1, 8, 8).unwrap();
    assert!(s.ssim[0].is_nan());
    assert!((s.mse[0] - 0.0625).abs() < 1e-9);
    // Buffers that are not `frames` frames of 3×H×W are an error.
    assert!(ClipScores::of("t", &small, &small, 2, 8, 8).is_err());
}

#[test]
fn aggregates_group_by_task_and_frame_and_write_inf_as_a_string() {
    let p = pairs();
    let identical = p.iter().find(|p| p.name == "identical").unwrap();
    let random = p.iter().find(|p| p.name == "random 16x16").unwrap();
    let clip = |task: &str, a: &Pair, b: &Pair| {
        ClipScores::of(
            task,
            &[a.a.clone(), b.a.clone()].concat(),
            &[a.b.clone(), b.b.clone()].concat(),
            2,
            16,
            16,
        )
        .unwrap()
    };
    let clips = vec![
        clip("door open", random, random),
        clip("door open", random, identical),
        clip("drawer close", identical, random),
    ];
    let s = Scores::of(&clips);
    assert_eq!(s.overall.n, 3);
    assert_eq!(s.per_task["door open"].n, 2);
    assert_eq!(s.per_task["drawer close"].n, 1);
    // Last-frame PSNR: one clip's last frame is identical, so the mean is inf and its standard error undefined.
    assert_eq!(s.overall.psnr_last.mean, f64::INFINITY);
    assert!(s.overall.psnr_last.stderr.is_nan());
    // The drawer clip is alone: standard error 0; its last frame is the random pair.
    let d = &s.per_task["drawer close"];
    assert_eq!(d.mse_last.stderr, 0.0);
    assert!(close(d.mse_last.mean, random.mse, 1e-6 * random.mse));
    // Per frame: position 1 is every clip's first frame.
    assert_eq!(s.per_frame.len(), 2);
    assert_eq!(s.per_frame[0].frame, 1);
    let first: Vec<f64> = clips.iter().map(|c| c.mse[0]).collect();
    assert_eq!(s.per_frame[0].mse, MeanErr::of(&first));
    // JSON: inf is the string "inf", undefined is null; both read back.
    let v = serde_json::to_value(s.overall.psnr_last).unwrap();
    assert_eq!(v["mean"], "inf");
    assert!(v["stderr"].is_null());
    let back: MeanErr = serde_json::from_value(v).unwrap();
    assert_eq!(back.mean, f64::INFINITY);
    assert!(back.stderr.is_nan());
    let finite = serde_json::to_value(s.overall.mse_last).unwrap();
    assert!(finite["mean"].is_f64());
    let back: MeanErr = serde_json::from_value(finite).unwrap();
    assert_eq!(back.mean, s.overall.mse_last.mean);
    assert_eq!(back.n, 3);
}

#[test]
fn mean_and_standard_error() {
    // 1, 2, 3: mean 2, sample std 1, standard error 1/√3.
    let m = MeanErr::of(&[1.0, 2.0, 3.0]);
    assert_eq!(m.mean, 2.0);
    assert!((m.stderr - 1.0 / 3f64.sqrt()).abs() < 1e-12);
    assert_eq!(m.n, 3);
    assert_eq!(MeanErr::of(&[5.0]).stderr, 0.0);
    let none = MeanErr::of(&[]);
    assert!(none.mean.is_nan() && none.n == 0);
    assert_eq!(
        serde_json::to_string(&none).unwrap(),
        r#"{"mean":null,"stderr":null,"n":0}"#
    );
}

#[test]
fn checkpoint_selections_parse() {
    assert_eq!(Selection::parse("all"), Ok(Selection::All));
    assert_eq!(Selection::parse("every:500"), Ok(Selection::Every(500)));
    assert_eq!(
        Selection::parse("300, 100,200,100"),
        Ok(Selection::Steps(vec![100, 200, 300]))
    );
    for bad in ["every:0", "every:x", "", "1,,2", "latest"] {
        assert!(Selection::parse(bad).is_err(), "{bad:?}");
    }
    assert_eq!(
        Metric::ALL.map(Metric::name),
        [
            "mse_last",
            "mse_frames",
            "psnr_last",
            "psnr_frames",
            "ssim_last",
            "ssim_frames"
        ]
    );
    assert_eq!(Metric::from_name("ssim_frames"), Some(Metric::SsimFrames));
}
