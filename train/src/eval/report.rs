//! An evaluation's files: `DIR/step-<N>.json` (the [`EvalReport`]), `DIR/step-<N>.md` (a per-task table, for
//! people) and `DIR/eval-set.json` (the clips, when the evaluation drew them), written atomically.
//!
//! Why the set goes into the output folder: any report can then be re-run exactly (`--eval-set` the file), and
//! every later evaluation into the same folder — another checkpoint, a sweep run again by cron — reuses it, so
//! the reports of one folder are always scored on the same clips. A folder whose set was drawn with another
//! seed or count is refused rather than silently mixed.

use std::path::{Path, PathBuf};

use super::metrics::{MeanErr, Summary, fmt_value};
use super::set::{self, EvalSet};
use super::{EvalOptions, EvalReport, draw_set, evaluate_loaded, open_eval_dataset, open_for_eval};
use crate::checkpoint::LoadedModel;
use crate::trainer::TrainError;

/// The files of one evaluation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Written {
    /// The JSON report.
    pub json: PathBuf,
    /// The Markdown table.
    pub markdown: PathBuf,
    /// The eval set the report scored.
    pub eval_set: PathBuf,
    /// Whether this evaluation drew the set (and wrote `eval_set`).
    pub drew_set: bool,
}

/// `step-<N:010>`: the stem of a checkpoint's report files.
pub fn stem(step: u64) -> String {
    format!("step-{step:010}")
}

/// The report as pretty JSON with a final newline.
pub fn to_json(report: &EvalReport) -> String {
    let mut s =
        serde_json::to_string_pretty(report).unwrap_or_else(|e| format!("{{\"error\": {e:?}}}"));
    s.push('\n');
    s
}

fn cell(m: &MeanErr, digits: usize) -> String {
    m.display(digits)
}

fn row(name: &str, s: &Summary) -> String {
    format!(
        "| {} | {} | {} | {} | {} |\n",
        name.replace('|', "\\|"),
        s.n,
        cell(&s.mse_last, 5),
        cell(&s.psnr_frames, 2),
        cell(&s.ssim_frames, 4)
    )
}

/// The per-task table (task, n, last-frame MSE, PSNR, SSIM), with what was evaluated above it.
pub fn markdown(r: &EvalReport) -> String {
    let mut s = format!("# Evaluation of {} at step {}\n\n", r.run.display(), r.step);
    s += &format!(
        "- checkpoint `{}`, {} weights\n",
        r.checkpoint.display(),
        r.weights.label()
    );
    s += &format!(
        "- sampler {} {} steps (of {}), eta {}, guidance {}; noise seed {}, batch {}\n",
        r.sampler.kind.to_uppercase(),
        r.sampler.steps,
        r.sampler.timesteps,
        fmt_value(r.sampler.eta, 3),
        r.sampler.guidance,
        r.seeds.noise,
        r.seeds.batch
    );
    s += &format!(
        "- {} clips of `{}`: {} (eval set {}, drawn with seed {})\n",
        r.n,
        r.data.display(),
        r.eval_set.videos,
        crate::trainer::short_digest(&r.eval_set.digest),
        r.seeds.clips
    );
    s += &format!("- text encoder: {}\n\n", r.text_encoder);
    s += "| task | n | last-frame MSE | PSNR (dB) | SSIM |\n|---|---:|---|---|---|\n";
    for (task, t) in &r.per_task {
        s += &row(task, t);
    }
    s += &row("**all**", &r.overall);
    s += "\nMean ± standard error over clips. Last-frame MSE is the paper's metric; PSNR and SSIM are each clip's \
mean over its predicted frames (SSIM: 11×11 Gaussian window, σ 1.5, K1 0.01, K2 0.03, mean over channels). \
The JSON report beside this file has every metric at the last frame and over frames, per frame position, and \
the definitions.\n";
    s
}

/// Writes `DIR/step-<N>.json` and `.md`.
pub fn write_report(out: &Path, r: &EvalReport) -> Result<(PathBuf, PathBuf), TrainError> {
    std::fs::create_dir_all(out).map_err(|source| TrainError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let json = out.join(format!("{}.json", stem(r.step)));
    crate::trainer::write_file(&json, to_json(r).as_bytes())?;
    let md = out.join(format!("{}.md", stem(r.step)));
    crate::trainer::write_file(&md, markdown(r).as_bytes())?;
    Ok((json, md))
}

/// The set an evaluation into `out` scores: `--eval-set` when given; else `out/eval-set.json` when it exists
/// (refused when it was drawn with another seed or clip count); else one drawn now with `loaded`'s config
/// (opened when `None`) and written there. Returns the file and whether it was drawn now.
pub fn resolve_set(
    opts: &EvalOptions,
    out: &Path,
    loaded: Option<&LoadedModel>,
) -> Result<(PathBuf, bool), TrainError> {
    if let Some(p) = &opts.eval_set {
        return Ok((p.clone(), false));
    }
    let file = out.join(set::FILE);
    if file.is_file() {
        let existing = EvalSet::read(&file)?;
        if existing.seed != opts.seed || existing.clips.len() != opts.samples {
            return Err(TrainError::Usage {
                flag: "--out",
                reason: format!(
                    "{} holds an eval set of {} clips drawn with seed {} ({} and seed {} asked for): pass \
--eval-set {} to score those clips, or choose another --out",
                    file.display(),
                    existing.clips.len(),
                    existing.seed,
                    opts.samples,
                    opts.seed,
                    file.display()
                ),
            });
        }
        return Ok((file, false));
    }
    if opts.samples == 0 {
        return Err(TrainError::Usage {
            flag: "--samples",
            reason: "0 clips: the valid range is 1 or more".into(),
        });
    }
    let opened;
    let loaded = match loaded {
        Some(l) => l,
        None => {
            opened = open_for_eval(opts)?;
            &opened
        }
    };
    let dataset = open_eval_dataset(loaded, &opts.data)?;
    let set = draw_set(
        &dataset,
        &loaded.config,
        &opts.data,
        opts.samples,
        opts.seed,
    )?;
    set.write(&file)?;
    Ok((file, true))
}

/// Evaluates into `out`: checks the options, resolves the set ([`resolve_set`]), evaluates, writes the report
/// files.
pub fn evaluate_into(opts: &EvalOptions, out: &Path) -> Result<(EvalReport, Written), TrainError> {
    let loaded = open_for_eval(opts)?;
    let (set_file, drew_set) = resolve_set(opts, out, Some(&loaded))?;
    let mut o = opts.clone();
    o.eval_set = Some(set_file.clone());
    let (report, _) = evaluate_loaded(&o, loaded)?;
    let (json, markdown) = write_report(out, &report)?;
    Ok((
        report,
        Written {
            json,
            markdown,
            eval_set: set_file,
            drew_set,
        },
    ))
}
