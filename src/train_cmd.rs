//! `avdc-train`: train or resume a run ([`avdc_train::trainer::train`]); `describe` prints a config's model,
//! `bench` times it on random data, `import-avdc` turns an original checkpoint into a run folder.

use std::ffi::OsString;
use std::path::PathBuf;

use anyhow::{Context, anyhow};
use avdc_train::bench;
use avdc_train::trainer::{RunConfig, StopReason, TrainOutcome, train};

use crate::cli::{DeviceFlag, HELP, RunFlags, SetFlags, positive_arg};
use crate::exit;

/// `avdc-train` arguments.
#[derive(Debug, clap::Parser)]
#[command(
    name = "avdc-train",
    version,
    about = "Train (or resume) an AVDC video diffusion run; `describe` prints a model, `bench` times one, `import-avdc` converts an original checkpoint",
    args_conflicts_with_subcommands = true,
    after_help = HELP
)]
pub struct TrainArgs {
    /// Subcommand (omit to train).
    #[command(subcommand)]
    pub command: Option<TrainSub>,
    /// Preset for a new run (configs/*.toml); ignored when the run exists (its saved config is used).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run folder (config, checkpoints, metrics, samples).
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Continue the run from its newest valid checkpoint (starts it from --config if the folder does not exist
    /// yet).
    #[arg(long)]
    pub resume: bool,
    /// Overrides, limits, device.
    #[command(flatten)]
    pub flags: RunFlags,
}

/// Subcommands of `avdc-train`.
#[derive(Debug, clap::Subcommand)]
pub enum TrainSub {
    /// Print the module tree and parameter count of a config's model.
    Describe {
        /// Preset file.
        #[arg(long)]
        config: PathBuf,
        /// Overrides.
        #[command(flatten)]
        set: SetFlags,
        /// Module depth to print.
        #[arg(long, default_value_t = 3)]
        depth: usize,
        /// JSON output.
        #[arg(long)]
        json: bool,
    },
    /// Benchmark a preset on random data: training step, DDIM sample, peak RSS, checkpoint I/O (JSON).
    Bench(BenchArgs),
    /// Build a run folder from an original AVDC checkpoint (`model-N.pt`).
    ImportAvdc {
        /// The `.pt` file.
        file: PathBuf,
        /// The preset the checkpoint was trained with (configs/metaworld.toml, ithor.toml, bridge.toml).
        #[arg(long)]
        config: PathBuf,
        /// New run folder.
        #[arg(long)]
        out: PathBuf,
        /// Overrides (e.g. data.path).
        #[command(flatten)]
        set: SetFlags,
    },
}

/// `avdc-train bench` arguments.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Preset file.
    #[arg(long)]
    pub config: PathBuf,
    /// Overrides.
    #[command(flatten)]
    pub set: SetFlags,
    /// Batch size of the training steps.
    #[arg(long, default_value_t = 1, value_parser = positive_arg)]
    pub batch: usize,
    /// Batch size of the DDIM sample (default: --batch).
    #[arg(long, value_parser = positive_arg)]
    pub sample_batch: Option<usize>,
    /// Timed training steps (after one warm-up step).
    #[arg(long, default_value_t = 3)]
    pub steps: usize,
    /// DDIM steps of the timed sample.
    #[arg(long, default_value_t = 10)]
    pub sample_steps: usize,
    /// Timed samples (the median is reported; the first is not a warm-up).
    #[arg(long, default_value_t = 1)]
    pub sample_repeats: usize,
    /// Also time a checkpoint save and load.
    #[arg(long)]
    pub checkpoint_io: bool,
    /// CPU thread counts to measure, e.g. `1,2` (default: one thread per core, what a run uses). With
    /// several, the rounds interleave them and the summary gives each one's speed-up over the first.
    #[arg(long, value_delimiter = ',', value_parser = positive_arg)]
    pub threads: Vec<usize>,
    /// Rounds at each thread count.
    #[arg(long, default_value_t = 1, value_parser = positive_arg)]
    pub rounds: usize,
    /// Instead of whole steps, time each part of one (UNet forward, forward + backward without
    /// replicas, Adam, the fused kernels) at every --threads count, --rounds calls each: the speed-up
    /// and parallel efficiency per operation.
    #[arg(long)]
    pub ops: bool,
    /// Run one configuration in this process and print its report (what each round of a series runs).
    #[arg(long, hide = true)]
    pub single: bool,
    /// Device.
    #[command(flatten)]
    pub device: DeviceFlag,
}

