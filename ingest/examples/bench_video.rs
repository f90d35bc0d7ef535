//! Benchmark (not a test): decode+ingest frames/s of a 1080p H.264 video against `ffmpeg -f null -` decoding the
//! same file (target ≥ 0.7×, `docs/benchmarks.md#targets`).
//!
//! Run (dev profile, as the workspace builds everything):
//! `cargo run -p avdc-ingest --features ffmpeg --example bench_video [-- VIDEO]`. Without an argument it writes a
//! 10 s 1920×1080 30 fps H.264 `testsrc2` video to a temporary folder. Every figure is measured
//! `AVDC_BENCH_RUNS` times (default 3), the runs interleaved, and reported as min / median / max frames/s with
//! the 1-minute load average before each run (the machine may be shared). Reported:
//! - `ffmpeg -f null` (decode only) and `ffmpeg -f rawvideo -pix_fmt rgb24` to /dev/null (decode + colour
//!   conversion, what our reader is built on);
//! - our [`FrameStream`] reading every frame into one buffer (decode + conversion + pipe);
//! - our [`decode_video`] with each frame encoding (`raw`: frames kept as RGB8; `png`: the default ingest;
//!   `jpeg` q95);
//! - `cli`: the whole `avdc-ingest VIDEO --format videos --out DIR` run — [`pipeline::ingest`] with the
//!   configuration the binary builds from those arguments (`--jobs` = the number of CPUs), i.e. decode, PNG,
//!   verification, shard writing with sha256, manifest; and `cli --resize 64x48`, the README's human-video
//!   workflow (frames scaled by ffmpeg while decoding to the Bridge preset's 64×48, then PNG). With
//!   `AVDC_INGEST_BIN` naming a built `avdc-ingest` binary (`cargo build --bin avdc-ingest`), `cli-bin` runs that
//!   program too.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use avdc_ingest::bench::median;
use avdc_ingest::pipeline::{self, IngestConfig};
use avdc_ingest::video::decode::{FrameEncoding, FrameStream, decode_video};
use avdc_ingest::video::geometry::Transform;
use avdc_ingest::video::probe::{VideoInfo, probe};

fn load_avg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(String::from))
        .unwrap_or_else(|| "?".into())
}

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

fn write_test_video(p: &Path) {
    let st = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-f", "lavfi", "-i"])
        .args(["testsrc2=size=1920x1080:rate=30", "-t", "10"])
        .args([
            "-c:v", "libx264", "-pix_fmt", "yuv420p", "-preset", "veryfast",
        ])
        .arg(p)
        .status()
        .expect("ffmpeg runs (apt-get install ffmpeg)");
    assert!(st.success(), "could not write the test video");
}

fn stream_all(video: &Path, info: &VideoInfo) -> (f64, usize) {
    let t = Instant::now();
    let mut st = FrameStream::open(video, info, None, &Transform::default()).expect("open");
    let mut buf = vec![0u8; st.frame_bytes()];
    let mut k = 0usize;
    while st.read_frame(&mut buf).expect("read") {
        k += 1;
    }
    st.finish().expect("ffmpeg");
    (t.elapsed().as_secs_f64(), k)
}

fn ours(video: &Path, info: &VideoInfo, enc: FrameEncoding) -> (f64, usize, usize) {
    let t = Instant::now();
    let d =
        decode_video(video, info, None, &Transform::default(), enc, usize::MAX).expect("decode");
    let s = t.elapsed().as_secs_f64();
    let bytes = d
        .frames
        .iter()
        .map(|f| match f {
            avdc_datasets::Frame::Encoded(b) => b.len(),
            avdc_datasets::Frame::Rgb8 { data, .. } => data.len(),
        })
        .sum();
    (s, d.frames.len(), bytes)
}

/// The configuration `avdc-ingest VIDEO --format videos --out OUT -q [--resize WxH]` builds (see
/// `avdc::ingest_cmd::config`: `--resize` goes to both the frame options and the video reader, which has ffmpeg
/// scale while decoding).
fn cli_config(video: &Path, out: PathBuf, resize: Option<(u32, u32)>) -> IngestConfig {
    let mut cfg = IngestConfig::new(vec![video.to_path_buf()], out);
    cfg.format = Some(avdc_ingest::registry::Format::Videos);
    cfg.jobs = std::thread::available_parallelism().map_or(1, |n| n.get());
    cfg.frames.resize = resize;
    cfg.reader.resize = resize;
    cfg
}

fn cli(video: &Path, tmp: &Path, run: usize, resize: Option<(u32, u32)>) -> (f64, u64, u64) {
    let out = tmp.join(format!("cli-{run}-{}", resize.map_or(0, |r| r.0)));
    let t = Instant::now();
    let report = pipeline::ingest(&cli_config(video, out.clone(), resize)).expect("ingest");
    let s = t.elapsed().as_secs_f64();
    assert!(
        !report.has_rejects(),
        "rejected: {:?}",
        report.manifest.rejects
    );
    let bytes = report.manifest.shards.iter().map(|e| e.bytes).sum();
    let _ = std::fs::remove_dir_all(&out);
    (s, report.manifest.frames, bytes)
}

