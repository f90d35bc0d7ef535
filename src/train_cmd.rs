//! Front ends of the training side: `avdc-train`, `avdc-ablate`, `avdc-finetune`, and the argument pieces they
//! share with `avdc-eval` ([`crate::eval_cmd`]) and `avdc-sample` ([`crate::sample_cmd`]). Each `run_*` takes the argument list and returns the process exit code ([`crate::exit`]).

use std::ffi::OsString;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, anyhow};
use avdc_train::trainer::ablate::{AblateOptions, Ablation, ablate};
use avdc_train::trainer::load::WeightsChoice;
use avdc_train::trainer::{
    ConfigSource, StopFlag, StopReason, TrainError, TrainOptions, parse_device, train,
};

use crate::exit;

/// Exit-code paragraph of the training tools.
pub const HELP: &str = "Exit codes: 0 done (also: stopped by --max-steps, --time-budget or SIGTERM/SIGINT after \
writing a checkpoint, or the run was already finished); 1 error; 2 usage; 3 the run is locked by another process.";

/// Parses `55m`, `1h30m`, `90s`, `2h`, or plain seconds.
pub fn parse_duration(s: &str) -> Result<Duration, String> {
    let s = s.trim();
    if let Ok(secs) = s.parse::<f64>() {
        return Duration::try_from_secs_f64(secs)
            .map_err(|_| format!("bad duration {s:?} (examples: 55m, 1h30m, 90s)"));
    }
    let mut total = 0f64;
    let mut num = String::new();
    for c in s.chars() {
        if c.is_ascii_digit() || c == '.' {
            num.push(c);
            continue;
        }
        let v: f64 = num
            .parse()
            .map_err(|_| format!("bad duration {s:?} (examples: 55m, 1h30m, 90s)"))?;
        num.clear();
        total += v * match c {
            'h' => 3600.0,
            'm' => 60.0,
            's' => 1.0,
            _ => return Err(format!("bad duration unit {c:?} in {s:?} (use h, m, s)")),
        };
    }
    if !num.is_empty() {
        return Err(format!(
            "bad duration {s:?}: number without unit at the end"
        ));
    }
    Duration::try_from_secs_f64(total)
        .map_err(|_| format!("bad duration {s:?} (examples: 55m, 1h30m, 90s)"))
}

/// A guidance weight: any finite float (NaN and infinities would turn every sample into NaN).
pub(crate) fn guidance_arg(s: &str) -> Result<f64, String> {
    let g: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a number (valid: any finite number, e.g. 0, 1.5)"))?;
    if g.is_finite() {
        Ok(g)
    } else {
        Err(format!(
            "{s} is not a valid guidance weight (valid: any finite number, e.g. 0, 1.5)"
        ))
    }
}

/// A count of 1 or more.
pub(crate) fn positive_arg(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!(
            "{s:?} is out of range (valid: a whole number, 1 or more)"
        )),
    }
}

pub(crate) fn weights_arg(s: &str) -> Result<WeightsChoice, String> {
    WeightsChoice::parse(s).ok_or_else(|| format!("--weights must be ema or online, not {s:?}"))
}

/// Options every training-side tool shares.
#[derive(Debug, Clone, clap::Args)]
pub struct DeviceArg {
    /// Backend: cpu (burn's flex CPU backend, default), vulkan, wgpu, cuda[:N] (GPU ones need the cargo feature).
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

/// `avdc-train` arguments.
#[derive(Debug, clap::Parser)]
#[command(
    name = "avdc-train",
    version,
    about = "Train (or resume) an AVDC video diffusion run; `describe` prints a model, `import-avdc` converts an original checkpoint",
    args_conflicts_with_subcommands = true,
    after_help = HELP
)]
pub struct TrainArgs {
    /// Subcommand (omit to train).
    #[command(subcommand)]
    pub command: Option<TrainSub>,
    /// Run options.
    #[command(flatten)]
    pub run: RunArgs,
}

/// The training options of `avdc-train`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Preset for a new run (configs/*.toml); ignored when the run exists (its saved config is used).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run folder (config, checkpoints, metrics, samples).
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Config override, repeatable (`--set train.steps=1000`); on --resume only how-long/how-often/data-path
    /// keys may change.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Continue the run from its newest valid checkpoint (starts it if the folder does not exist yet).
    #[arg(long)]
    pub resume: bool,
    /// Stop this invocation at step N (checkpointed); the run's own target stays train.steps.
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// Checkpoint and exit 0 before this much wall time (e.g. 55m for an hourly cron job).
    #[arg(long, value_parser = parse_duration)]
    pub time_budget: Option<Duration>,
    /// Device.
    #[command(flatten)]
    pub device: DeviceArg,
}

