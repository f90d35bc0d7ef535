//! Video ingest verifies the *video*, not the frames it encodes itself: frames come out of our PNG encoder from
//! the pixels ffmpeg decoded and are checked by CRC-32C (no re-decode), so these tests pin down what must still
//! be caught — truncated and damaged files are rejected with a reason naming the file — and that the stored
//! frames are exactly our encoder's output, byte-identical for `--jobs 1` and `--jobs 2`.
// Needs the `ffmpeg`/`ffprobe` programs (Debian: `apt-get install ffmpeg`); `.ci/run` installs them and turns
// the `ffmpeg` feature on. Without the feature these tests are not compiled (never silently skipped).
#![cfg(feature = "ffmpeg")]

use crate::videos_support;

use std::path::Path;
use std::process::Command;

use avdc_datasets::Frame;
use avdc_datasets::shard::Dataset;
use avdc_ingest::pipeline::{IngestConfig, ingest};
use avdc_ingest::video::decode::{
    FrameEncoding, FrameStream, compress_rgb, decode_video, frame_crc32c,
};
use avdc_ingest::video::geometry::Transform;
use avdc_ingest::video::probe::probe;
use videos_support::*;

/// A 40-frame 128×96 H.264 `testsrc2` video (detailed enough that damage hits real slices), keyframe every 4.
fn write_test_pattern(path: &Path, faststart: bool) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let mut cmd = Command::new("ffmpeg");
    cmd.args(["-v", "error", "-y", "-f", "lavfi", "-i"])
        .args(["testsrc2=size=128x96:rate=10", "-frames:v", "40"])
        .args(["-c:v", "libx264", "-pix_fmt", "yuv420p", "-g", "4"]);
    if faststart {
        cmd.args(["-movflags", "+faststart"]);
    }
    let st = cmd.arg(path).status().expect("ffmpeg runs");
    assert!(st.success(), "ffmpeg failed writing {}", path.display());
}

/// The first half of `src`'s bytes.
fn truncate_half(src: &Path, dst: &Path) {
    let b = std::fs::read(src).unwrap();
    std::fs::write(dst, &b[..b.len() / 2]).unwrap();
}

/// `src` with an eighth of its bytes, from the middle on, overwritten with 0xAA.
fn damage_middle(src: &Path, dst: &Path) {
    let mut b = std::fs::read(src).unwrap();
    let n = b.len();
    b[n / 2..n / 2 + n / 8].fill(0xAA);
    std::fs::write(dst, b).unwrap();
}

#[test]
fn truncated_and_damaged_videos_are_rejected_naming_the_file() {
    require_ffmpeg();
    let dir = tempfile::tempdir().unwrap();
    let t = dir.path().join("videos/pick_up_the_cup");
    let (mkv, mp4, streamable) = (t.join("good.mkv"), t.join("c.mp4"), t.join("d.mp4"));
    write_test_pattern(&mkv, false);
    write_test_pattern(&mp4, false); // index (moov) at the end
    write_test_pattern(&streamable, true); // index first: a truncated file still opens
    truncate_half(&mkv, &t.join("half.mkv"));
    truncate_half(&mp4, &t.join("half_no_index.mp4"));
    truncate_half(&streamable, &t.join("half_indexed.mp4"));
    damage_middle(&mkv, &t.join("damaged.mkv"));
    damage_middle(&streamable, &t.join("damaged.mp4"));
    std::fs::remove_file(&mp4).unwrap();
    std::fs::remove_file(&streamable).unwrap();

    let mut cfg = IngestConfig::new(vec![dir.path().join("videos")], dir.path().join("ds"));
    cfg.format = Some(avdc_ingest::registry::Format::Videos);
    cfg.jobs = 2;
    let report = ingest(&cfg).unwrap();
    let m = &report.manifest;
    assert_eq!((m.videos, m.frames), (1, 40), "only good.mkv is kept");
    let mut rejects: Vec<(&str, &str)> = m
        .rejects
        .iter()
        .map(|r| (r.path.as_str(), r.reason.as_str()))
        .collect();
    rejects.sort();
    let expect = [
        ("pick_up_the_cup/damaged.mkv", "truncated or damaged"),
        ("pick_up_the_cup/damaged.mp4", "truncated or damaged"),
        ("pick_up_the_cup/half.mkv", "truncated or damaged"),
        ("pick_up_the_cup/half_indexed.mp4", "truncated or damaged"),
        // ffprobe cannot open an mp4 whose index is cut off: rejected before decoding.
        ("pick_up_the_cup/half_no_index.mp4", "probing"),
    ];
    assert_eq!(rejects.len(), expect.len(), "{rejects:#?}");
    for ((path, reason), (want_path, want)) in rejects.iter().zip(expect) {
        assert_eq!(*path, want_path);
        let file = Path::new(want_path).file_name().unwrap().to_str().unwrap();
        assert!(
            reason.contains(file) && reason.contains(want),
            "{path}: reason `{reason}` should name {file} and say `{want}`"
        );
    }
    let ds = Dataset::open(&dir.path().join("ds")).unwrap();
    assert_eq!(ds.metas()[0].source_path, "pick_up_the_cup/good.mkv");
    assert_eq!(ds.metas()[0].task, "pick up the cup");
}

