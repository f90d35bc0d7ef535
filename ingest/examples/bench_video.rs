//! Benchmark (not a test): decode+ingest frames/s of a 1080p H.264 video against `ffmpeg -f null -` decoding the
//! same file.
//!
//! Run (dev profile, as the workspace builds everything): `cargo run -p avdc-ingest --example bench_video`
//! `[-- VIDEO]`. Without an argument it writes a 10 s 1920×1080 30 fps H.264 `testsrc2` video to a temporary
//! folder. Reported: `ffmpeg -f null` (decode only), `ffmpeg -f rawvideo -pix_fmt rgb24` to /dev/null (decode +
//! colour conversion, what our reader is built on), and our [`decode_video`] with each frame encoding
//! (`raw`: frames kept as RGB8; `png`: the default ingest, fast PNG compression in parallel; `jpeg` q95).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use avdc_ingest::video::decode::{FrameEncoding, decode_video};
use avdc_ingest::video::geometry::Transform;
use avdc_ingest::video::probe::probe;

fn run_ffmpeg(args: &[&str], video: &Path) -> f64 {
    let t = Instant::now();
    let st = Command::new("ffmpeg")
        .args(["-v", "error", "-nostdin", "-i"])
        .arg(video)
        .args(args)
        .stdout(Stdio::null())
        .status()
        .expect("ffmpeg runs (apt-get install ffmpeg)");
    assert!(st.success(), "ffmpeg {args:?} failed");
    t.elapsed().as_secs_f64()
}

fn main() {
    let tmp = tempfile::tempdir().expect("temporary folder");
    let video: PathBuf = match std::env::args_os().nth(1) {
        Some(p) => PathBuf::from(p),
        None => {
            let p = tmp.path().join("testsrc2_1080p_10s.mp4");
            let st = Command::new("ffmpeg")
                .args([
                    "-v",
                    "error",
                    "-y",
                    "-f",
                    "lavfi",
                    "-i",
                    "testsrc2=size=1920x1080:rate=30",
                    "-t",
                    "10",
                ])
                .args([
                    "-c:v", "libx264", "-pix_fmt", "yuv420p", "-preset", "veryfast",
                ])
                .arg(&p)
                .status()
                .expect("ffmpeg runs (apt-get install ffmpeg)");
            assert!(st.success(), "could not write the test video");
            p
        }
    };
    let info = probe(&video).expect("probe");
    let n = info.num_frames.unwrap_or(0) as f64;
    println!(
        "video: {} ({}x{}, {}, {n} frames), {} CPU threads",
        video.display(),
        info.width,
        info.height,
        info.codec,
        rayon::current_num_threads()
    );
    let null = run_ffmpeg(&["-f", "null", "-"], &video);
    println!(
        "ffmpeg -f null -                 : {:7.1} frames/s ({null:.2} s)",
        n / null
    );
    let pipe = run_ffmpeg(&["-f", "rawvideo", "-pix_fmt", "rgb24", "-"], &video);
    println!(
        "ffmpeg -f rawvideo rgb24 >/dev/null: {:7.1} frames/s ({pipe:.2} s)  {:.2}x null",
        n / pipe,
        null / pipe
    );
    {
        let t = Instant::now();
        let mut st = avdc_ingest::video::decode::FrameStream::open(
            &video,
            &info,
            None,
            &Transform::default(),
        )
        .expect("open");
        let mut buf = vec![0u8; st.frame_bytes()];
        let mut k = 0usize;
        while st.read_frame(&mut buf).expect("read") {
            k += 1;
        }
        st.finish().expect("ffmpeg");
        let s = t.elapsed().as_secs_f64();
        println!(
            "avdc FrameStream, one buffer     : {:7.1} frames/s ({s:.2} s)  {:.2}x null ({k} frames)",
            n / s,
            null / s
        );
    }
    for (name, enc) in [
        ("raw", FrameEncoding::Raw),
        ("png", FrameEncoding::Png),
        ("jpeg q95", FrameEncoding::Jpeg { quality: 95 }),
    ] {
        let t = Instant::now();
        let d = decode_video(&video, &info, None, &Transform::default(), enc, usize::MAX)
            .expect("decode");
        let s = t.elapsed().as_secs_f64();
        let bytes: usize = d
            .frames
            .iter()
            .map(|f| match f {
                avdc_datasets::Frame::Encoded(b) => b.len(),
                avdc_datasets::Frame::Rgb8 { data, .. } => data.len(),
            })
            .sum();
        assert_eq!(d.frames.len() as f64, n, "frame count");
        println!(
            "avdc decode+ingest ({name:8})   : {:7.1} frames/s ({s:.2} s)  {:.2}x null, {:.1} MB held",
            n / s,
            null / s,
            bytes as f64 / 1e6
        );
        drop(d);
    }
}
