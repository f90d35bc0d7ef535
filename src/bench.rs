//! `avdc-ingest-bench [DIR]`: ingest throughput next to the cost of merely reading and decoding the same frames.
//!
//! Not a test: it prints frames/s for
//! - `read+decode`: read every frame file and decode it with the decoder ingest uses, on one thread and on two
//!   (the decode's own scaling on the machine: the ceiling for ingest's 2-jobs/1-job ratio);
//! - `read+decode+resize`: the same plus the 128×128 bilinear resize and the raw copy (the re-encode limit);
//! - `ingest passthrough` and `ingest --resize 128x128 --codec raw`, each with `--jobs 1` and `--jobs 2`;
//!
//! and the ratios that have targets (`docs/benchmarks.md#targets`: passthrough ≥ 0.8× read+decode, re-encode ≥ 0.8×
//! its limit,
//! 2 jobs ≥ 1.8× one). `--repeat` rounds each run all seven once, interleaved; each figure is given as the best
//! and the median over rounds, each ratio as best/best and as the median of the per-round ratios. Default input:
//! `$AVDC_SHARED_DATA/metaworld-avdc-dense` (`testdata/data` in the workspace when unset).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use avdc_datasets::codec;
use avdc_ingest::bench::median;
use avdc_ingest::metaworld::MetaworldReader;
use avdc_ingest::pipeline::{self, CodecChoice, FrameOptions, IngestConfig};
use avdc_ingest::registry::Format;
use avdc_ingest::source::SourceReader;

use crate::exit;

/// Arguments of the benchmark.
#[derive(Debug, clap::Parser)]
#[command(
    name = "avdc-ingest-bench",
    about = "Ingest throughput benchmark (frames/s)",
    after_help = crate::cli::LOAD_HELP
)]
pub struct BenchArgs {
    /// Meta-World-layout input (default: $AVDC_SHARED_DATA/metaworld-avdc-dense, else
    /// testdata/data/metaworld-avdc-dense of the checkout it is run in).
    pub dir: Option<PathBuf>,
    /// Rounds (each runs all seven measurements once; best and median over rounds are reported).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
}

