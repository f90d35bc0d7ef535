//! `avdc-eval`: the front end of [`avdc_train::eval`]. Its own module so that the evaluation's flags,
//! reports and tables live in one place, apart from the training tools.
//!
//! One checkpoint: the report goes to `OUT/step-<N>.json` and `OUT/step-<N>.md` (OUT defaults to `RUN/eval`)
//! and, with `--json`, to stdout; the clips are `--eval-set`, else `OUT/eval-set.json`, else drawn and written
//! there. `--checkpoints` sweeps a run's kept checkpoints into the same folder
//! ([`avdc_train::eval::sweep`]).

use std::ffi::OsString;
use std::path::PathBuf;

use avdc_train::ablate::EvalPoint;
use avdc_train::eval::metrics::{definitions_help, fmt_value};
use avdc_train::eval::report::evaluate_into;
use avdc_train::eval::sweep::{Selection, SweepOptions, sweep};
use avdc_train::eval::{EvalOptions, EvalReport};

use crate::cli::{LOAD_HELP as HELP, SamplingFlags, positive_arg};
use crate::exit;

fn long_help() -> String {
    format!(
        "{}\nReport folder (--out, default RUN/eval): step-<N>.json (every metric at the last frame and averaged \
over frames, overall, per task and per frame, with the run, checkpoint step, weights, sampler, seeds, eval-set \
digest, text encoder, metric definitions and tool version: byte-identical for the same command apart from \
`timing`), step-<N>.md (per-task table), eval-set.json (the clips, when drawn); with --checkpoints also \
eval-sweep.csv (step,metric,mean,stderr,n), eval-sweep.json (its settings) and \
eval-sweep-{{mse,psnr,ssim}}.{{png,svg}}.\n\n{HELP}",
        definitions_help()
    )
}

fn selection_arg(s: &str) -> Result<Selection, String> {
    Selection::parse(s)
}

/// `avdc-eval` arguments.
#[derive(Debug, clap::Parser)]
#[command(
    name = "avdc-eval",
    version,
    about = "Last-frame MSE (paper appendix E), per-frame MSE, PSNR and SSIM of a run's checkpoint(s) on frozen held-out clips",
    after_help = HELP,
    after_long_help = long_help()
)]
pub struct EvalArgs {
    /// Run folder (its newest valid checkpoint; with --checkpoints, the kept ones).
    #[arg(long, conflicts_with = "checkpoint")]
    pub run: Option<PathBuf>,
    /// Checkpoint folder (RUN/checkpoints/<step>).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Dataset folder (the run's training dataset → its held-out split; another dataset → all of it).
    #[arg(long)]
    pub data: PathBuf,
    /// A frozen eval set (`avdc-data eval-set`, or an eval-set.json an earlier evaluation wrote): exactly these
    /// clips; a dataset with other videos is refused.
    #[arg(long, conflicts_with = "samples")]
    pub eval_set: Option<PathBuf>,
    /// Clips to draw (with --seed) when no eval set is given or found in --out.
    #[arg(long, default_value_t = 32, value_parser = positive_arg)]
    pub samples: usize,
    /// Seed of the noise (batch i: seed + i), and of the clip draw when the set is drawn.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Videos per batch (1 or more; part of the noise rule, so keep it to reproduce a report).
    #[arg(long, default_value_t = 8, value_parser = positive_arg)]
    pub batch: usize,
    /// Report folder. Default: RUN/eval of the evaluated run.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Sweep the run's kept checkpoints: `all`, `every:N` (steps that are multiples of N) or a list of steps
    /// (`100,200,400`). Resumable: steps already in OUT/eval-sweep.csv are skipped. Needs --run.
    #[arg(long, value_parser = selection_arg, requires = "run")]
    pub checkpoints: Option<Selection>,
    /// Also print the report JSON on stdout (one checkpoint).
    #[arg(long, conflicts_with = "checkpoints")]
    pub json: bool,
    /// Steps, guidance, weights, overrides, device.
    #[command(flatten)]
    pub sampling: SamplingFlags,
}

