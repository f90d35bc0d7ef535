//! `avdc-data sample DIR --sampler NAME --frames T --count N --seed S [--json] [--out DIR] [--preset NAME]`:
//! the first N clips of the training order, exactly as the dataloader plans them
//! (`avdc_datasets::loader::inspect`), one line (or JSON object) per clip with `video`, `length`, `start` and the
//! absolute frame `indices` (the first is the conditioning frame); with `--out`, each clip as a PNG strip.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use avdc_datasets::Dataset;
use avdc_datasets::loader::inspect::{SampleOptions, sample_lines, sample_specs, write_strips};
use avdc_datasets::sampler::Sampler;
use avdc_datasets::transform::Preprocess;

use crate::exit;

/// Arguments of `avdc-data sample`.
#[derive(Debug, clap::Args)]
pub struct SampleArgs {
    /// Dataset folder.
    pub dir: PathBuf,
    /// `adaptive` (Meta-World), `consecutive` (iTHOR), `uniform` (Bridge) or `frameskip:K`.
    #[arg(long)]
    pub sampler: String,
    /// Frames per clip T (conditioning frame included).
    #[arg(long)]
    pub frames: usize,
    /// Number of clips to show.
    #[arg(long, default_value_t = 8)]
    pub count: usize,
    /// Loader seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Show videos in dataset order instead of the shuffled training order.
    #[arg(long)]
    pub no_shuffle: bool,
    /// Print one JSON object per line.
    #[arg(long)]
    pub json: bool,
    /// Write each clip as a PNG strip into this folder (created).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Preprocessing of the strips: `metaworld` (160 centre + random 128 crop), `metaworld-center`, `ithor`
    /// (64x64), `bridge` (64x48); default: the stored frames.
    #[arg(long)]
    pub preset: Option<String>,
}

fn preset(name: &str) -> anyhow::Result<Preprocess> {
    Ok(match name {
        "metaworld" => Preprocess::metaworld(),
        "metaworld-center" => Preprocess::metaworld_center(),
        "ithor" => Preprocess::ithor(),
        "bridge" => Preprocess::bridge(),
        other => anyhow::bail!(
            "--preset `{other}`: expected metaworld, metaworld-center, ithor or bridge"
        ),
    })
}

/// Runs the subcommand.
pub fn run(args: &SampleArgs) -> anyhow::Result<i32> {
    let sampler = Sampler::from_name(&args.sampler, args.frames).context("--sampler / --frames")?;
    let preprocess = args.preset.as_deref().map(preset).transpose()?;
    let opts = SampleOptions {
        sampler,
        count: args.count,
        seed: args.seed,
        shuffle: !args.no_shuffle,
        preprocess,
    };
    let ds =
        Dataset::open(&args.dir).with_context(|| format!("open dataset {}", args.dir.display()))?;
    let specs = sample_specs(&ds, &opts)?;
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    for line in sample_lines(&ds, &specs) {
        if args.json {
            writeln!(out, "{}", serde_json::to_string(&line)?)?;
        } else {
            writeln!(
                out,
                "video {} ({} frames, `{}`): start {}, indices {:?}",
                line.video, line.length, line.task, line.start, line.indices
            )?;
        }
    }
    out.flush()?;
    if let Some(dir) = &args.out {
        let paths = write_strips(&ds, &opts, &specs, dir)?;
        eprintln!(
            "avdc-data: wrote {} clip strips to {}",
            paths.len(),
            dir.display()
        );
    }
    Ok(exit::OK)
}