fn default_dir() -> PathBuf {
    let base = std::env::var_os("AVDC_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("testdata/data"));
    base.join("metaworld-avdc-dense")
}

/// Seconds of one call of `f` and the frames it handled.
fn timed(f: impl FnOnce() -> anyhow::Result<u64>) -> anyhow::Result<(u64, f64)> {
    let t = Instant::now();
    let frames = f()?;
    Ok((frames, t.elapsed().as_secs_f64()))
}

/// Reads and decodes every frame (`resize`: then the 128×128 resize) on `threads` threads: units in parallel,
/// each unit's frames in parallel, as ingest schedules them. With 2 threads it is the scaling ceiling of the
/// decode itself on this machine, the reference for ingest's 2-jobs/1-job ratio.
fn read_decode(dir: &Path, resize: bool, threads: usize) -> anyhow::Result<u64> {
    use rayon::prelude::*;
    let reader = MetaworldReader;
    let (units, _) = reader.discover(dir);
    let one = |bytes: &[u8]| -> anyhow::Result<()> {
        let img = codec::decode_rgb8(bytes)?;
        if resize {
            let small =
                image::imageops::resize(&img, 128, 128, image::imageops::FilterType::Triangle);
            std::hint::black_box(small.into_raw());
        } else {
            std::hint::black_box(&img);
        }
        Ok(())
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("benchmark thread pool")?;
    pool.install(|| {
        units
            .par_iter()
            .map(|u| -> anyhow::Result<u64> {
                let frames: Vec<_> = reader
                    .load(u)
                    .videos
                    .into_iter()
                    .flat_map(|v| v.frames)
                    .collect();
                frames
                    .par_iter()
                    .map(|f| match f {
                        avdc_datasets::Frame::Encoded(bytes) => one(bytes).map(|()| 1),
                        _ => bail!("unexpected decoded frame"),
                    })
                    .sum()
            })
            .sum()
    })
}

/// One ingest into a fresh temporary folder; the seconds cover `pipeline::ingest` only, not making and deleting
/// the folder (deleting a 17 MB shard is file-system work of the benchmark, not of ingest).
fn ingest_once(dir: &Path, jobs: usize, frames: FrameOptions) -> anyhow::Result<(u64, f64)> {
    let out = tempfile::tempdir().context("temporary output folder")?;
    let mut cfg = IngestConfig::new(vec![dir.to_path_buf()], out.path().join("ds"));
    cfg.jobs = jobs;
    cfg.frames = frames;
    cfg.format = Some(Format::Metaworld);
    let t = Instant::now();
    let report = pipeline::ingest(&cfg)?;
    let secs = t.elapsed().as_secs_f64();
    drop(out);
    Ok((report.manifest.frames, secs))
}

/// Runs the benchmark with `argv` and returns the exit code.
pub fn run(argv: impl IntoIterator<Item = std::ffi::OsString>) -> i32 {
    exit::main("avdc-ingest-bench", argv, |args: BenchArgs| {
        bench(&args)?;
        Ok(exit::OK)
    })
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
    let names = [
        "read+decode (1 thread)",
        "read+decode (2 threads)",
        "read+decode+resize 128x128 (1 thread)",
        "ingest passthrough --jobs 1",
        "ingest passthrough --jobs 2",
        "ingest --resize 128x128 --codec raw --jobs 1",
        "ingest --resize 128x128 --codec raw --jobs 2",
    ];
    // Rounds of all seven, so each ratio compares runs made moments apart (a shared VM's speed drifts over
    // seconds: docs/benchmarks.md); the ratios are reported as the median over rounds next to best-of-all-rounds.
    let mut secs: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    let mut frames = [0u64; 7];
    for _ in 0..r.max(1) {
        let round = [
            timed(|| read_decode(&dir, false, 1))?,
            timed(|| read_decode(&dir, false, 2))?,
            timed(|| read_decode(&dir, true, 1))?,
            ingest_once(&dir, 1, passthrough)?,
            ingest_once(&dir, 2, passthrough)?,
            ingest_once(&dir, 1, raw)?,
            ingest_once(&dir, 2, raw)?,
        ];
        for (k, (n, t)) in round.into_iter().enumerate() {
            frames[k] = n;
            secs[k].push(t);
        }
    }
    if std::env::var_os("AVDC_BENCH_VERBOSE").is_some() {
        for (name, s) in names.iter().zip(&secs) {
            eprintln!("{name}: {s:.3?}");
        }
    }
    println!("input: {} ({r} rounds of all seven)", dir.display());
    println!(
        "{:<48} {:>6} {:>14} {:>14}",
        "", "frames", "best frames/s", "median"
    );
    let fps = |k: usize, t: f64| frames[k] as f64 / t;
    for (k, name) in names.iter().enumerate() {
        let best = secs[k].iter().copied().fold(f64::INFINITY, f64::min);
        let med = median(&mut secs[k].clone());
        println!(
            "{name:<48} {:>6} {:>14.1} {:>14.1}",
            frames[k],
            fps(k, best),
            fps(k, med)
        );
    }
    let ratio = |num: usize, den: usize| {
        let best = |k: usize| fps(k, secs[k].iter().copied().fold(f64::INFINITY, f64::min));
        let mut per_round: Vec<f64> = secs[num]
            .iter()
            .zip(&secs[den])
            .map(|(a, b)| fps(num, *a) / fps(den, *b))
            .collect();
        let lo = per_round.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = per_round.iter().copied().fold(0.0, f64::max);
        format!(
            "best/best {:.2}, per-round median {:.2} (range {lo:.2}-{hi:.2})",
            best(num) / best(den),
            median(&mut per_round)
        )
    };
    println!(
        "passthrough / read+decode        {} (target >= 0.8)",
        ratio(3, 0)
    );
    println!(
        "re-encode / decode+resize limit  {} (target >= 0.8)",
        ratio(5, 2)
    );
    println!(
        "passthrough jobs 2 / jobs 1      {} (target >= 1.8)",
        ratio(4, 3)
    );
    println!(
        "re-encode jobs 2 / jobs 1        {} (target >= 1.8)",
        ratio(6, 5)
    );
    println!(
        "read+decode 2 threads / 1 thread {} (the decode's own scaling on this machine)",
        ratio(1, 0)
    );
    Ok(())
}