/// Subcommands of `avdc-train`.
#[derive(Debug, clap::Subcommand)]
pub enum TrainSub {
    /// Print the module tree and parameter count of a config's model.
    Describe {
        /// Preset file.
        #[arg(long)]
        config: PathBuf,
        /// Config overrides.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Module depth to print.
        #[arg(long, default_value_t = 3)]
        depth: usize,
        /// JSON output.
        #[arg(long)]
        json: bool,
    },
    /// Benchmark a preset on random data: training step, DDIM sample, peak RSS, checkpoint I/O (JSON).
    Bench {
        /// Preset file.
        #[arg(long)]
        config: PathBuf,
        /// Config overrides.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Batch size of the training steps.
        #[arg(long, default_value_t = 1)]
        batch: usize,
        /// Batch size of the DDIM sample (default: --batch).
        #[arg(long, value_parser = positive_arg)]
        sample_batch: Option<usize>,
        /// Timed training steps (after one warm-up step).
        #[arg(long, default_value_t = 3)]
        steps: usize,
        /// DDIM steps of the timed sample.
        #[arg(long, default_value_t = 10)]
        sample_steps: usize,
        /// Timed samples (the median is reported; the first is not a warm-up).
        #[arg(long, default_value_t = 1)]
        sample_repeats: usize,
        /// Also time a checkpoint save and load.
        #[arg(long)]
        checkpoint_io: bool,
        /// CPU thread counts to measure, e.g. `1,2` (default: one thread per core, what a run uses). With
        /// several, the rounds interleave them and the summary gives each one's speed-up over the first.
        #[arg(long, value_delimiter = ',', value_parser = positive_arg)]
        threads: Vec<usize>,
        /// Rounds at each thread count.
        #[arg(long, default_value_t = 1, value_parser = positive_arg)]
        rounds: usize,
        /// Instead of whole steps, time each part of one (UNet forward, forward + backward without
        /// replicas, Adam, the fused kernels) at every --threads count, --rounds calls each: the speed-up
        /// and parallel efficiency per operation.
        #[arg(long)]
        ops: bool,
        /// Run one configuration in this process and print its report (what each round of a series runs).
        #[arg(long, hide = true)]
        single: bool,
        /// Device.
        #[command(flatten)]
        device: DeviceArg,
    },
    /// Build a run folder from an original AVDC checkpoint (`model-N.pt`).
    ImportAvdc {
        /// The `.pt` file.
        file: PathBuf,
        /// Preset the checkpoint was trained with: metaworld, ithor, bridge, or a config file.
        #[arg(long)]
        preset: String,
        /// New run folder.
        #[arg(long)]
        out: PathBuf,
        /// Config overrides (e.g. data.path).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
    },
}

pub(crate) fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

pub(crate) fn report(tool: &str, r: anyhow::Result<i32>) -> i32 {
    match r {
        Ok(code) => code,
        Err(e) => {
            let code = e
                .downcast_ref::<TrainError>()
                .map_or(exit::ERROR, TrainError::exit_code);
            exit::print_error(tool, &e);
            code
        }
    }
}

/// Resolves a preset name (`metaworld`) or path to a config file.
pub fn preset_path(name: &str) -> PathBuf {
    let p = PathBuf::from(name);
    if p.exists() || name.contains('/') || name.ends_with(".toml") {
        return p;
    }
    let local = PathBuf::from("configs").join(format!("{name}.toml"));
    if local.exists() {
        return local;
    }
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(format!("{name}.toml"))
}

/// Runs training with the given options, printing a one-line summary. Returns the exit code.
pub fn run_training(
    args: &RunArgs,
    init_weights: Option<Vec<u8>>,
    config: Option<ConfigSource>,
) -> anyhow::Result<i32> {
    let run = args
        .run
        .clone()
        .ok_or_else(|| anyhow!("--run DIR is required"))?;
    let device = parse_device(&args.device.device)?;
    let config = config.or_else(|| args.config.clone().map(ConfigSource::Preset));
    let outcome = train(&TrainOptions {
        run: run.clone(),
        config,
        sets: args.sets.clone(),
        resume: args.resume,
        max_steps: args.max_steps,
        time_budget: args.time_budget,
        device,
        init_weights,
        command: command_line(),
        stop: StopFlag::install(),
    })?;
    let why = match outcome.reason {
        StopReason::Finished if outcome.step == outcome.started_at => {
            "the run was already finished"
        }
        other => other.describe(),
    };
    println!(
        "{}: step {} ({why}); checkpoint {}; loss {}",
        run.display(),
        outcome.step,
        outcome
            .checkpoint
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "none".into()),
        outcome
            .last_loss
            .map(|l| format!("{l:.5}"))
            .unwrap_or_else(|| "-".into())
    );
    Ok(exit::OK)
}

