//! How the pipeline verifies frames by origin: source bytes are decoded once (a frame whose header is fine but
//! whose data is broken is rejected, naming its file), frames a reader encoded itself are checked by CRC-32C
//! instead of a decode, and the per-frame work in parallel reports the same first bad frame for any pool size.

use std::path::Path;

use avdc_datasets::codec::encode_png;
use avdc_datasets::{Codec, Dataset, Frame, TextSource, VideoRecord};
use avdc_ingest::pipeline::{FrameOptions, IngestConfig, ingest, process_loaded, process_video};
use avdc_ingest::source::{FrameOrigin, Loaded};
use image::RgbImage;

fn png(seed: u8) -> Vec<u8> {
    let img = RgbImage::from_fn(24, 16, |x, y| {
        image::Rgb([(x as u8).wrapping_mul(seed), y as u8 ^ seed, seed])
    });
    encode_png(&img).unwrap()
}

/// A PNG whose IHDR (size) is intact but whose image data is overwritten: the header check passes, a decode
/// fails (chunk CRC / zlib error).
fn broken_body(mut bytes: Vec<u8>) -> Vec<u8> {
    let n = bytes.len();
    // Signature (8) + IHDR (25) + the IDAT length and type (8) come first; the zlib stream from byte 41 on.
    bytes[50..n - 20].fill(0x5A);
    bytes
}

fn names(n: usize) -> Vec<String> {
    (0..n).map(|t| format!("{t:03}.png")).collect()
}

fn video(frames: Vec<Vec<u8>>) -> VideoRecord {
    VideoRecord {
        video_id: "wipe/000".into(),
        episode_id: "wipe/000".into(),
        source: "frames".into(),
        source_path: "wipe/000".into(),
        task: "wipe".into(),
        text_source: TextSource::FolderName,
        camera: "frames".into(),
        fps: None,
        extra: Some(serde_json::json!({"frame_files": names(frames.len())})),
        frames: frames.into_iter().map(Frame::Encoded).collect(),
        actions: None,
        states: None,
    }
}

fn crcs(frames: &[Vec<u8>]) -> Vec<u32> {
    frames.iter().map(|b| crc32c::crc32c(b)).collect()
}

#[test]
fn source_frames_are_decoded_encoded_frames_are_checked_by_crc() {
    let frames = vec![png(3), broken_body(png(5)), png(7)];
    let opts = FrameOptions::default();

    // Source bytes: decoded once, so the broken frame is caught and named.
    let err = process_video(video(frames.clone()), &opts).unwrap_err();
    assert_eq!(err.path, "wipe/000/001.png");
    assert!(
        err.reason.to_lowercase().contains("png decode failed"),
        "{}",
        err.reason
    );

    // Frames a reader encoded itself are not decoded again: the checksum is what is checked, and the bytes are
    // kept exactly (this broken body would only pass because its CRC was recorded for exactly these bytes).
    let origin = FrameOrigin::Encoded {
        crc32c: crcs(&frames),
    };
    let ok = process_loaded(video(frames.clone()), &origin, &opts).unwrap();
    assert_eq!(ok.codec, Codec::Png);
    let kept: Vec<Frame> = frames.iter().cloned().map(Frame::Encoded).collect();
    assert_eq!(ok.record.frames, kept);

    // Bytes that differ from what was encoded are rejected, naming the frame.
    let mut wrong = crcs(&frames);
    wrong[2] ^= 1;
    let err = process_loaded(
        video(frames.clone()),
        &FrameOrigin::Encoded { crc32c: wrong },
        &opts,
    )
    .unwrap_err();
    assert_eq!(err.path, "wipe/000/002.png");
    assert!(err.reason.contains("crc32c"), "{}", err.reason);

    // A checksum list that does not match the frames rejects the video.
    let err = process_loaded(
        video(frames.clone()),
        &FrameOrigin::Encoded { crc32c: vec![1, 2] },
        &opts,
    )
    .unwrap_err();
    assert_eq!(err.path, "wipe/000");
    assert!(
        err.reason.contains("2 frame checksums for 3 frames"),
        "{}",
        err.reason
    );

    // When pixels are needed (a resize), encoded frames are decoded after all, and the broken one fails.
    let resize = FrameOptions {
        resize: Some((8, 8)),
        ..FrameOptions::default()
    };
    let err = process_loaded(video(frames.clone()), &origin, &resize).unwrap_err();
    assert_eq!(err.path, "wipe/000/001.png");
}

#[test]
fn the_first_bad_frame_is_reported_whatever_the_pool_size() {
    let mut frames: Vec<Vec<u8>> = (0..16).map(png).collect();
    frames[5] = broken_body(frames[5].clone());
    frames[11] = broken_body(frames[11].clone());
    let mut outcomes = Vec::new();
    for threads in [1, 4] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let err = pool
            .install(|| process_video(video(frames.clone()), &FrameOptions::default()))
            .unwrap_err();
        outcomes.push((err.path, err.reason));
    }
    assert_eq!(outcomes[0].0, "wipe/000/005.png");
    assert_eq!(outcomes[0], outcomes[1]);
}

#[test]
fn loaded_origins_default_to_source() {
    let mut l = Loaded::default();
    l.videos.push(video(vec![png(1)]));
    l.push_encoded(video(vec![png(2)]), vec![9]);
    l.videos.push(video(vec![png(3)]));
    assert_eq!(l.origin(0), &FrameOrigin::Source);
    assert_eq!(l.origin(1), &FrameOrigin::Encoded { crc32c: vec![9] });
    assert_eq!(l.origin(2), &FrameOrigin::Source);
}

#[test]
fn a_frame_folder_with_a_broken_png_is_rejected_through_the_pipeline() {
    let dir = tempfile::tempdir().unwrap();
    let write = |seq: &Path, broken: Option<usize>| {
        std::fs::create_dir_all(seq).unwrap();
        for t in 0..4 {
            let b = if broken == Some(t) {
                broken_body(png(t as u8 + 1))
            } else {
                png(t as u8 + 1)
            };
            std::fs::write(seq.join(format!("{t}.png")), b).unwrap();
        }
    };
    write(&dir.path().join("in/wipe_table/000"), None);
    write(&dir.path().join("in/wipe_table/001"), Some(2));
    let mut cfg = IngestConfig::new(vec![dir.path().join("in")], dir.path().join("ds"));
    cfg.format = Some(avdc_ingest::registry::Format::Frames);
    cfg.jobs = 2;
    let report = ingest(&cfg).unwrap();
    let rejects = &report.manifest.rejects;
    assert_eq!(rejects.len(), 1, "{rejects:?}");
    // The frames reader lists no frame file names, so the frame is named by its index.
    assert_eq!(rejects[0].path, "wipe_table/001#frame2", "{rejects:?}");
    let ds = Dataset::open(&dir.path().join("ds")).unwrap();
    assert_eq!(ds.len(), 1);
    assert_eq!(ds.metas()[0].source_path, "wipe_table/000");
    // Passthrough: the stored bytes are the source files.
    assert_eq!(
        &*ds.frame_bytes(0, 1).unwrap(),
        &std::fs::read(dir.path().join("in/wipe_table/000/1.png")).unwrap()[..]
    );
}