fn print_report(r: &EvalReport) {
    let o = &r.overall;
    println!(
        "step {}: last-frame MSE {}, PSNR {} dB, SSIM {} (n = {}; {} weights, {} {} steps, guidance {})",
        r.step,
        o.mse_last.display(5),
        o.psnr_frames.display(2),
        o.ssim_frames.display(4),
        r.n,
        r.weights.label(),
        r.sampler.kind.to_uppercase(),
        r.sampler.steps,
        r.sampler.guidance
    );
    println!(
        "clips: {} (eval set {})",
        r.eval_set.videos,
        avdc_train::trainer::short_digest(&r.eval_set.digest)
    );
    println!("text encoder: {}", r.text_encoder);
    println!(
        "  {:<28} {:>3}  {:<22} {:<18} SSIM",
        "task", "n", "last-frame MSE", "PSNR (dB)"
    );
    for (task, m) in &r.per_task {
        println!(
            "  {task:<28} {:>3}  {:<22} {:<18} {}",
            m.n,
            m.mse_last.display(5),
            m.psnr_frames.display(2),
            m.ssim_frames.display(4)
        );
    }
}

/// `avdc-eval`.
pub fn run_eval(args: impl IntoIterator<Item = OsString>) -> i32 {
    exit::main("avdc-eval", args, |a: EvalArgs| {
        let checkpoint = a
            .run
            .clone()
            .or_else(|| a.checkpoint.clone())
            .ok_or_else(|| exit::Usage("give --run DIR or --checkpoint DIR".into()))?;
        let out = a
            .out
            .clone()
            .unwrap_or_else(|| avdc_train::trainer::data::run_folder_of(&checkpoint).join("eval"));
        let opts = EvalOptions {
            model: a.sampling.model(checkpoint)?,
            data: a.data.clone(),
            samples: a.samples,
            seed: a.seed,
            batch: a.batch,
            eval_set: a.eval_set.clone(),
        };
        if let Some(select) = &a.checkpoints {
            let s = sweep(&SweepOptions {
                eval: opts,
                out: out.clone(),
                select: select.clone(),
            })?;
            let list = |v: &[u64]| {
                if v.is_empty() {
                    "none".to_string()
                } else {
                    v.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")
                }
            };
            println!(
                "evaluated steps: {}; already in the CSV: {}",
                list(&s.evaluated),
                list(&s.skipped)
            );
            for (step, why) in &s.failed {
                println!("not evaluated (tried again next time): step {step}: {why}");
            }
            println!("wrote {}", s.csv.display());
            for p in &s.plots {
                println!("wrote {}", p.display());
            }
            return Ok(exit::OK);
        }
        let (r, files) = evaluate_into(&opts, &out)?;
        if a.json {
            print!("{}", avdc_train::eval::report::to_json(&r));
            eprintln!(
                "avdc-eval: wrote {} and {}{}",
                files.json.display(),
                files.markdown.display(),
                if files.drew_set {
                    format!(" (clips: {})", files.eval_set.display())
                } else {
                    String::new()
                }
            );
        } else {
            print_report(&r);
            println!("wrote {}", files.json.display());
            println!("wrote {}", files.markdown.display());
            println!(
                "clips: {}{}",
                files.eval_set.display(),
                if files.drew_set { " (drawn now)" } else { "" }
            );
        }
        Ok(exit::OK)
    })
}

/// `avdc-ablate`'s results table: one row per evaluation of an arm (PSNR and SSIM: means over the predicted
/// frames; `-` for evaluations written by earlier versions, which had none).
pub(crate) fn ablate_table(rows: &[(String, EvalPoint)]) -> String {
    let opt = |v: Option<f64>, d: usize| v.map_or_else(|| "-".to_string(), |x| fmt_value(x, d));
    let mut s = format!(
        "{:<8} {:>5}  {:<10} {:<10}  {:>3}  {:<8} {:<8}  {:<7} {}\n",
        "arm", "step", "mse_mean", "mse_stderr", "n", "psnr", "psnr_se", "ssim", "ssim_se"
    );
    for (arm, p) in rows {
        s += &format!(
            "{arm:<8} {:>5}  {:<10} {:<10}  {:>3}  {:<8} {:<8}  {:<7} {}\n",
            p.step,
            fmt_value(p.mse_mean, 6),
            fmt_value(p.mse_stderr, 6),
            p.n,
            opt(p.psnr_mean, 2),
            opt(p.psnr_stderr, 2),
            opt(p.ssim_mean, 4),
            opt(p.ssim_stderr, 4)
        );
    }
    s
}
