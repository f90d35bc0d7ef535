//! `avdc-ingest`: command-line front end of [`avdc_ingest::pipeline`].
//!
//! Why here and not in the binary: `run` takes the argument list and returns the exit code, so the end-to-end
//! tests and other front ends call exactly what the binary calls.

use std::path::PathBuf;

use avdc_datasets::shard::DEFAULT_SHARD_BYTES;
use avdc_ingest::pipeline::{self, CodecChoice, FrameOptions, IngestConfig, IngestError};
use avdc_ingest::registry::{Format, ReaderOptions};

use crate::exit;

/// Arguments of `avdc-ingest`.
#[derive(Debug, clap::Parser)]
#[command(
    name = "avdc-ingest",
    version,
    about = "Ingest demonstration videos (Meta-World, iTHOR, Bridge raw/numpy, RLDS, videos, frame folders, LeRobot) \
             into a verified, sharded Arrow dataset",
    after_help = exit::HELP
)]
pub struct IngestArgs {
    /// Input folders or files (the format is detected per input unless --format is given).
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Output dataset folder (created; must be empty unless --resume).
    #[arg(long)]
    pub out: PathBuf,
    /// Reader to use for every input (default: detected per input).
    #[arg(long, value_enum)]
    pub format: Option<Format>,
    /// Worker threads (output bytes are identical for any value); 1 runs everything on one thread, for a one-CPU
    /// job-array slot. Default: the number of CPUs.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Continue an interrupted ingest into --out: keeps shards verified by sha256, redoes the rest.
    #[arg(long)]
    pub resume: bool,
    /// Process part i of n (contiguous block of the inputs' units); also read from SLURM_ARRAY_TASK_ID /
    /// SLURM_ARRAY_TASK_COUNT, or JOB_COMPLETION_INDEX with AVDC_SHARD_COUNT. Join parts with `avdc-data merge`.
    #[arg(long, value_name = "i/n")]
    pub shard_of: Option<String>,
    /// Stop at the first rejected input (exit code 1) instead of listing it in the manifest.
    #[arg(long)]
    pub strict: bool,
    /// Resize every frame to WxH (bilinear), after --center-crop.
    #[arg(long, value_name = "WxH")]
    pub resize: Option<String>,
    /// Center-crop every frame to WxH (before --resize).
    #[arg(long, value_name = "WxH")]
    pub center_crop: Option<String>,
    /// Store frames as png, jpeg or raw (RGB8). Default: keep the source's PNG/JPEG bytes (decoded sources: png).
    #[arg(long, value_enum, ignore_case = true)]
    pub codec: Option<CodecChoice>,
    /// JPEG quality for --codec jpeg (1..=100).
    #[arg(long, default_value_t = 90)]
    pub jpeg_quality: u8,
    /// Target shard size in bytes (suffixes K, M, G = KiB, MiB, GiB).
    #[arg(long, default_value_t = DEFAULT_SHARD_BYTES.to_string())]
    pub shard_size: String,
    /// Frame rate to record for frame folders / to resample video files to.
    #[arg(long)]
    pub fps: Option<f32>,
    /// Captions file for the videos reader.
    #[arg(long)]
    pub captions: Option<PathBuf>,
    /// Video files: scale down (keeping the aspect ratio) so the longer side is at most N pixels.
    #[arg(long, value_name = "N")]
    pub max_side: Option<u32>,
    /// No progress output.
    #[arg(long, short)]
    pub quiet: bool,
}

/// Parses a byte count with an optional K/M/G (binary) suffix.
pub fn parse_bytes(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let lower = t.to_ascii_lowercase();
    let trimmed = lower.trim_end_matches("ib").trim_end_matches('b');
    let (num, mult) = match trimmed.chars().last() {
        Some('k') => (&trimmed[..trimmed.len() - 1], 1u64 << 10),
        Some('m') => (&trimmed[..trimmed.len() - 1], 1 << 20),
        Some('g') => (&trimmed[..trimmed.len() - 1], 1 << 30),
        _ => (trimmed, 1),
    };
    num.trim()
        .parse::<u64>()
        .ok()
        .and_then(|n| n.checked_mul(mult))
        .ok_or_else(|| format!("--shard-size `{s}` is not a byte count"))
}

