//! End to end through the ingest pipeline: human videos + captions → shards → LeRobot v3.0 → shards again, and
//! the LeRobot v2.1 sample (1 episode present of 100) → a dataset with 1 video and 99 rejects in its manifest.
// Needs the `ffmpeg`/`ffprobe` programs (Debian: `apt-get install ffmpeg`); `.ci/run` installs them and turns
// the `ffmpeg` feature on. Without the feature these tests are not compiled (never silently skipped).
#![cfg(feature = "ffmpeg")]

use crate::videos_support;

use avdc_datasets::shard::Dataset;
use avdc_ingest::lerobot::export::export_lerobot;
use avdc_ingest::pipeline::{IngestConfig, ingest};
use videos_support::*;

#[test]
fn human_videos_to_shards_to_lerobot_and_back() {
    require_ffmpeg();
    let dir = tempfile::tempdir().unwrap();
    let vids = dir.path().join("human");
    write_counter_video(&vids.join("a.mp4"), 64, 48, 8, 10, H264);
    write_counter_video(&vids.join("b.webm"), 64, 48, 6, 10, VP9);
    let caps = dir.path().join("captions.jsonl");
    std::fs::write(
        &caps,
        "{\"path\":\"a.mp4\",\"caption\":\"put the banana in the bowl\"}\n{\"path\":\"b.webm\",\"caption\":\"pick up the orange\"}\n",
    )
    .unwrap();
    let mut cfg = IngestConfig::new(vec![vids.clone()], dir.path().join("ds"));
    cfg.format = Some(avdc_ingest::registry::Format::Videos);
    cfg.reader.captions = Some(caps);
    let report = ingest(&cfg).unwrap();
    assert!(!report.has_rejects(), "{:?}", report.manifest.rejects);
    let ds = Dataset::open(&dir.path().join("ds")).unwrap();
    assert_eq!(ds.len(), 2);
    let tasks: Vec<&str> = ds.metas().iter().map(|m| m.task.as_str()).collect();
    assert_eq!(tasks, ["put the banana in the bowl", "pick up the orange"]);
    assert_eq!(ds.metas()[0].num_frames, 8);

    let lr = dir.path().join("lerobot");
    export_lerobot(&dir.path().join("ds"), &lr).unwrap();
    let mut cfg = IngestConfig::new(vec![lr], dir.path().join("ds2"));
    cfg.format = Some(avdc_ingest::registry::Format::Lerobot);
    let report = ingest(&cfg).unwrap();
    assert!(!report.has_rejects(), "{:?}", report.manifest.rejects);
    let ds2 = Dataset::open(&dir.path().join("ds2")).unwrap();
    assert_eq!(ds2.len(), 2);
    for i in 0..2 {
        let (a, b) = (&ds.metas()[i], &ds2.metas()[i]);
        assert_eq!(
            (a.task.as_str(), a.num_frames, a.width, a.height),
            (b.task.as_str(), b.num_frames, b.width, b.height)
        );
        for t in 0..a.num_frames as usize {
            let (x, y) = (
                ds.decode_frame(i, t).unwrap(),
                ds2.decode_frame(i, t).unwrap(),
            );
            let mad = x
                .as_raw()
                .iter()
                .zip(y.as_raw())
                .map(|(p, q)| (*p as f64 - *q as f64).abs())
                .sum::<f64>()
                / x.as_raw().len() as f64;
            assert!(mad < 3.0, "video {i} frame {t}: mean abs diff {mad}");
        }
    }
}

#[test]
fn lerobot_sample_through_the_pipeline_lists_99_rejects() {
    require_ffmpeg();
    let root = shared_data().join("lerobot-v21-sample");
    assert!(
        root.join("meta/info.json").is_file(),
        "fixture missing: {}",
        root.join("meta/info.json").display()
    );
    let dir = tempfile::tempdir().unwrap();
    let cfg = IngestConfig::new(vec![root], dir.path().join("ds"));
    let report = ingest(&cfg).unwrap();
    assert_eq!(report.manifest.rejects.len(), 99);
    let ds = Dataset::open(&dir.path().join("ds")).unwrap();
    assert_eq!(ds.len(), 1);
    let m = &ds.metas()[0];
    assert_eq!((m.num_frames, m.width, m.height), (221, 640, 480));
    assert_eq!(m.task, "Pick up the yellow bottle on the table.");
    assert_eq!(m.source, "lerobot");
}