/// `avdc-train`.
pub fn run_train(args: impl IntoIterator<Item = OsString>) -> i32 {
    let a: TrainArgs = match exit::parse(args) {
        Ok(a) => a,
        Err(code) => return code,
    };
    report(
        "avdc-train",
        (|| match &a.command {
            None => run_training(&a.run, None, None),
            Some(TrainSub::Describe {
                config,
                sets,
                depth,
                json,
            }) => {
                let cfg = avdc_train::trainer::RunConfig::load(config, sets)?;
                let d = avdc_train::model::describe(&cfg.model, &parse_device("cpu")?)?;
                let text = if *json {
                    serde_json::to_string_pretty(&d)? + "\n"
                } else {
                    d.to_text(*depth)
                };
                // A closed pipe (`| head`) is not an error worth a panic.
                use std::io::Write;
                let _ = std::io::stdout().write_all(text.as_bytes());
                Ok(exit::OK)
            }
            Some(TrainSub::Bench {
                config,
                sets,
                batch,
                sample_batch,
                steps,
                sample_steps,
                sample_repeats,
                checkpoint_io,
                threads,
                rounds,
                ops,
                single,
                device,
            }) => {
                use avdc_train::trainer::bench;
                let cfg = avdc_train::trainer::RunConfig::load(config, sets)?;
                let threads = if threads.is_empty() {
                    vec![rayon::current_num_threads()]
                } else {
                    threads.clone()
                };
                let device_name = device.device.clone();
                let device = parse_device(&device.device)?;
                if *ops {
                    let r = bench::ops_series(&cfg, *batch, &threads, *rounds, &device)?;
                    eprint!("{}", r.table());
                    println!("{}", serde_json::to_string_pretty(&r)?);
                    return Ok(exit::OK);
                }
                let opts = bench::BenchOptions {
                    batch: *batch,
                    sample_batch: sample_batch.unwrap_or(*batch),
                    steps: *steps,
                    sample_steps: *sample_steps,
                    sample_repeats: *sample_repeats,
                    checkpoint_io: *checkpoint_io,
                };
                if *single {
                    // One configuration, in a pool of the one thread count given (a run of a series).
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads[0])
                        .build()
                        .map_err(|e| anyhow!("a pool of {} threads: {e}", threads[0]))?;
                    let r = pool.install(|| bench::bench(&cfg, opts, &device))?;
                    println!("{}", serde_json::to_string(&r)?);
                    return Ok(exit::OK);
                }
                let mut args: Vec<OsString> = vec!["bench".into(), "--single".into()];
                args.extend(["--config".into(), config.clone().into_os_string()]);
                for s in sets {
                    args.extend(["--set".into(), s.into()]);
                }
                for (flag, v) in [
                    ("--batch", opts.batch),
                    ("--sample-batch", opts.sample_batch),
                    ("--steps", opts.steps),
                    ("--sample-steps", opts.sample_steps),
                    ("--sample-repeats", opts.sample_repeats),
                ] {
                    args.extend([flag.into(), v.to_string().into()]);
                }
                if opts.checkpoint_io {
                    args.push("--checkpoint-io".into());
                }
                args.extend(["--device".into(), device_name.clone().into()]);
                let exe =
                    std::env::current_exe().context("finding this program to run the rounds")?;
                let r = bench::series(&exe, &args, opts, &threads, *rounds)?;
                eprint!("{}", r.table());
                println!("{}", serde_json::to_string_pretty(&r)?);
                Ok(exit::OK)
            }
            Some(TrainSub::ImportAvdc {
                file,
                preset,
                out,
                sets,
            }) => {
                let cfg = avdc_train::trainer::RunConfig::load(&preset_path(preset), sets)?;
                let r = avdc_train::trainer::import::import_avdc(file, cfg, out)
                    .with_context(|| format!("importing {}", file.display()))?;
                println!(
                    "{}: imported step {} ({} tensors, EMA + online + Adam) into {}",
                    file.display(),
                    r.step,
                    r.tensors,
                    r.checkpoint.display()
                );
                Ok(exit::OK)
            }
        })(),
    )
}

/// `avdc-ablate` arguments.
#[derive(Debug, clap::Parser)]
#[command(
    name = "avdc-ablate",
    version,
    about = "Run an appendix-E ablation (first-frame conditioning or text encoder): two arms, evaluated as they train",
    after_help = HELP
)]
pub struct AblateArgs {
    /// `first-frame` (cat_c vs cat_t) or `text-encoder` (clip vs t5).
    pub ablation: String,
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
    /// Sampling steps of the evaluations (default: the preset's sample.steps, else diffusion.sampling_timesteps).
    #[arg(long)]
    pub eval_sampling_steps: Option<usize>,
    /// Override for both arms, repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Override for one arm, repeatable: `ARM:KEY=VALUE` (e.g. `t5:text.weights=weights/t5-base/model.safetensors`).
    #[arg(long = "arm-set", value_name = "ARM:KEY=VALUE")]
    pub arm_sets: Vec<String>,
    /// Stop (checkpointed) before this much wall time; the next invocation continues.
    #[arg(long, value_parser = parse_duration)]
    pub time_budget: Option<Duration>,
    /// Device.
    #[command(flatten)]
    pub device: DeviceArg,
}

