//! The `videos` and `frames` readers on videos and frame folders written by the tests themselves: frame count,
//! order (brightness counter), captions, rotation, odd sizes, transforms and bad input.
// Needs the `ffmpeg`/`ffprobe` programs (Debian: `apt-get install ffmpeg`); `.ci/run` installs them and turns
// the `ffmpeg` feature on. Without the feature these tests are not compiled (never silently skipped).
#![cfg(feature = "ffmpeg")]

use crate::videos_support;

use std::path::Path;

use avdc_datasets::TextSource;
use avdc_ingest::frames::{FramesReader, FramesReaderConfig};
use avdc_ingest::source::SourceReader;
use avdc_ingest::video::geometry::{CenterCrop, Transform};
use avdc_ingest::videos::{VideoReaderConfig, VideosReader};
use videos_support::*;

fn reader(captions: Option<&Path>, t: Transform) -> VideosReader {
    require_ffmpeg();
    VideosReader::new(VideoReaderConfig {
        transform: t,
        captions: captions.map(Path::to_path_buf),
        ..Default::default()
    })
    .unwrap()
}

#[test]
fn h264_and_vp9_with_folder_captions_keep_every_frame_in_order() {
    require_ffmpeg();
    let dir = tempfile::tempdir().unwrap();
    write_counter_video(
        &dir.path().join("put_apple_in_bowl/take1.mp4"),
        64,
        48,
        12,
        10,
        H264,
    );
    // Odd size through VP9 (4:2:0 H.264 needs even sides).
    write_counter_video(
        &dir.path().join("open_drawer/odd.webm"),
        161,
        97,
        9,
        12,
        VP9,
    );
    let r = reader(None, Transform::default());
    assert!(r.detect(dir.path()));
    let got = load_all(&r, dir.path());
    assert!(got.rejects.is_empty(), "{:?}", got.rejects);
    assert_eq!(got.videos.len(), 2);
    let (odd, h264) = (&got.videos[0], &got.videos[1]);
    assert_eq!(h264.video_id, "put_apple_in_bowl/take1.mp4");
    assert_eq!(h264.task, "put apple in bowl");
    assert_eq!(h264.text_source, TextSource::FolderName);
    assert_eq!(h264.frames.len(), 12);
    assert_eq!(h264.fps, Some(10.0));
    let order: Vec<usize> = h264.frames.iter().map(counter_of).collect();
    assert_eq!(order, (0..12).collect::<Vec<_>>());
    let extra = h264.extra.as_ref().unwrap();
    assert_eq!(extra["codec"], "h264");
    assert_eq!(extra["rotation"], 0);

    assert_eq!(odd.task, "open drawer");
    assert_eq!(odd.frames.len(), 9);
    let (w, h, _) = rgb(&odd.frames[0]);
    assert_eq!((w, h), (161, 97));
    assert_eq!(odd.extra.as_ref().unwrap()["codec"], "vp9");
    let order: Vec<usize> = odd.frames.iter().map(counter_of).collect();
    assert_eq!(order, (0..9).collect::<Vec<_>>());
}

#[test]
fn rotation_tag_is_honoured_and_recorded() {
    require_ffmpeg();
    let dir = tempfile::tempdir().unwrap();
    let plain = dir.path().join("src.mp4");
    write_counter_video(&plain, 96, 64, 6, 10, H264);
    let rotated = dir.path().join("phone/rot.mp4");
    std::fs::create_dir_all(rotated.parent().unwrap()).unwrap();
    add_rotation(&plain, &rotated, 90);
    std::fs::remove_file(&plain).unwrap();
    let got = load_all(&reader(None, Transform::default()), dir.path());
    assert!(got.rejects.is_empty(), "{:?}", got.rejects);
    let v = &got.videos[0];
    let (w, h, d) = rgb(&v.frames[3]);
    assert_eq!((w, h), (64, 96), "a 90° tag turns 96x64 into 64x96");
    // The bright half of the source (left) is now the top or bottom half; left and right now look alike.
    let (l, r, t, b) = halves(w, h, &d);
    assert!(
        (t - b).abs() > 30.0 && (l - r).abs() < 10.0,
        "l {l} r {r} t {t} b {b}"
    );
    assert_eq!(index_of(t.max(b)), 3);
    let extra = v.extra.as_ref().unwrap();
    assert_eq!(extra["rotation"].as_u64().unwrap() % 180, 90);
    assert_eq!(
        (
            extra["original_width"].as_u64(),
            extra["original_height"].as_u64()
        ),
        (Some(96), Some(64))
    );
}

