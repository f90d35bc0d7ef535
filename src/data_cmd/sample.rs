//! `avdc-data sample DIR (--config PRESET | --sampler KIND --frames T [--skip K]) --count N --seed S [--json]
//! [--out DIR]`:
//! the first N clips of the training order, exactly as the dataloader plans them
//! (`avdc_datasets::loader::inspect`), one line (or JSON object) per clip with `video`, `length`, `start` and the
//! absolute frame `indices` (the first is the conditioning frame); with `--out`, each clip as a PNG strip.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use avdc_datasets::Dataset;
use avdc_datasets::loader::inspect::{SampleOptions, sample_lines, sample_specs, write_strips};
use avdc_datasets::sampler::{Sampler, SamplerKind};
use avdc_train::trainer::RunConfig;

use crate::exit;

/// The samplers `--sampler` names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SamplerArg {
    /// Meta-World's adaptable frame sampling.
    Adaptive,
    /// iTHOR's consecutive frames with last-frame padding.
    Consecutive,
    /// Bridge's fixed uniform sample.
    Uniform,
    /// Every --skip-th frame from a random start.
    Frameskip,
}

/// Arguments of `avdc-data sample`.
#[derive(Debug, clap::Args)]
pub struct SampleArgs {
    /// Dataset folder.
    pub dir: PathBuf,
    /// Take the sampler, the clip length and the preprocessing of the strips from a preset or run config
    /// (configs/*.toml, RUN/config.toml).
    #[arg(long, conflicts_with_all = ["sampler", "frames", "skip"])]
    pub config: Option<PathBuf>,
    /// The sampler, when not from --config.
    #[arg(long, value_enum, requires = "frames")]
    pub sampler: Option<SamplerArg>,
    /// Frames per clip T (conditioning frame included), with --sampler.
    #[arg(long, requires = "sampler")]
    pub frames: Option<usize>,
    /// Step between frames of --sampler frameskip.
    #[arg(long, default_value_t = 1)]
    pub skip: usize,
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
    /// Write each clip as a PNG strip into this folder (created): preprocessed like the --config's training
    /// frames, else the stored frames.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The sampler, and the preprocessing of the strips, the arguments name.
fn sampler(
    args: &SampleArgs,
) -> anyhow::Result<(Sampler, Option<avdc_datasets::transform::Preprocess>)> {
    if let Some(p) = &args.config {
        let cfg =
            RunConfig::load_any(p, &[]).with_context(|| format!("reading {}", p.display()))?;
        return Ok((cfg.sampler()?, Some(cfg.preprocess())));
    }
    let (Some(kind), Some(frames)) = (args.sampler, args.frames) else {
        return Err(exit::Usage("give --config PRESET, or --sampler and --frames".into()).into());
    };
    let kind = match kind {
        SamplerArg::Adaptive => SamplerKind::Adaptive {},
        SamplerArg::Consecutive => SamplerKind::Consecutive {},
        SamplerArg::Uniform => SamplerKind::Uniform {},
        SamplerArg::Frameskip => SamplerKind::Frameskip { skip: args.skip },
    };
    let sampler = kind
        .with_frames(frames)
        .map_err(|e| exit::Usage(format!("--sampler / --frames / --skip: {e}")))?;
    Ok((sampler, None))
}

/// Runs the subcommand.
pub fn run(args: &SampleArgs) -> anyhow::Result<i32> {
    let (sampler, preprocess) = sampler(args)?;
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
