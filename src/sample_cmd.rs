//! `avdc-sample`: the front end of [`avdc_train::trainer::sample`], in its own module beside `avdc-eval`'s.

use std::ffi::OsString;
use std::path::PathBuf;

use avdc_train::trainer::load::WeightsChoice;
use avdc_train::trainer::parse_device;
use avdc_train::trainer::sample::{SampleOptions, sample};

use crate::exit;
use crate::train_cmd::{DeviceArg, HELP, guidance_arg, report, weights_arg};

/// `avdc-sample` arguments.
#[derive(Debug, clap::Parser)]
#[command(
    name = "avdc-sample",
    version,
    about = "Generate one video from a first frame and a task text (GIF + PNG strip)",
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
    /// Output GIF; a PNG strip is written beside it.
    #[arg(long)]
    pub out: PathBuf,
    /// Sampling steps, 1 up to the run's diffusion.timesteps (DDIM below it, DDPM at it). Default: the run's
    /// sample.steps, else diffusion.sampling_timesteps.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Guidance weight (a finite float). Default: the run's sample.guidance.
    #[arg(long, value_parser = guidance_arg)]
    pub guidance: Option<f64>,
    /// `ema` (default) or `online`.
    #[arg(long, default_value = "ema", value_parser = weights_arg)]
    pub weights: WeightsChoice,
    /// Noise seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Device.
    #[command(flatten)]
    pub device: DeviceArg,
}

/// `avdc-sample`.
pub fn run_sample(args: impl IntoIterator<Item = OsString>) -> i32 {
    let a: SampleArgs = match exit::parse(args) {
        Ok(a) => a,
        Err(code) => return code,
    };
    report(
        "avdc-sample",
        (|| {
            let f = sample(&SampleOptions {
                checkpoint: a.run.clone(),
                image: a.image.clone(),
                text: a.text.clone(),
                out: a.out.clone(),
                steps: a.steps,
                guidance: a.guidance,
                weights: a.weights,
                seed: a.seed,
                device: parse_device(&a.device.device)?,
            })?;
            println!(
                "wrote {} and {} ({} generated frames; text encoder: {})",
                f.gif.display(),
                f.png.display(),
                f.frames,
                f.text_encoder
            );
            Ok(exit::OK)
        })(),
    )
}
