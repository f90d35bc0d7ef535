//! `avdc-ingest-bench [DIR]`: ingest throughput next to the cost of merely reading and decoding the same frames.
//!
//! Not a test: it prints frames/s for
//! - `read+decode`: read every frame file and decode it with the decoder ingest uses (one thread);
//! - `read+decode+resize`: the same plus the 128×128 bilinear resize and the raw copy (the re-encode limit);
//! - `ingest passthrough` and `ingest --resize 128x128 --codec raw`, each with `--jobs 1` and `--jobs 2`;
//!
//! and the ratios the issue sets targets for (passthrough ≥ 0.8× read+decode, re-encode ≥ 0.8× its limit,
//! 2 jobs ≥ 1.8× one). Each figure is the best of `--repeat` runs. Default input:
//! `$AVDC_SHARED_DATA/metaworld-avdc-dense` (`../shared/data` beside the workspace when unset).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use avdc_datasets::codec;
use avdc_ingest::avdc::MetaworldReader;
use avdc_ingest::pipeline::{self, CodecChoice, FrameOptions, IngestConfig};
use avdc_ingest::source::SourceReader;

use crate::exit;

/// Arguments of the benchmark.
#[derive(Debug, clap::Parser)]
#[command(name = "avdc-ingest-bench", about = "Ingest throughput benchmark (frames/s)", after_help = exit::HELP)]
pub struct BenchArgs {
    /// Meta-World-layout input (default: $AVDC_SHARED_DATA/metaworld-avdc-dense).
    pub dir: Option<PathBuf>,
    /// Runs per figure (the best is reported).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
}

fn default_dir() -> PathBuf {
    let base = std::env::var_os("AVDC_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    base.join("metaworld-avdc-dense")
}

fn best_of(
    repeat: usize,
    mut f: impl FnMut() -> anyhow::Result<u64>,
) -> anyhow::Result<(u64, f64)> {
    let mut best = f64::INFINITY;
    let mut frames = 0;
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        frames = f()?;
        best = best.min(t.elapsed().as_secs_f64());
    }
    Ok((frames, best))
}

fn read_decode(dir: &Path, resize: bool) -> anyhow::Result<u64> {
    let reader = MetaworldReader;
    let (units, _) = reader.discover(dir);
    let mut n = 0u64;
    for u in &units {
        for v in reader.load(u).videos {
            for f in v.frames {
                let avdc_datasets::Frame::Encoded(bytes) = f else {
                    bail!("unexpected decoded frame")
                };
                let img = codec::decode_rgb8(&bytes)?;
                if resize {
                    let small = image::imageops::resize(
                        &img,
                        128,
                        128,
                        image::imageops::FilterType::Triangle,
                    );
                    std::hint::black_box(small.into_raw());
                } else {
                    std::hint::black_box(&img);
                }
                n += 1;
            }
        }
    }
    Ok(n)
}

fn ingest_once(dir: &Path, jobs: usize, frames: FrameOptions) -> anyhow::Result<u64> {
    let out = tempfile::tempdir().context("temporary output folder")?;
    let mut cfg = IngestConfig::new(vec![dir.to_path_buf()], out.path().join("ds"));
    cfg.jobs = jobs;
    cfg.frames = frames;
    cfg.format = Some("metaworld".into());
    let report = pipeline::ingest(&cfg)?;
    Ok(report.manifest.frames)
}

/// Runs the benchmark with `argv` and returns the exit code.
pub fn run(argv: impl IntoIterator<Item = std::ffi::OsString>) -> i32 {
    let args: BenchArgs = match exit::parse(argv) {
        Ok(a) => a,
        Err(code) => return code,
    };
    match bench(&args) {
        Ok(()) => exit::OK,
        Err(e) => {
            exit::print_error("avdc-ingest-bench", &e);
            exit::ERROR
        }
    }
}

fn bench(args: &BenchArgs) -> anyhow::Result<()> {
    let dir = args.dir.clone().unwrap_or_else(default_dir);
    if !dir.is_dir() {
        bail!(
            "{}: benchmark input folder not found (set AVDC_SHARED_DATA or pass DIR)",
            dir.display()
        );
    }
    let r = args.repeat;
    let passthrough = FrameOptions::default();
    let raw = FrameOptions {
        resize: Some((128, 128)),
        codec: Some(CodecChoice::Raw),
        ..FrameOptions::default()
    };
    let rows = [
        (
            "read+decode (1 thread)",
            best_of(r, || read_decode(&dir, false))?,
        ),
        (
            "read+decode+resize 128x128 (1 thread)",
            best_of(r, || read_decode(&dir, true))?,
        ),
        (
            "ingest passthrough --jobs 1",
            best_of(r, || ingest_once(&dir, 1, passthrough))?,
        ),
        (
            "ingest passthrough --jobs 2",
            best_of(r, || ingest_once(&dir, 2, passthrough))?,
        ),
        (
            "ingest --resize 128x128 --codec raw --jobs 1",
            best_of(r, || ingest_once(&dir, 1, raw))?,
        ),
        (
            "ingest --resize 128x128 --codec raw --jobs 2",
            best_of(r, || ingest_once(&dir, 2, raw))?,
        ),
    ];
    println!("input: {} (best of {r})", dir.display());
    let fps: Vec<f64> = rows.iter().map(|(_, (n, s))| *n as f64 / s).collect();
    for ((name, (n, s)), f) in rows.iter().zip(&fps) {
        println!("{name:<48} {n:>6} frames {s:>8.3} s {f:>9.1} frames/s");
    }
    println!(
        "passthrough / read+decode          {:.2} (target >= 0.8)",
        fps[2] / fps[0]
    );
    println!(
        "re-encode / decode+resize limit    {:.2} (target >= 0.8)",
        fps[4] / fps[1]
    );
    println!(
        "passthrough jobs 2 / jobs 1        {:.2} (target >= 1.8)",
        fps[3] / fps[2]
    );
    println!(
        "re-encode jobs 2 / jobs 1          {:.2} (target >= 1.8)",
        fps[5] / fps[4]
    );
    Ok(())
}
