//! `avdc-finetune`: the front end of [`avdc_finetune::finetune`] (the paper's Bridge → human videos recipe).

use std::ffi::OsString;
use std::path::PathBuf;

use avdc_train::checkpoint::WeightsChoice;
use avdc_train::trainer::RunConfig;

use crate::cli::{HELP, RunFlags};
use crate::exit;

/// `avdc-finetune` arguments.
#[derive(Debug, clap::Parser)]
#[command(
    name = "avdc-finetune",
    version,
    about = "Fine-tune from another run's checkpoint (the paper's Bridge -> human videos recipe: --config configs/human-finetune.toml)",
    after_help = HELP
)]
pub struct FinetuneArgs {
    /// Source run folder (newest valid checkpoint) or checkpoint folder.
    #[arg(long)]
    pub from: PathBuf,
    /// Which source weights start the new run.
    #[arg(long, value_enum, default_value_t = WeightsChoice::Ema)]
    pub weights: WeightsChoice,
    /// Fine-tuning dataset.
    #[arg(long)]
    pub data: PathBuf,
    /// New run folder (resumed if it exists).
    #[arg(long)]
    pub run: PathBuf,
    /// Preset of the new run (its model section must equal the source's). Default: the source's config.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// train.steps of the new run.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Learning rate of the new run (train.optimizer.lr).
    #[arg(long)]
    pub lr: Option<f64>,
    /// Overrides, limits, device.
    #[command(flatten)]
    pub flags: RunFlags,
}

/// `avdc-finetune`.
pub fn run_finetune(args: impl IntoIterator<Item = OsString>) -> i32 {
    exit::main("avdc-finetune", args, |a: FinetuneArgs| {
        // The new run's config: a preset, or (None) the source's own; the overrides apply to it in `finetune`.
        let config = a
            .config
            .as_deref()
            .map(|p| RunConfig::load(p, &[]))
            .transpose()?;
        let mut train = a.flags.train_options(a.run.clone())?;
        train.data = Some(a.data.clone());
        train.steps = a.steps;
        let outcome = avdc_finetune::finetune(avdc_finetune::FinetuneOptions {
            from: a.from.clone(),
            weights: a.weights,
            config,
            sets: a.flags.set.sets.clone(),
            lr: a.lr,
            train,
        })?;
        crate::train_cmd::print_outcome(
            &a.run,
            &outcome,
            &format!(", fine-tuned from {}", a.from.display()),
        );
        Ok(exit::OK)
    })
}