#[test]
fn captions_files_cut_clips_and_reject_unlisted_videos() {
    require_ffmpeg();
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("videos");
    write_counter_video(&root.join("a.mp4"), 64, 48, 12, 10, H264);
    write_counter_video(&root.join("sub/b.webm"), 64, 48, 5, 10, VP9);
    write_counter_video(&root.join("unlisted.mp4"), 64, 48, 3, 10, H264);
    let jsonl = dir.path().join("captions.jsonl");
    std::fs::write(
        &jsonl,
        concat!(
            "{\"path\": \"a.mp4\", \"caption\": \"pick the apple\", \"start\": 0.0, \"end\": 0.5}\n",
            "{\"path\": \"a.mp4\", \"caption\": \"place it in the bowl\", \"start\": 0.5}\n",
            "{\"path\": \"sub/b.webm\", \"caption\": \"wipe, then \\\"dry\\\"\"}\n",
            "{\"path\": \"missing.mp4\", \"caption\": \"x\"}\n",
        ),
    )
    .unwrap();
    let got = load_all(&reader(Some(&jsonl), Transform::default()), &root);
    let texts: Vec<&str> = got.videos.iter().map(|v| v.task.as_str()).collect();
    assert_eq!(
        texts,
        [
            "pick the apple",
            "place it in the bowl",
            "wipe, then \"dry\""
        ]
    );
    let counters: Vec<Vec<usize>> = got
        .videos
        .iter()
        .map(|v| v.frames.iter().map(counter_of).collect())
        .collect();
    assert_eq!(counters[0], (0..5).collect::<Vec<_>>());
    assert_eq!(counters[1], (5..12).collect::<Vec<_>>());
    assert_eq!(counters[2], (0..5).collect::<Vec<_>>());
    assert!(
        got.videos
            .iter()
            .all(|v| v.text_source == TextSource::Caption)
    );
    assert_eq!(got.videos[0].video_id, "a.mp4#0.000-0.500");
    assert_eq!(got.videos[0].extra.as_ref().unwrap()["clip_end"], 0.5);
    let mut rej: Vec<(String, String)> = got
        .rejects
        .iter()
        .map(|r| (r.path.clone(), r.reason.clone()))
        .collect();
    rej.sort();
    assert_eq!(rej.len(), 2, "{rej:?}");
    assert_eq!(rej[0].0, "missing.mp4");
    assert!(rej[0].1.contains("no such video"), "{}", rej[0].1);
    assert_eq!(rej[1].0, "unlisted.mp4");
    assert!(
        rej[1].1.contains("not listed in captions file"),
        "{}",
        rej[1].1
    );

    // The same as CSV, with a quoted comma.
    let csv = dir.path().join("captions.csv");
    std::fs::write(
        &csv,
        "path,caption,start,end\nsub/b.webm,\"wipe, then dry\",0.2,\n",
    )
    .unwrap();
    let got = load_all(&reader(Some(&csv), Transform::default()), &root);
    assert_eq!(got.videos.len(), 1);
    assert_eq!(got.videos[0].task, "wipe, then dry");
    assert_eq!(
        got.videos[0]
            .frames
            .iter()
            .map(counter_of)
            .collect::<Vec<_>>(),
        [2, 3, 4]
    );
}

#[test]
fn fps_resample_max_side_and_center_crop() {
    require_ffmpeg();
    let dir = tempfile::tempdir().unwrap();
    write_counter_video(&dir.path().join("task/a.mp4"), 64, 48, 12, 10, H264);
    let t = Transform {
        fps: Some(5.0),
        max_side: Some(32),
        ..Default::default()
    };
    let got = load_all(&reader(None, t), dir.path());
    let v = &got.videos[0];
    assert_eq!(v.fps, Some(5.0));
    assert_eq!(
        v.frames.iter().map(counter_of).collect::<Vec<_>>(),
        [0, 2, 4, 6, 8, 10]
    );
    assert_eq!((rgb(&v.frames[0]).0, rgb(&v.frames[0]).1), (32, 24));
    assert_eq!(v.extra.as_ref().unwrap()["original_width"], 64);

    // Square crop of the centre, resized: the centre column is the bright/dark boundary.
    let t = Transform {
        resize: Some((16, 16)),
        center_crop: CenterCrop::Aspect,
        ..Default::default()
    };
    let got = load_all(&reader(None, t), dir.path());
    let (w, h, d) = rgb(&got.videos[0].frames[7]);
    assert_eq!((w, h), (16, 16));
    let (l, r, _, _) = halves(w, h, &d);
    assert_eq!(index_of(l), 7);
    assert!(r < 10.0);
}

#[test]
fn corrupt_video_is_rejected_with_the_reason() {
    require_ffmpeg();
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("t")).unwrap();
    std::fs::write(dir.path().join("t/broken.mp4"), b"this is not a video").unwrap();
    let got = load_all(&reader(None, Transform::default()), dir.path());
    assert!(got.videos.is_empty());
    assert_eq!(got.rejects.len(), 1);
    assert_eq!(got.rejects[0].path, "t/broken.mp4");
    assert!(
        got.rejects[0].reason.contains("broken.mp4"),
        "{}",
        got.rejects[0].reason
    );
}

#[test]
fn frame_folders_are_videos_in_numeric_order() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("fold_the_towel/000");
    std::fs::create_dir_all(&seq).unwrap();
    for i in 0..12 {
        let img = image::RgbImage::from_raw(8, 6, counter_frame(8, 6, i)).unwrap();
        img.save(seq.join(format!("{i}.png"))).unwrap();
    }
    let bad = dir.path().join("fold_the_towel/001");
    std::fs::create_dir_all(&bad).unwrap();
    image::RgbImage::new(8, 6).save(bad.join("0.png")).unwrap();
    image::RgbImage::new(4, 4).save(bad.join("1.png")).unwrap();
    let r = FramesReader::new(FramesReaderConfig { fps: Some(4.0) });
    assert!(r.detect(dir.path()));
    let got = load_all(&r, dir.path());
    assert_eq!(got.videos.len(), 1);
    let v = &got.videos[0];
    assert_eq!(v.task, "fold the towel");
    assert_eq!(v.video_id, "fold_the_towel/000");
    assert_eq!(
        v.frames.iter().map(counter_of).collect::<Vec<_>>(),
        (0..12).collect::<Vec<_>>()
    );
    // Original bytes are kept.
    assert_eq!(
        v.frames[10],
        avdc_datasets::Frame::Encoded(std::fs::read(seq.join("10.png")).unwrap())
    );
    assert_eq!(got.rejects.len(), 1);
    assert!(
        got.rejects[0].reason.contains("4x4"),
        "{}",
        got.rejects[0].reason
    );
}