fn cli_bin(bin: &Path, video: &Path, tmp: &Path, run: usize) -> f64 {
    let out = tmp.join(format!("cli-bin-{run}"));
    let t = Instant::now();
    let st = Command::new(bin)
        .arg(video)
        .args(["--format", "videos", "-q", "--out"])
        .arg(&out)
        .stderr(Stdio::null())
        .status()
        .expect("AVDC_INGEST_BIN runs");
    let s = t.elapsed().as_secs_f64();
    assert!(st.success(), "{} failed", bin.display());
    let _ = std::fs::remove_dir_all(&out);
    s
}

fn main() {
    let tmp = tempfile::tempdir().expect("temporary folder");
    // The folder name is the caption the `videos` reader gives a video without a captions file.
    let video: PathBuf = match std::env::args_os().nth(1) {
        Some(p) => PathBuf::from(p),
        None => {
            let p = tmp
                .path()
                .join("test_pattern")
                .join("testsrc2_1080p_10s.mp4");
            std::fs::create_dir_all(p.parent().expect("parent")).expect("video folder");
            write_test_video(&p);
            p
        }
    };
    let runs: usize = std::env::var("AVDC_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3)
        .max(1);
    let bin = std::env::var_os("AVDC_INGEST_BIN").map(PathBuf::from);
    let info = probe(&video).expect("probe");
    let n = info.num_frames.unwrap_or(0) as usize;
    println!(
        "video: {} ({}x{}, {}, {n} frames), {} CPU threads, {runs} runs",
        video.display(),
        info.width,
        info.height,
        info.codec,
        rayon::current_num_threads()
    );
    let mut names: Vec<&str> = vec![
        "ffmpeg -f null -",
        "ffmpeg -f rawvideo rgb24",
        "avdc FrameStream (1 buffer)",
        "avdc decode_video raw",
        "avdc decode_video png",
        "avdc decode_video jpeg q95",
        "cli: ingest --format videos",
        "cli: ingest ... --resize 64x48",
    ];
    if bin.is_some() {
        names.push("cli-bin: avdc-ingest binary");
    }
    let mut secs: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    let mut loads = Vec::new();
    let mut sizes = String::new();
    for run in 0..runs {
        loads.push(load_avg());
        let mut t = vec![
            run_ffmpeg(&["-f", "null", "-"], &video),
            run_ffmpeg(&["-f", "rawvideo", "-pix_fmt", "rgb24", "-"], &video),
        ];
        let (s, k) = stream_all(&video, &info);
        assert_eq!(k, n, "FrameStream frame count");
        t.push(s);
        let mut held = Vec::new();
        for enc in [
            FrameEncoding::Raw,
            FrameEncoding::Png,
            FrameEncoding::Jpeg { quality: 95 },
        ] {
            let (s, k, bytes) = ours(&video, &info, enc);
            assert_eq!(k, n, "decode_video frame count ({enc:?})");
            t.push(s);
            held.push(bytes);
        }
        let (s, k, shard_bytes) = cli(&video, tmp.path(), run, None);
        assert_eq!(k as usize, n, "ingest frame count");
        t.push(s);
        let (s, k, _) = cli(&video, tmp.path(), run, Some((64, 48)));
        assert_eq!(k as usize, n, "ingest --resize frame count");
        t.push(s);
        if let Some(b) = &bin {
            t.push(cli_bin(b, &video, tmp.path(), run));
        }
        let line: Vec<String> = names
            .iter()
            .zip(&t)
            .map(|(name, s)| format!("{name} {:.1}", n as f64 / s))
            .collect();
        println!(
            "run {run} (load {}): {} frames/s",
            loads[run],
            line.join(", ")
        );
        sizes = format!(
            "held: raw {:.1} MB, png {:.1} MB, jpeg {:.1} MB; shards {:.1} MB",
            held[0] as f64 / 1e6,
            held[1] as f64 / 1e6,
            held[2] as f64 / 1e6,
            shard_bytes as f64 / 1e6
        );
        for (all, s) in secs.iter_mut().zip(t) {
            all.push(s);
        }
    }
    println!("{sizes}");
    println!("load average (1 min) before each run: {}", loads.join(", "));
    // The ratio to `ffmpeg -f null` is taken within each run (same load), then its min and median are shown.
    println!(
        "{:30} {:>8} {:>8} {:>8}   {:>9} {:>9}",
        "frames/s", "min", "median", "max", "x null min", "median"
    );
    let null = secs[0].clone();
    for (name, s) in names.iter().zip(&secs) {
        let mut fps: Vec<f64> = s.iter().map(|s| n as f64 / s).collect();
        let mut ratio: Vec<f64> = s.iter().zip(&null).map(|(s, z)| z / s).collect();
        let med = median(&mut fps);
        let rmed = median(&mut ratio);
        println!(
            "{name:30} {:8.1} {med:8.1} {:8.1}   {:9.2}x {rmed:8.2}x",
            fps[0],
            fps[fps.len() - 1],
            ratio[0]
        );
    }
}