#[test]
fn stored_frames_are_our_encoder_output_and_identical_for_any_jobs() {
    require_ffmpeg();
    let dir = tempfile::tempdir().unwrap();
    let vids = dir.path().join("videos/wave");
    write_counter_video(&vids.join("a.mp4"), 64, 48, 12, 10, H264);
    write_counter_video(&vids.join("b.webm"), 48, 32, 9, 10, VP9);
    write_test_pattern(&vids.join("c.mkv"), false);

    let mut shards = Vec::new();
    for jobs in [1, 2] {
        let out = dir.path().join(format!("ds{jobs}"));
        let mut cfg = IngestConfig::new(vec![dir.path().join("videos")], out.clone());
        cfg.format = Some(avdc_ingest::registry::Format::Videos);
        cfg.jobs = jobs;
        let report = ingest(&cfg).unwrap();
        assert!(!report.has_rejects(), "{:?}", report.manifest.rejects);
        assert_eq!(report.manifest.frames, 12 + 9 + 40);
        let files: Vec<Vec<u8>> = report
            .manifest
            .shards
            .iter()
            .map(|e| std::fs::read(out.join(&e.file)).unwrap())
            .collect();
        shards.push(files);
    }
    assert!(
        shards[0] == shards[1],
        "--jobs 1 and --jobs 2 wrote different shards"
    );

    // Every stored frame is the PNG our encoder makes of ffmpeg's pixels for that frame (no re-encode), and the
    // checksums the reader hands to the pipeline are those of the stored bytes.
    let ds = Dataset::open(&dir.path().join("ds1")).unwrap();
    for (i, name) in ["a.mp4", "b.webm", "c.mkv"].iter().enumerate() {
        let path = vids.join(name);
        let info = probe(&path).unwrap();
        let mut st = FrameStream::open(&path, &info, None, &Transform::default()).unwrap();
        let (w, h) = (st.width, st.height);
        let mut buf = vec![0u8; st.frame_bytes()];
        let mut t = 0;
        while st.read_frame(&mut buf).unwrap() {
            let want = compress_rgb(&buf, w, h, FrameEncoding::Png).unwrap();
            assert_eq!(
                &*ds.frame_bytes(i, t).unwrap(),
                &want[..],
                "{name} frame {t}"
            );
            t += 1;
        }
        st.finish().unwrap();
        assert_eq!(t, ds.metas()[i].num_frames as usize, "{name}");
        let d = decode_video(
            &path,
            &info,
            None,
            &Transform::default(),
            FrameEncoding::Png,
            1000,
        )
        .unwrap();
        let crcs: Vec<u32> = d.frames.iter().map(frame_crc32c).collect();
        assert_eq!(d.crc32c, crcs, "{name}");
        if i == 0 {
            let counters: Vec<usize> = d.frames.iter().map(counter_of).collect();
            assert_eq!(counters, (0..12).collect::<Vec<_>>());
        }
        assert!(d.frames.iter().all(|f| matches!(f, Frame::Encoded(_))));
    }
}