/// `avdc-train`.
pub fn run_train(args: impl IntoIterator<Item = OsString>) -> i32 {
    exit::main("avdc-train", args, |a: TrainArgs| match a.command {
        None => {
            let run = a
                .run
                .clone()
                .ok_or_else(|| exit::Usage("--run DIR is required".into()))?;
            let mut opts = a.flags.train_options(run.clone())?;
            opts.resume = a.resume;
            // A new run's config: the preset with the overrides. An existing run's saved config takes them
            // instead (in `train`, under the run's lock), so the preset is read only when there is none.
            if !run.join("config.toml").exists()
                && let Some(preset) = &a.config
            {
                opts.config = Some(RunConfig::load(preset, &a.flags.set.sets)?);
            }
            let outcome = train(&opts)?;
            print_outcome(&run, &outcome, "");
            Ok(exit::OK)
        }
        Some(TrainSub::Describe {
            config,
            set,
            depth,
            json,
        }) => {
            let cfg = RunConfig::load(&config, &set.sets)?;
            let unet = cfg.unet(cfg.text.token_width_or_documented());
            let d = avdc_train::model::describe(&unet, &burn::tensor::Device::flex())?;
            let text = if json {
                serde_json::to_string_pretty(&d)? + "\n"
            } else {
                d.to_text(depth)
            };
            // A closed pipe (`| head`) is not an error worth a panic.
            use std::io::Write;
            let _ = std::io::stdout().write_all(text.as_bytes());
            Ok(exit::OK)
        }
        Some(TrainSub::Bench(b)) => run_bench(&b),
        Some(TrainSub::ImportAvdc {
            file,
            config,
            out,
            set,
        }) => {
            let cfg = RunConfig::load(&config, &set.sets)?;
            let r = avdc_train::import::import_avdc(&file, cfg, &out)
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
    })
}

/// The one-line summary of a training invocation (`what` follows the reason, e.g. where it was fine-tuned
/// from).
pub(crate) fn print_outcome(run: &std::path::Path, outcome: &TrainOutcome, what: &str) {
    let why = match outcome.reason {
        StopReason::Finished if outcome.step == outcome.started_at => {
            "the run was already finished"
        }
        other => other.describe(),
    };
    println!(
        "{}: step {} ({why}){what}; checkpoint {}; loss {}",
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
}

/// `avdc-train bench`: one configuration in this process (`--single`, `--ops`), or a series of fresh processes
/// of this program, one per round and thread count.
fn run_bench(b: &BenchArgs) -> anyhow::Result<i32> {
    let cfg = RunConfig::load(&b.config, &b.set.sets)?;
    let threads = if b.threads.is_empty() {
        vec![rayon::current_num_threads()]
    } else {
        b.threads.clone()
    };
    let (device, info) = b.device.open()?;
    if b.ops {
        let r = bench::ops_series(&cfg, b.batch, &threads, b.rounds, &device)?;
        eprint!("{}", r.table());
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(exit::OK);
    }
    let opts = bench::BenchOptions {
        batch: b.batch,
        sample_batch: b.sample_batch.unwrap_or(b.batch),
        steps: b.steps,
        sample_steps: b.sample_steps,
        sample_repeats: b.sample_repeats,
        checkpoint_io: b.checkpoint_io,
    };
    if b.single {
        // One configuration, in a pool of the one thread count given (a run of a series).
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads[0])
            .build()
            .map_err(|e| anyhow!("a pool of {} threads: {e}", threads[0]))?;
        let mut r = pool.install(|| bench::bench(&cfg, opts, &device))?;
        r.device = info.to_string();
        println!("{}", serde_json::to_string(&r)?);
        return Ok(exit::OK);
    }
    let mut args: Vec<OsString> = vec!["bench".into(), "--single".into()];
    args.extend(["--config".into(), b.config.clone().into_os_string()]);
    for s in &b.set.sets {
        args.extend(["--set".into(), s.to_string().into()]);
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
    args.extend(["--device".into(), b.device.device.clone().into()]);
    let exe = std::env::current_exe().context("finding this program to run the rounds")?;
    let r = bench::series(&exe, &args, opts, &threads, b.rounds)?;
    eprint!("{}", r.table());
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(exit::OK)
}