/// `avdc-ablate`.
pub fn run_ablate(args: impl IntoIterator<Item = OsString>) -> i32 {
    let a: AblateArgs = match exit::parse(args) {
        Ok(a) => a,
        Err(code) => return code,
    };
    let ablation = match a.ablation.as_str() {
        "first-frame" => Ablation::FirstFrame,
        "text-encoder" => Ablation::TextEncoder,
        other => {
            eprintln!(
                "avdc-ablate: unknown ablation {other:?} (expected first-frame or text-encoder)"
            );
            return exit::USAGE;
        }
    };
    let mut arm_sets = Vec::new();
    let arm_names: Vec<&str> = ablation.arms().iter().map(|(name, _)| *name).collect();
    for s in &a.arm_sets {
        match s.split_once(':') {
            Some((arm, _)) if !arm_names.contains(&arm) => {
                eprintln!(
                    "avdc-ablate: --arm-set {s:?} names no arm of this ablation (its arms: {})",
                    arm_names.join(", ")
                );
                return exit::USAGE;
            }
            Some((arm, set)) => arm_sets.push((arm.to_string(), set.to_string())),
            None => {
                eprintln!("avdc-ablate: --arm-set {s:?} must be ARM:KEY=VALUE");
                return exit::USAGE;
            }
        }
    }
    report(
        "avdc-ablate",
        (|| {
            let s = ablate(&AblateOptions {
                ablation,
                config: a.config.clone(),
                data: a.data.clone(),
                out: a.out.clone(),
                steps: a.steps,
                eval_every: a.eval_every,
                eval_samples: a.eval_samples,
                eval_sampling_steps: a.eval_sampling_steps,
                sets: a.sets.clone(),
                arm_sets: arm_sets.clone(),
                time_budget: a.time_budget,
                device: parse_device(&a.device.device)?,
                stop: StopFlag::install(),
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
        })(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations() {
        assert_eq!(parse_duration("55m").unwrap(), Duration::from_secs(3300));
        assert_eq!(parse_duration("1h30m").unwrap(), Duration::from_secs(5400));
        assert_eq!(parse_duration("90").unwrap(), Duration::from_secs(90));
        assert!(parse_duration("5x").is_err());
        assert!(parse_duration("5m3").is_err());
        assert!(parse_duration("inf").is_err());
        assert!(parse_duration("-3").is_err());
        assert!(parse_duration("99999999999999999999h").is_err());
    }
}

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
    /// Source weights: `ema` (default) or `online`.
    #[arg(long, default_value = "ema", value_parser = weights_arg)]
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
    /// Learning rate of the new run.
    #[arg(long)]
    pub lr: Option<f64>,
    /// Config override, repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Stop this invocation at step N.
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// Checkpoint and exit 0 before this much wall time.
    #[arg(long, value_parser = parse_duration)]
    pub time_budget: Option<Duration>,
    /// Device.
    #[command(flatten)]
    pub device: DeviceArg,
}

/// `avdc-finetune`.
pub fn run_finetune(args: impl IntoIterator<Item = OsString>) -> i32 {
    let a: FinetuneArgs = match exit::parse(args) {
        Ok(a) => a,
        Err(code) => return code,
    };
    report(
        "avdc-finetune",
        (|| {
            let device = parse_device(&a.device.device)?;
            let outcome = avdc_finetune::finetune(avdc_finetune::FinetuneOptions {
                from: a.from.clone(),
                weights: a.weights,
                data: a.data.clone(),
                config: a.config.clone(),
                steps: a.steps,
                lr: a.lr,
                train: TrainOptions {
                    run: a.run.clone(),
                    config: None,
                    sets: a.sets.clone(),
                    resume: true,
                    max_steps: a.max_steps,
                    time_budget: a.time_budget,
                    device,
                    init_weights: None,
                    command: command_line(),
                    stop: StopFlag::install(),
                },
            })
            .map_err(|e| match e {
                avdc_finetune::FinetuneError::Train(t) => anyhow::Error::new(t),
                other => anyhow::Error::new(other),
            })?;
            let why = outcome.reason.describe();
            println!(
                "{}: step {} ({why}), fine-tuned from {}",
                a.run.display(),
                outcome.step,
                a.from.display()
            );
            Ok(exit::OK)
        })(),
    )
}