/// Builds the pipeline configuration from the arguments (and the environment for the job-array index).
pub fn config(args: &IngestArgs) -> Result<IngestConfig, String> {
    let size = |flag: &str, v: &Option<String>| -> Result<Option<(u32, u32)>, String> {
        v.as_deref()
            .map(|s| pipeline::parse_size(s).map_err(|e| format!("{flag}: {e}")))
            .transpose()
    };
    let codec = args.codec;
    let shard_of = match &args.shard_of {
        Some(s) => Some(pipeline::parse_shard_of(s)?),
        None => pipeline::shard_of_from_env(&|k| std::env::var(k).ok())?,
    };
    let frames = FrameOptions {
        resize: size("--resize", &args.resize)?,
        center_crop: size("--center-crop", &args.center_crop)?,
        codec,
        jpeg_quality: args.jpeg_quality,
    };
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let mut cfg = IngestConfig::new(args.inputs.clone(), args.out.clone());
    cfg.format = args.format;
    cfg.jobs = jobs;
    cfg.resume = args.resume;
    cfg.shard_of = shard_of;
    cfg.strict = args.strict;
    cfg.frames = frames;
    cfg.shard_bytes = parse_bytes(&args.shard_size)?;
    cfg.reader = ReaderOptions {
        fps: args.fps,
        captions: args.captions.clone(),
        resize: frames.resize,
        center_crop: frames.center_crop,
        jpeg_quality: (codec == Some(CodecChoice::Jpeg)).then_some(args.jpeg_quality),
        max_side: args.max_side,
    };
    cfg.quiet = args.quiet;
    Ok(cfg)
}

/// Runs `avdc-ingest` with `argv` (program name first) and returns the exit code.
pub fn run(argv: impl IntoIterator<Item = std::ffi::OsString>) -> i32 {
    exit::main("avdc-ingest", argv, |args: IngestArgs| {
        let cfg = config(&args).map_err(|e| exit::Usage(e.to_string()))?;
        let report = match pipeline::ingest(&cfg) {
            Ok(r) => r,
            Err(e) => {
                // Every input rejected: the rejects and warnings are the news, printed before the error.
                if let IngestError::Nothing {
                    rejects, warnings, ..
                } = &e
                {
                    print_findings(warnings, rejects);
                }
                let context = format!("ingest into {}", cfg.out.display());
                return Err(anyhow::Error::new(e).context(context));
            }
        };
        let m = &report.manifest;
        if report.already_complete {
            eprintln!(
                "avdc-ingest: {} is already complete ({} videos, {} frames in {} shards; manifest.json): nothing to resume",
                cfg.out.display(),
                m.videos,
                m.frames,
                m.shards.len()
            );
            return Ok(exit::OK);
        }
        for (input, formats) in &report.formats {
            eprintln!("avdc-ingest: {}: {}", input.display(), formats.join(", "));
        }
        eprintln!(
            "avdc-ingest: wrote {} videos, {} frames in {} shards to {}{}",
            m.videos,
            m.frames,
            m.shards.len(),
            cfg.out.display(),
            if report.resumed_shards > 0 {
                format!(
                    " ({} shards kept from the interrupted run)",
                    report.resumed_shards
                )
            } else {
                String::new()
            }
        );
        print_findings(&m.warnings, &m.rejects);
        if !report.has_rejects() {
            return Ok(exit::OK);
        }
        eprintln!(
            "avdc-ingest: {} inputs rejected (listed in manifest.json); exit code {}",
            m.rejects.len(),
            exit::REJECTS
        );
        Ok(exit::REJECTS)
    })
}

/// The warnings and rejects of an ingest, one line each.
fn print_findings(warnings: &[avdc_datasets::Warning], rejects: &[avdc_datasets::Reject]) {
    for w in warnings {
        eprintln!("avdc-ingest: warning: {}: {}", w.path, w.message);
    }
    for r in rejects {
        eprintln!("avdc-ingest: rejected: {}: {}", r.path, r.reason);
    }
}

/// `run` on the process arguments (what the binary calls).
pub fn main_exit_code() -> i32 {
    run(std::env::args_os())
}
