//! `avdc-ablate`: the front end of [`avdc_train::ablate`]. The arms' configs are resolved here, at the
//! command line: the preset with `--set`, the arm's own setting, then that arm's `--arm-set`s.

use std::ffi::OsString;
use std::path::PathBuf;

use avdc_train::ablate::{AblateOptions, Ablation, Arm, ablate};
use avdc_train::trainer::RunConfig;
use avdc_train::trainer::config::SamplingSteps;

use crate::cli::{HELP, RunFlags, command_line};
use crate::exit;

/// `avdc-ablate` arguments.
#[derive(Debug, clap::Parser)]
#[command(
    name = "avdc-ablate",
    version,
    about = "Run an appendix-E ablation (first-frame conditioning or text encoder): two arms, evaluated as they train",
    after_help = HELP
)]
pub struct AblateArgs {
    /// Which ablation: first-frame (arms cat_c, cat_t) or text-encoder (arms clip, t5).
    #[arg(value_enum)]
    pub ablation: Ablation,
    /// Preset both arms start from.
    #[arg(long)]
    pub config: PathBuf,
    /// Training dataset (its held-out split is evaluated).
    #[arg(long)]
    pub data: PathBuf,
    /// Output folder (one run folder per arm, results.csv, plot.png, plot.svg).
    #[arg(long)]
    pub out: PathBuf,
    /// Steps per arm (default: the preset's train.steps).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Evaluate every K steps.
    #[arg(long, default_value_t = 100)]
    pub eval_every: u64,
    /// Videos generated per evaluation.
    #[arg(long, default_value_t = 16)]
    pub eval_samples: usize,
    /// Sampling steps of the evaluations: ddpm or a number of DDIM steps (default: the preset's
    /// sample.steps).
    #[arg(long, alias = "eval-sampling-steps")]
    pub eval_steps: Option<SamplingSteps>,
    /// Override for one arm, repeatable: `ARM:KEY=VALUE` (e.g. `t5:text.weights=weights/t5-base/model.safetensors`).
    #[arg(long = "arm-set", value_name = "ARM:KEY=VALUE")]
    pub arm_sets: Vec<String>,
    /// Overrides for both arms, limits, device.
    #[command(flatten)]
    pub flags: RunFlags,
}

/// The arms of `a.ablation`: the preset with `--set`, each arm's setting, then its `--arm-set`s.
fn arms(a: &AblateArgs) -> anyhow::Result<Vec<Arm>> {
    let names = a.ablation.arms();
    let mut arm_sets: Vec<(&str, String)> = Vec::new();
    for s in &a.arm_sets {
        match s.split_once(':') {
            Some((arm, set)) if names.contains(&arm) => arm_sets.push((arm, set.to_string())),
            Some(_) => {
                return Err(exit::Usage(format!(
                    "--arm-set {s:?} names no arm of this ablation (its arms: {})",
                    names.join(", ")
                ))
                .into());
            }
            None => {
                return Err(exit::Usage(format!("--arm-set {s:?} must be ARM:KEY=VALUE")).into());
            }
        }
    }
    let preset = RunConfig::load(&a.config, &a.flags.set.sets)?;
    names
        .iter()
        .map(|name| {
            let own: Vec<String> = arm_sets
                .iter()
                .filter(|(arm, _)| arm == name)
                .map(|(_, set)| set.clone())
                .collect();
            let config = a.ablation.arm_config(name, &preset)?.with_overrides(&own)?;
            Ok(Arm {
                name: name.to_string(),
                config,
            })
        })
        .collect()
}

/// `avdc-ablate`.
pub fn run_ablate(args: impl IntoIterator<Item = OsString>) -> i32 {
    exit::main("avdc-ablate", args, |a: AblateArgs| {
        let s = ablate(&AblateOptions {
            ablation: a.ablation,
            arms: arms(&a)?,
            data: a.data.clone(),
            out: a.out.clone(),
            steps: a.steps,
            max_steps: a.flags.max_steps,
            eval_every: a.eval_every,
            eval_samples: a.eval_samples,
            eval_steps: a.eval_steps,
            time_budget: a.flags.time_budget,
            device: a.flags.device.device()?,
            stop: avdc_train::trainer::StopFlag::install(),
            command: command_line(),
        })?;
        print!("{}", crate::eval_cmd::ablate_table(&s.rows));
        println!(
            "{}: {}, {}, {}",
            if s.finished {
                "finished"
            } else {
                "stopped early (run again to continue)"
            },
            s.results_csv.display(),
            s.plot_png.display(),
            s.plot_svg.display()
        );
        Ok(exit::OK)
    })
}
