//! `avdc-sample`: the front end of [`avdc_train::sample`], in its own module beside `avdc-eval`'s:
//! `--n K` draws (seeds `--seed` to `--seed + K − 1`) of one first frame and text as a grid PNG and GIF.

use std::ffi::OsString;
use std::path::PathBuf;

use avdc_train::sample::{SampleOptions, sample};

use crate::cli::{LOAD_HELP as HELP, SamplingFlags, positive_arg};
use crate::exit;

/// `avdc-sample` arguments.
#[derive(Debug, clap::Parser)]
#[command(
    name = "avdc-sample",
    version,
    about = "Generate videos from a first frame and a task text: a grid of --n draws (PNG + GIF, a row per draw, ground truth on top when given)",
    after_help = HELP
)]
pub struct SampleArgs {
    /// Run folder (newest checkpoint) or checkpoint folder.
    #[arg(long)]
    pub run: PathBuf,
    /// First frame (PNG/JPEG, any size; preprocessed like the run's training frames).
    #[arg(long)]
    pub image: PathBuf,
    /// Task text, e.g. "door open".
    #[arg(long)]
    pub text: String,
    /// Output: `grid.png` (its GIF is written beside it as grid.gif) or `video.gif` (its PNG beside it); the
    /// record of the draws (checkpoint, sampler, each row's seed) goes to the same name with .json.
    #[arg(long)]
    pub out: PathBuf,
    /// Draws: one row each, noise seeds --seed, --seed + 1, ... (row i is what `--n 1 --seed <seed + i>` gives).
    #[arg(long, default_value_t = 1, value_parser = positive_arg)]
    pub n: usize,
    /// Ground truth: a folder of the clip's frames (PNG/JPEG, in name order; all T, or the T - 1 after
    /// --image), drawn as the top row.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Noise seed of the first draw.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Steps, guidance, weights, overrides, device.
    #[command(flatten)]
    pub sampling: SamplingFlags,
}

/// `avdc-sample`.
pub fn run_sample(args: impl IntoIterator<Item = OsString>) -> i32 {
    exit::main("avdc-sample", args, |a: SampleArgs| {
        let f = sample(&SampleOptions {
            model: a.sampling.model(a.run.clone())?,
            image: a.image.clone(),
            text: a.text.clone(),
            out: a.out.clone(),
            n: a.n,
            truth: a.truth.clone(),
            seed: a.seed,
        })?;
        println!(
            "wrote {}, {} and {} ({} draws of {} generated frames, seeds {}; text encoder: {})",
            f.png.display(),
            f.gif.display(),
            f.record.display(),
            f.seeds.len(),
            f.frames,
            f.seeds
                .iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(", "),
            f.text_encoder
        );
        Ok(exit::OK)
    })
}
