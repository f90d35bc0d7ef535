//! `avdc-data eval-set DATASET --config PRESET --count N --seed S --out set.json [--videos holdout|all]`:
//! freezes which clips an evaluation scores ([`avdc_train::eval::set`]): the first N clips of the
//! evaluation order of the preset's held-out videos (or of all videos), drawn with the preset's sampler and
//! preprocessing and seed S, written with the dataset's digest. `avdc-eval --eval-set set.json` scores exactly
//! those clips and refuses a dataset with other videos.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use avdc_train::eval::set::{EvalSet, VideoChoice, select_videos};
use avdc_train::trainer::RunConfig;

use crate::exit;

/// Which videos the set draws from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Videos {
    /// The held-out split of the preset's `data.holdout_every` (what `avdc-eval` scores on a run's own
    /// dataset; all videos, said so, when the preset holds none out).
    Holdout,
    /// Every video (a dataset the run was not trained on).
    All,
}

/// Arguments of `avdc-data eval-set`.
#[derive(Debug, clap::Args)]
pub struct EvalSetArgs {
    /// Dataset folder.
    pub dir: PathBuf,
    /// Preset or run config (configs/*.toml, RUN/config.toml): its data.sampler, data.preprocess and
    /// data.holdout_every.
    #[arg(long)]
    pub config: PathBuf,
    /// Overrides (e.g. `--set data.holdout_every=10`).
    #[command(flatten)]
    pub set: crate::cli::SetFlags,
    /// Clips in the set, 1 or more (they cycle over the videos, each pass with new draws, when N exceeds them).
    #[arg(long, value_parser = crate::cli::positive_arg)]
    pub count: usize,
    /// Seed of the draws (start frames and crops).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Which videos.
    #[arg(long, value_enum, default_value_t = Videos::Holdout)]
    pub videos: Videos,
    /// Output file.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs the subcommand.
pub fn run(a: &EvalSetArgs) -> anyhow::Result<i32> {
    let cfg = RunConfig::load_any(&a.config, &a.set.sets)
        .with_context(|| format!("reading {}", a.config.display()))?;
    let (ds, _) = avdc_train::trainer::data::open_dataset(&a.dir, None, 2)?;
    let choice = match a.videos {
        Videos::Holdout => VideoChoice::Holdout,
        Videos::All => VideoChoice::All,
    };
    let videos = select_videos(ds.len(), cfg.data.holdout_every, choice);
    let set = EvalSet::build(
        Arc::new(ds),
        cfg.sampler()?,
        cfg.preprocess(),
        videos,
        a.count,
        a.seed,
    )?;
    set.write(&a.out)?;
    println!(
        "{}: {} clips of {} ({}), seed {}, {}x{} frames; set digest {}",
        a.out.display(),
        set.clips.len(),
        a.dir.display(),
        set.videos,
        set.seed,
        set.frame_size.width,
        set.frame_size.height,
        set.digest()
    );
    Ok(exit::OK)
}
