//! `avdc-ablate`: the front end of [`avdc_train::ablate`]. The arms' configs are resolved here, at the
//! command line: the preset with `--set`, the arm's own setting, then that arm's `--arm-set`s. `--arm` (or a
//! Slurm array's `SLURM_ARRAY_TASK_ID`) runs one arm, so that a scheduler can start the arms as separate jobs;
//! `collect` then draws the results of whichever arm folders exist.

use std::ffi::OsString;
use std::path::PathBuf;

use avdc_train::ablate::{self, AblateOptions, Ablation, Arm};
use avdc_train::trainer::RunConfig;
use avdc_train::trainer::config::{Override, SamplingSteps};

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
    /// The ablation to run, or `collect`.
    #[command(subcommand)]
    pub command: AblateCommand,
}

/// What `avdc-ablate` does.
#[derive(Debug, clap::Subcommand)]
pub enum AblateCommand {
    /// cat.c vs cat.t first-frame conditioning (arms cat_c, cat_t).
    FirstFrame(ArmsArgs),
    /// CLIP vs T5 text encoder (arms clip, t5; the t5 arm's files through --arm-set).
    TextEncoder(ArmsArgs),
    /// Redraw OUT/results.csv and the plot from the arm folders OUT holds (after the arms ran as separate
    /// jobs), naming the arms that have no evaluation yet.
    Collect {
        /// The ablation's output folder.
        out: PathBuf,
    },
}

/// The arguments of an ablation run.
#[derive(Debug, clap::Args)]
pub struct ArmsArgs {
    /// Run only this arm (default: all, one after the other; a Slurm array's SLURM_ARRAY_TASK_ID picks
    /// the arm by index when this is not given).
    #[arg(long)]
    pub arm: Option<String>,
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
    pub arm_sets: Vec<ArmOverride>,
    /// Overrides for both arms, limits, device.
    #[command(flatten)]
    pub flags: RunFlags,
}

/// The arm names this invocation runs: `--arm`, else the one `SLURM_ARRAY_TASK_ID` indexes, else all.
fn selected(ablation: Ablation, a: &ArmsArgs) -> anyhow::Result<Vec<&'static str>> {
    let names = ablation.arms();
    let pick = match (&a.arm, std::env::var("SLURM_ARRAY_TASK_ID")) {
        (Some(arm), _) => names.iter().position(|n| n == arm).ok_or_else(|| {
            exit::Usage(format!(
                "--arm {arm:?} is not an arm of this ablation (its arms: {})",
                names.join(", ")
            ))
        })?,
        (None, Ok(id)) => id
            .trim()
            .parse::<usize>()
            .ok()
            .filter(|&i| i < names.len())
            .ok_or_else(|| {
                exit::Usage(format!(
                    "SLURM_ARRAY_TASK_ID={id:?} picks no arm (0..{} for {}; or pass --arm)",
                    names.len() - 1,
                    names.join(", ")
                ))
            })?,
        (None, Err(_)) => return Ok(names.to_vec()),
    };
    Ok(vec![names[pick]])
}

/// One `--arm-set ARM:KEY=VALUE`.
#[derive(Debug, Clone)]
pub struct ArmOverride {
    /// The arm it applies to.
    pub arm: String,
    /// The override.
    pub set: Override,
}

impl std::str::FromStr for ArmOverride {
    type Err = String;

    fn from_str(s: &str) -> Result<ArmOverride, String> {
        let (arm, set) = s
            .split_once(':')
            .ok_or_else(|| format!("{s:?} must be ARM:KEY=VALUE"))?;
        Ok(ArmOverride {
            arm: arm.to_string(),
            set: set.parse()?,
        })
    }
}

/// The arms to run: the preset with `--set`, each arm's setting, then its `--arm-set`s.
fn arms(ablation: Ablation, a: &ArmsArgs) -> anyhow::Result<Vec<Arm>> {
    let names = ablation.arms();
    if let Some(o) = a.arm_sets.iter().find(|o| !names.contains(&o.arm.as_str())) {
        return Err(exit::Usage(format!(
            "--arm-set {}:{} names no arm of this ablation (its arms: {})",
            o.arm,
            o.set,
            names.join(", ")
        ))
        .into());
    }
    let preset = RunConfig::load(&a.config, &a.flags.set.sets)?;
    selected(ablation, a)?
        .iter()
        .map(|name| {
            let own: Vec<Override> = a
                .arm_sets
                .iter()
                .filter(|o| o.arm == *name)
                .map(|o| o.set.clone())
                .collect();
            let config = ablation.arm_config(name, &preset)?.with_overrides(&own)?;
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
        let (ablation, a) = match a.command {
            AblateCommand::FirstFrame(a) => (Ablation::FirstFrame, a),
            AblateCommand::TextEncoder(a) => (Ablation::TextEncoder, a),
            AblateCommand::Collect { out } => {
                let ablation = ablate::ablation_in(&out).ok_or_else(|| {
                    exit::Usage(format!(
                        "{}: no arm folder of an ablation (cat_c, cat_t, clip or t5) in it",
                        out.display()
                    ))
                })?;
                let s = ablate::collect(ablation, &out, true)?;
                print_summary(&s, "collected");
                return Ok(exit::OK);
            }
        };
        let (device, devices) = a.flags.devices()?;
        let s = ablate::ablate(&AblateOptions {
            ablation,
            arms: arms(ablation, &a)?,
            data: a.data.clone(),
            out: a.out.clone(),
            steps: a.steps,
            max_steps: a.flags.max_steps,
            eval_every: a.eval_every,
            eval_samples: a.eval_samples,
            eval_steps: a.eval_steps,
            time_budget: a.flags.time_budget,
            device,
            devices,
            stop: avdc_train::trainer::StopFlag::install(),
            command: command_line(),
        })?;
        let state = if s.finished {
            "finished"
        } else {
            "stopped early (run again to continue)"
        };
        print_summary(&s, state);
        Ok(exit::OK)
    })
}

/// The results table and where the files are.
fn print_summary(s: &ablate::AblateSummary, state: &str) {
    print!("{}", crate::eval_cmd::ablate_table(&s.rows));
    println!(
        "{state}: {}, {}, {}",
        s.results_csv.display(),
        s.plot_png.display(),
        s.plot_svg.display()
    );
    if !s.missing.is_empty() {
        println!("no evaluation yet for arm(s): {}", s.missing.join(", "));
    }
}
