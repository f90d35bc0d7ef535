//! Shared helpers of the video and LeRobot tests: ffmpeg presence (a missing ffmpeg FAILS with the package to
//! install, never skips), counter videos whose frame brightness encodes the frame index, and a tiny dataset writer.
#![allow(dead_code)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use avdc_datasets::manifest::Manifest;
use avdc_datasets::schema::Codec;
use avdc_datasets::shard::{ShardWriter, ShardWriterOptions};
use avdc_datasets::{Frame, VideoRecord};
use avdc_ingest::source::{Loaded, SourceReader};

/// Panics (test failure) when ffmpeg/ffprobe cannot run.
pub fn require_ffmpeg() {
    for p in ["ffmpeg", "ffprobe"] {
        let ok = Command::new(p)
            .arg("-version")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
        assert!(
            ok.is_ok_and(|s| s.success()),
            "`{p}` is required by this test and could not be run: install it with `apt-get install ffmpeg`"
        );
    }
}

/// Brightness of frame `i` in a counter video.
pub fn level(i: usize) -> u8 {
    (16 + 9 * i).min(250) as u8
}

/// Inverse of [`level`] from a measured mean brightness.
pub fn index_of(mean: f64) -> usize {
    ((mean - 16.0) / 9.0).round().max(0.0) as usize
}

/// Raw RGB frame `i` of a counter video: left half at `level(i)`, right half black (so rotation is visible).
pub fn counter_frame(w: u32, h: u32, i: usize) -> Vec<u8> {
    let mut f = vec![0u8; (w * h * 3) as usize];
    for y in 0..h {
        for x in 0..w / 2 {
            let o = ((y * w + x) * 3) as usize;
            f[o..o + 3].fill(level(i));
        }
    }
    f
}

/// Writes an `n`-frame counter video with ffmpeg; `codec` are the encoder arguments.
pub fn write_counter_video(path: &Path, w: u32, h: u32, n: usize, fps: u32, codec: &[&str]) {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).unwrap();
    }
    let mut child = Command::new("ffmpeg")
        .args([
            "-v",
            "error",
            "-y",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-s",
            &format!("{w}x{h}"),
        ])
        .args(["-r", &fps.to_string(), "-i", "-"])
        .args(codec)
        .arg(path)
        .stdin(Stdio::piped())
        .spawn()
        .expect("ffmpeg runs (apt-get install ffmpeg)");
    {
        let mut stdin = child.stdin.take().unwrap();
        for i in 0..n {
            stdin.write_all(&counter_frame(w, h, i)).unwrap();
        }
    }
    assert!(
        child.wait().unwrap().success(),
        "ffmpeg failed writing {}",
        path.display()
    );
}

/// H.264 encoder arguments (even sizes only).
pub const H264: &[&str] = &[
    "-c:v", "libx264", "-pix_fmt", "yuv420p", "-g", "4", "-crf", "10",
];
/// VP9 encoder arguments (odd sizes are fine).
pub const VP9: &[&str] = &[
    "-c:v",
    "libvpx-vp9",
    "-pix_fmt",
    "yuv420p",
    "-crf",
    "10",
    "-b:v",
    "0",
    "-deadline",
    "realtime",
];

/// Adds a rotation tag (display matrix) by remuxing.
pub fn add_rotation(src: &Path, dst: &Path, degrees: i32) {
    let st = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-i"])
        .arg(src)
        .args([
            "-c",
            "copy",
            "-metadata:s:v:0",
            &format!("rotate={degrees}"),
        ])
        .arg(dst)
        .status()
        .unwrap();
    assert!(st.success());
}

/// Decodes a frame of a record to RGB8 `(w, h, data)`.
pub fn rgb(frame: &Frame) -> (u32, u32, Vec<u8>) {
    match frame {
        Frame::Rgb8 {
            width,
            height,
            data,
        } => (*width, *height, data.clone()),
        Frame::Encoded(b) => {
            let img = image::load_from_memory(b).expect("frame decodes").to_rgb8();
            (img.width(), img.height(), img.into_raw())
        }
    }
}

/// Mean of the brighter half of a frame (the counter), and of the darker half.
pub fn halves(w: u32, h: u32, data: &[u8]) -> (f64, f64, f64, f64) {
    let (mut l, mut r, mut t, mut b) = (0f64, 0f64, 0f64, 0f64);
    for y in 0..h {
        for x in 0..w {
            let v = data[((y * w + x) * 3) as usize] as f64;
            if x < w / 2 {
                l += v
            } else {
                r += v
            }
            if y < h / 2 { t += v } else { b += v }
        }
    }
    let n = (w * h) as f64 / 2.0;
    (l / n, r / n, t / n, b / n)
}

/// The counter index shown by a (non-rotated) frame.
pub fn counter_of(frame: &Frame) -> usize {
    let (w, h, d) = rgb(frame);
    let (l, _, _, _) = halves(w, h, &d);
    index_of(l)
}

/// Writes `records` (frames already PNG) as a complete avdc dataset in `dir`.
pub fn write_dataset(dir: &Path, records: &[VideoRecord]) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let mut w = ShardWriter::new(dir, ShardWriterOptions::default());
    let mut shards = w.write(records, Codec::Png).unwrap();
    shards.extend(w.finish().unwrap());
    Manifest::new("avdc-ingest tests", "0", serde_json::json!({}), shards)
        .write(dir)
        .unwrap();
    dir.to_path_buf()
}

/// The demonstrations folder (`testdata/data` unless `AVDC_SHARED_DATA` is set). Only the video tests, which
/// need the `ffmpeg` feature, read it.
#[cfg_attr(not(feature = "ffmpeg"), allow(unused_imports))]
pub use avdc_testdata::data_dir as shared_data;

/// Discovers and loads every unit of `root`, the videos, rejects and warnings of all units together.
pub fn load_all(r: &dyn SourceReader, root: &Path) -> Loaded {
    let (units, rejects) = r.discover(root);
    let mut all = Loaded {
        rejects,
        ..Default::default()
    };
    for u in &units {
        let l = r.load(u);
        all.videos.extend(l.videos);
        all.rejects.extend(l.rejects);
        all.warnings.extend(l.warnings);
    }
    all
}
