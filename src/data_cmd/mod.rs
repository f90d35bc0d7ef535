//! `avdc-data`: inspect, export, verify and merge avdc datasets. One module per subcommand, so that new
//! subcommands (`sample`, `embed-text`, `export-lerobot`, ...) are one file and one enum variant each.

pub mod bench;
pub mod embed_text;
pub mod eval_set;
pub mod export;
pub mod export_lerobot;
pub mod list;
pub mod merge;
pub mod sample;
pub mod stats;
pub mod verify;

use crate::exit;

/// Arguments of `avdc-data`.
#[derive(Debug, clap::Parser)]
#[command(name = "avdc-data", version, about = "Inspect, export, verify and merge avdc datasets", after_help = exit::HELP)]
pub struct DataArgs {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Counts: videos, episodes, frames, videos per task/source/camera/resolution.
    Stats(stats::StatsArgs),
    /// One line per video: index, video_id, task, frames, width, height, source_path, camera.
    List(list::ListArgs),
    /// Write one video's frames as PNG files in frame order.
    Export(export::ExportArgs),
    /// Check checksums, schema and that every frame decodes.
    Verify(verify::VerifyArgs),
    /// Join the parts of a job-array ingest (`--shard-of`) into one dataset.
    Merge(merge::MergeArgs),
    /// Print (and with --out draw) the clips the loader would train on.
    Sample(sample::SampleArgs),
    /// Freeze the clips an evaluation scores (video ids, frame indices, crops, dataset digest) into a file.
    EvalSet(eval_set::EvalSetArgs),
    /// Encode every distinct task text once with a frozen text encoder into the dataset's text cache.
    EmbedText(embed_text::EmbedTextArgs),
    /// Write the dataset as a LeRobot v3.0 dataset (needs ffmpeg).
    ExportLerobot(export_lerobot::ExportLerobotArgs),
    /// Loader throughput benchmark (samples/s) for the Meta-World and Bridge presets.
    Bench(bench::BenchArgs),
}

/// Opens the dataset at `dir` for a read-only subcommand; an error names the shard at fault and points at
/// `avdc-data verify` for the full list of problems.
pub fn open(dir: &std::path::Path) -> anyhow::Result<avdc_datasets::Dataset> {
    use anyhow::Context;
    avdc_datasets::Dataset::open(dir).with_context(|| {
        format!(
            "open dataset {} (damaged? `avdc-data verify {}` lists every problem)",
            dir.display(),
            dir.display()
        )
    })
}

/// Runs `avdc-data` with `argv` (program name first) and returns the exit code.
pub fn run(argv: impl IntoIterator<Item = std::ffi::OsString>) -> i32 {
    exit::main("avdc-data", argv, |args: DataArgs| match &args.command {
        Command::Stats(a) => stats::run(a),
        Command::List(a) => list::run(a),
        Command::Export(a) => export::run(a),
        Command::Verify(a) => verify::run(a),
        Command::Merge(a) => merge::run(a),
        Command::Sample(a) => sample::run(a),
        Command::EvalSet(a) => eval_set::run(a),
        Command::EmbedText(a) => embed_text::run(a),
        Command::ExportLerobot(a) => export_lerobot::run(a),
        Command::Bench(a) => bench::run(a),
    })
}
