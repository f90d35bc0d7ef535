//! `avdc-eval`: the front end of [`avdc_train::trainer::eval`]. Its own module so that the evaluation's flags,
//! reports and tables live in one place, apart from the training tools.

use std::ffi::OsString;
use std::path::PathBuf;

use anyhow::anyhow;
use avdc_train::trainer::ablate::EvalPoint;
use avdc_train::trainer::eval::{EvalOptions, evaluate};
use avdc_train::trainer::load::WeightsChoice;
use avdc_train::trainer::parse_device;

use crate::exit;
use crate::train_cmd::{DeviceArg, HELP, guidance_arg, positive_arg, report, weights_arg};

/// `avdc-eval` arguments.
#[derive(Debug, clap::Parser)]
#[command(
    name = "avdc-eval",
    version,
    about = "Last-frame MSE (paper appendix E) of a run or checkpoint on a dataset's held-out clips",
    after_help = HELP
)]
pub struct EvalArgs {
    /// Run folder (its newest valid checkpoint).
    #[arg(long, conflicts_with = "checkpoint")]
    pub run: Option<PathBuf>,
    /// Checkpoint folder (RUN/checkpoints/<step>).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Dataset folder (the run's training dataset → its held-out split; another dataset → all of it).
    #[arg(long)]
    pub data: PathBuf,
    /// Videos to generate.
    #[arg(long, default_value_t = 32)]
    pub samples: usize,
    /// `ddim:K` (K steps) or `ddpm` (all 100). Default: the run's sample.steps, else diffusion.sampling_timesteps.
    #[arg(long)]
    pub sampling: Option<String>,
    /// Classifier-free guidance weight (a finite float). Default: the run's sample.guidance.
    #[arg(long, value_parser = guidance_arg)]
    pub guidance: Option<f64>,
    /// `ema` (default) or `online`.
    #[arg(long, default_value = "ema", value_parser = weights_arg)]
    pub weights: WeightsChoice,
    /// Seed of the clip draws and the noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Videos per batch (1 or more).
    #[arg(long, default_value_t = 8, value_parser = positive_arg)]
    pub batch: usize,
    /// JSON output.
    #[arg(long)]
    pub json: bool,
    /// Device.
    #[command(flatten)]
    pub device: DeviceArg,
}

fn parse_sampling(s: &str) -> anyhow::Result<usize> {
    if s == "ddpm" {
        return Ok(100);
    }
    s.strip_prefix("ddim:")
        .and_then(|k| k.parse().ok())
        .filter(|&k: &usize| k >= 1)
        .ok_or_else(|| anyhow!("--sampling must be ddim:K (K >= 1) or ddpm, not {s:?}"))
}

/// `avdc-eval`.
pub fn run_eval(args: impl IntoIterator<Item = OsString>) -> i32 {
    let a: EvalArgs = match exit::parse(args) {
        Ok(a) => a,
        Err(code) => return code,
    };
    report(
        "avdc-eval",
        (|| {
            let checkpoint = a
                .run
                .clone()
                .or_else(|| a.checkpoint.clone())
                .ok_or_else(|| anyhow!("give --run DIR or --checkpoint DIR"))?;
            let steps = a.sampling.as_deref().map(parse_sampling).transpose()?;
            let r = evaluate(&EvalOptions {
                checkpoint,
                data: a.data.clone(),
                samples: a.samples,
                steps,
                guidance: a.guidance,
                weights: a.weights,
                seed: a.seed,
                batch: a.batch,
                device: parse_device(&a.device.device)?,
            })?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "last-frame MSE {:.5} ± {:.5} (n = {}, step {}, {} weights, {} sampling steps, guidance {})",
                    r.mse_mean,
                    r.mse_stderr,
                    r.n,
                    r.step,
                    if a.weights == WeightsChoice::Ema {
                        "EMA"
                    } else {
                        "online"
                    },
                    r.sampling_steps,
                    r.guidance
                );
                println!("clips: {}", r.split);
                println!("text encoder: {}", r.text_encoder);
                for (task, m) in &r.per_task {
                    println!("  {task:<28} {:.5} ± {:.5} (n = {})", m.mean, m.stderr, m.n);
                }
            }
            Ok(exit::OK)
        })(),
    )
}

/// `avdc-ablate`'s results table: one row per evaluation of an arm.
pub(crate) fn ablate_table(rows: &[(String, EvalPoint)]) -> String {
    let mut s = String::from("arm      step  mse_mean   mse_stderr  n\n");
    for (arm, p) in rows {
        s += &format!(
            "{arm:<8} {:>5}  {:.6}  {:.6}    {}\n",
            p.step, p.mse_mean, p.mse_stderr, p.n
        );
    }
    s
}
