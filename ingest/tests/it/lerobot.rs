//! LeRobot import (the real v2.1 sample in `$AVDC_SHARED_DATA/lerobot-v21-sample`) and the v3.0 export round
//! trip (videos → shards → `export_lerobot` → `lerobot` reader → the same videos).
// Needs the `ffmpeg`/`ffprobe` programs (Debian: `apt-get install ffmpeg`); `.ci/run` installs them and turns
// the `ffmpeg` feature on. Without the feature these tests are not compiled (never silently skipped).
#![cfg(feature = "ffmpeg")]

use crate::videos_support;

use std::path::Path;

use avdc_datasets::TextSource;
use avdc_ingest::lerobot::LerobotReader;
use avdc_ingest::lerobot::export::{ExportOptions, export_lerobot, export_lerobot_with};
use avdc_ingest::lerobot::table::{column, ints, read_columns, strings};
use avdc_ingest::source::SourceReader;
use avdc_ingest::video::encode::Encoder;
use avdc_ingest::videos::{VideoReaderConfig, VideosReader};
use videos_support::*;

#[test]
fn v21_sample_ingests_its_one_present_episode_and_rejects_99() {
    require_ffmpeg();
    let root = shared_data().join("lerobot-v21-sample");
    assert!(
        root.join("meta/info.json").is_file(),
        "fixture missing: {}",
        root.join("meta/info.json").display()
    );
    let r = LerobotReader::new(VideoReaderConfig::default()).unwrap();
    assert!(r.detect(&root));
    let (units, rejects) = r.discover(&root);
    assert_eq!(units.len(), 1);
    assert_eq!(units[0].key, "episode_000029");
    assert_eq!(rejects.len(), 99);
    assert!(
        rejects[0]
            .reason
            .contains("data/chunk-000/episode_000000.parquet"),
        "{}",
        rejects[0].reason
    );
    let l = r.load(&units[0]);
    assert!(l.rejects.is_empty(), "{:?}", l.rejects);
    assert!(l.warnings.is_empty(), "{:?}", l.warnings);
    assert_eq!(l.videos.len(), 1);
    let v = &l.videos[0];
    assert_eq!(v.frames.len(), 221);
    assert_eq!((rgb(&v.frames[0]).0, rgb(&v.frames[220]).1), (640, 480));
    assert_eq!(v.task, "Pick up the yellow bottle on the table.");
    assert_eq!(v.text_source, TextSource::Tasks);
    assert_eq!(v.camera, "observation.images.cam_high");
    assert_eq!(v.episode_id, "episode_000029");
    assert_eq!(v.fps, Some(30.0));
    assert_eq!(
        v.source_path,
        "videos/chunk-000/observation.images.cam_high/episode_000029.mp4"
    );
    let states = v.states.as_ref().unwrap();
    let actions = v.actions.as_ref().unwrap();
    assert_eq!((states.len(), states[0].len()), (221, 26));
    assert_eq!((actions.len(), actions[0].len()), (221, 26));
    assert_eq!(v.extra.as_ref().unwrap()["codec"], "av1");
}

/// Mean absolute pixel difference of two RGB8 frames.
fn mad(a: &[u8], b: &[u8]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).abs())
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn v30_export_round_trips() {
    require_ffmpeg();
    let dir = tempfile::tempdir().unwrap();
    // Three "human" videos of one size; the 64x48 ones get libx264 (SVT-AV1 needs sides >= 64), the test
    // below with 64x64 gets AV1.
    let src = dir.path().join("src");
    write_counter_video(&src.join("pick_apple/a.mp4"), 64, 48, 7, 10, H264);
    write_counter_video(&src.join("pick_apple/b.mp4"), 64, 48, 5, 10, H264);
    write_counter_video(&src.join("wipe_table/c.webm"), 64, 48, 9, 10, VP9);
    let reader = VideosReader::new(VideoReaderConfig::default()).unwrap();
    let mut records = load_all(&reader, &src).videos;
    assert_eq!(records.len(), 3);
    // Give one video states/actions to check that they are exported only when every episode has them.
    records[0].states = Some((0..7).map(|i| vec![i as f32, 0.5]).collect());
    let ds = write_dataset(&dir.path().join("ds"), &records);

    let out = dir.path().join("lerobot");
    let report = export_lerobot(&ds, &out).unwrap();
    assert_eq!((report.episodes, report.frames, report.tasks), (3, 21, 2));
    assert_eq!(report.cameras, ["observation.images.video"]);
    assert_eq!(report.warnings.len(), 1, "{:?}", report.warnings);
    assert!(!dir.path().join("lerobot.partial").exists());
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta/info.json")).unwrap())
            .unwrap();
    assert_eq!(info["codebase_version"], "v3.0");
    assert_eq!(info["total_frames"], 21);
    assert_eq!(
        info["features"]["observation.images.video"]["shape"],
        serde_json::json!([48, 64, 3])
    );
    assert_eq!(
        info["features"]["observation.images.video"]["info"]["video.codec"],
        "h264"
    );
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta/stats.json")).unwrap())
            .unwrap();
    assert_eq!(stats["index"]["max"][0], 20.0);
    assert_eq!(stats["observation.images.video"]["count"][0], 21);
    // Data parquet: global index 0..21, episode_index per row.
    let b = read_columns(
        &out.join("data/chunk-000/file-000.parquet"),
        &|_| true,
        None,
    )
    .unwrap();
    assert_eq!(
        ints(&column(&b, "index").unwrap(), "index").unwrap(),
        (0..21).collect::<Vec<i64>>()
    );
    let tb = read_columns(&out.join("meta/tasks.parquet"), &|_| true, None).unwrap();
    let tasks: Vec<String> = strings(&column(&tb, "task").unwrap(), "task")
        .unwrap()
        .into_iter()
        .flatten()
        .collect();
    assert_eq!(tasks, ["pick apple", "wipe table"]);

    // Re-import: same videos.
    let lr = LerobotReader::new(VideoReaderConfig::default()).unwrap();
    assert!(lr.detect(&out));
    let back = load_all(&lr, &out);
    assert!(back.rejects.is_empty(), "{:?}", back.rejects);
    assert!(back.warnings.is_empty(), "{:?}", back.warnings);
    assert_eq!(back.videos.len(), 3);
    for (orig, got) in records.iter().zip(&back.videos) {
        assert_eq!(got.frames.len(), orig.frames.len(), "{}", orig.video_id);
        assert_eq!(got.task, orig.task);
        assert_eq!(got.fps, Some(10.0));
        assert_eq!(got.camera, "observation.images.video");
        for (fa, fb) in orig.frames.iter().zip(&got.frames) {
            let (a, b) = (rgb(fa), rgb(fb));
            assert_eq!((a.0, a.1), (b.0, b.1));
            let d = mad(&a.2, &b.2);
            assert!(d < 3.0, "{}: mean abs diff {d}", orig.video_id);
        }
        assert_eq!(
            got.frames.iter().map(counter_of).collect::<Vec<_>>(),
            orig.frames.iter().map(counter_of).collect::<Vec<_>>()
        );
        assert!(got.states.is_none());
    }
}

#[test]
fn v30_export_with_av1_and_states_round_trips() {
    require_ffmpeg();
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("src");
    write_counter_video(&src.join("stack_blocks/a.mp4"), 64, 64, 6, 5, H264);
    write_counter_video(&src.join("stack_blocks/b.mp4"), 64, 64, 4, 5, H264);
    let reader = VideosReader::new(VideoReaderConfig::default()).unwrap();
    let mut records = load_all(&reader, &src).videos;
    for r in &mut records {
        let n = r.frames.len();
        r.states = Some((0..n).map(|i| vec![i as f32, -1.5, 2.25]).collect());
        r.actions = Some((0..n).map(|i| vec![0.1 * i as f32]).collect());
    }
    let ds = write_dataset(&dir.path().join("ds"), &records);
    let out = dir.path().join("lr");
    // Tiny caps so each episode goes to its own data file and mp4.
    let opts = ExportOptions {
        encoder: Encoder::Libsvtav1,
        data_files_size_in_mb: 0,
        video_files_size_in_mb: 0,
        ..Default::default()
    };
    let report = export_lerobot_with(&ds, &out, &opts).unwrap();
    assert!(report.warnings.is_empty(), "{:?}", report.warnings);
    assert!(out.join("data/chunk-000/file-001.parquet").is_file());
    assert!(
        out.join("videos/observation.images.video/chunk-000/file-001.mp4")
            .is_file()
    );
    let back = load_all(
        &LerobotReader::new(VideoReaderConfig::default()).unwrap(),
        &out,
    );
    assert!(back.rejects.is_empty(), "{:?}", back.rejects);
    assert_eq!(back.videos.len(), 2);
    for (orig, got) in records.iter().zip(&back.videos) {
        assert_eq!(got.extra.as_ref().unwrap()["codec"], "av1");
        assert_eq!(got.frames.len(), orig.frames.len());
        assert_eq!(got.states, orig.states);
        assert_eq!(got.actions, orig.actions);
        assert_eq!(
            got.frames.iter().map(counter_of).collect::<Vec<_>>(),
            orig.frames.iter().map(counter_of).collect::<Vec<_>>()
        );
        for (fa, fb) in orig.frames.iter().zip(&got.frames) {
            let d = mad(&rgb(fa).2, &rgb(fb).2);
            assert!(d < 6.0, "AV1 crf 30: mean abs diff {d}");
        }
    }
}

/// Rewrites a Parquet file keeping the columns `keep` accepts and renaming `rename.0` to `rename.1`.
fn rewrite_parquet(path: &Path, keep: &dyn Fn(&str) -> bool, rename: (&str, &str)) {
    use std::sync::Arc;
    let batches = read_columns(path, &|_| true, None).unwrap();
    let b = &batches[0];
    let (mut fields, mut cols) = (Vec::new(), Vec::new());
    for (f, c) in b.schema().fields().iter().zip(b.columns()) {
        if !keep(f.name()) {
            continue;
        }
        let name = if f.name() == rename.0 {
            rename.1
        } else {
            f.name().as_str()
        };
        fields.push(arrow_schema::Field::new(
            name,
            f.data_type().clone(),
            f.is_nullable(),
        ));
        cols.push(c.clone());
    }
    let batch =
        arrow_array::RecordBatch::try_new(Arc::new(arrow_schema::Schema::new(fields)), cols)
            .unwrap();
    let file = std::fs::File::create(path).unwrap();
    let mut w = parquet::arrow::ArrowWriter::try_new(file, batch.schema(), None).unwrap();
    w.write(&batch).unwrap();
    w.close().unwrap();
}

#[test]
fn v30_pandas_task_column_and_absent_files_are_handled() {
    require_ffmpeg();
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("src");
    write_counter_video(&src.join("open_door/a.mp4"), 64, 48, 4, 10, H264);
    write_counter_video(&src.join("open_door/b.mp4"), 64, 48, 4, 10, H264);
    write_counter_video(&src.join("shut_door/c.mp4"), 64, 48, 6, 10, H264);
    let records = load_all(
        &VideosReader::new(VideoReaderConfig::default()).unwrap(),
        &src,
    )
    .videos;
    let ds = write_dataset(&dir.path().join("ds"), &records);
    let out = dir.path().join("lr");
    let opts = ExportOptions {
        data_files_size_in_mb: 0,
        video_files_size_in_mb: 0,
        ..Default::default()
    };
    export_lerobot_with(&ds, &out, &opts).unwrap();
    // pandas-style task table; an episodes table without `tasks` (text from the rows' task_index).
    rewrite_parquet(
        &out.join("meta/tasks.parquet"),
        &|_| true,
        ("task", "__index_level_0__"),
    );
    rewrite_parquet(
        &out.join("meta/episodes/chunk-000/file-000.parquet"),
        &|n| n != "tasks",
        ("", ""),
    );
    std::fs::remove_file(out.join("videos/observation.images.video/chunk-000/file-001.mp4"))
        .unwrap();
    std::fs::remove_file(out.join("data/chunk-000/file-002.parquet")).unwrap();
    let back = load_all(
        &LerobotReader::new(VideoReaderConfig::default()).unwrap(),
        &out,
    );
    assert_eq!(back.videos.len(), 1);
    assert_eq!(back.videos[0].task, "open door");
    assert_eq!(
        back.videos[0]
            .frames
            .iter()
            .map(counter_of)
            .collect::<Vec<_>>(),
        [0, 1, 2, 3]
    );
    let mut reasons: Vec<&str> = back.rejects.iter().map(|r| r.reason.as_str()).collect();
    reasons.sort();
    assert_eq!(reasons.len(), 2, "{reasons:?}");
    assert!(
        reasons[0].contains("episode 1") && reasons[0].contains("chunk-000/file-001.mp4"),
        "{}",
        reasons[0]
    );
    assert!(
        reasons[1].contains("episode 2") && reasons[1].contains("data/chunk-000/file-002.parquet"),
        "{}",
        reasons[1]
    );
}
