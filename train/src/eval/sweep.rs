//! Checkpoint sweeps: every kept checkpoint of a run (or every N steps, or a list) evaluated on one eval set,
//! collected in `DIR/eval-sweep.csv` (`step,metric,mean,stderr,n`, six metrics per step) and plotted against
//! the step (`DIR/eval-sweep-{mse,psnr,ssim}.{png,svg}`, last frame and mean over frames).
//!
//! Why resumable: checkpoint choice needs the whole curve, and a curve of a long run is built while it trains
//! (cron after each training job). Each evaluated checkpoint's rows are added to the CSV by rewriting it to a
//! temporary file and renaming it over the old one, after its report files; steps already in the CSV are
//! skipped. A sweep killed at any moment therefore leaves a CSV of whole checkpoints, and the next invocation
//! evaluates only what is missing — with the same clips (`DIR/eval-set.json`) and the same noise, so the CSV
//! is the one an uninterrupted sweep writes. `DIR/eval-sweep.json` holds the sweep's settings; a later
//! invocation with other settings is refused instead of mixing two sweeps in one CSV.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::metrics::{Metric, fmt_value};
use super::report::evaluate_into;
use super::set::EvalSet;
use super::{EvalOptions, EvalReport};
use crate::checkpoint::WeightsChoice;
use crate::report::{Plot, Series};
use crate::trainer::TrainError;

/// The CSV's file name.
pub const CSV: &str = "eval-sweep.csv";
/// The settings file's name.
pub const SETTINGS: &str = "eval-sweep.json";
/// The CSV's header line.
pub const CSV_HEADER: &str = "step,metric,mean,stderr,n";

/// Which checkpoints a sweep evaluates.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Selection {
    /// Every kept checkpoint.
    All,
    /// Kept checkpoints whose step is a multiple of N.
    Every(u64),
    /// These steps (each must be kept).
    Steps(Vec<u64>),
}

impl Selection {
    /// Parses `all`, `every:N` (N ≥ 1) or a comma-separated list of steps (`100,200,400`).
    pub fn parse(s: &str) -> Result<Selection, String> {
        let s = s.trim();
        if s == "all" {
            return Ok(Selection::All);
        }
        if let Some(n) = s.strip_prefix("every:") {
            return match n.trim().parse::<u64>() {
                Ok(n) if n >= 1 => Ok(Selection::Every(n)),
                _ => Err(format!(
                    "{s:?}: every:N needs a whole number N of 1 or more"
                )),
            };
        }
        let steps: Result<Vec<u64>, _> = s.split(',').map(|p| p.trim().parse::<u64>()).collect();
        match steps {
            Ok(mut v) if !v.is_empty() => {
                v.sort_unstable();
                v.dedup();
                Ok(Selection::Steps(v))
            }
            _ => Err(format!(
                "{s:?} is not a checkpoint selection (valid: all, every:N, or steps like 100,200)"
            )),
        }
    }
}

/// How to sweep.
#[derive(Debug, Clone)]
pub struct SweepOptions {
    /// The evaluation of each checkpoint; `checkpoint` is the run folder.
    pub eval: EvalOptions,
    /// Output folder (reports, set, CSV, plots).
    pub out: PathBuf,
    /// Which checkpoints.
    pub select: Selection,
}

/// What a sweep invocation did.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepSummary {
    /// Steps evaluated now.
    pub evaluated: Vec<u64>,
    /// Selected steps already in the CSV.
    pub skipped: Vec<u64>,
    /// Selected checkpoints that could not be evaluated (damaged, removed meanwhile), with the reason; they are
    /// tried again next time.
    pub failed: Vec<(u64, String)>,
    /// The CSV.
    pub csv: PathBuf,
    /// The plots (PNG and SVG of each metric family).
    pub plots: Vec<PathBuf>,
}

/// The settings every step of a sweep shares (`eval-sweep.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSettings {
    /// Digest of the eval set.
    pub eval_set: String,
    /// Weights.
    pub weights: WeightsChoice,
    /// `--steps` as asked (`null`: each checkpoint's configured `sample.steps`).
    pub sampling_steps: Option<crate::trainer::config::SamplingSteps>,
    /// `--guidance` as asked (`null`: the configured default).
    pub guidance: Option<f64>,
    /// Noise seed.
    pub seed: u64,
    /// Clips per batch (part of the noise rule).
    pub batch: usize,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// CSV rows of one report, in metric order.
pub fn csv_rows(r: &EvalReport) -> Vec<String> {
    Metric::ALL
        .iter()
        .map(|&m| {
            let s = r.overall.get(m);
            format!(
                "{},{},{},{},{}",
                r.step,
                m.name(),
                num(s.mean),
                num(s.stderr),
                s.n
            )
        })
        .collect()
}

fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        fmt_value(v, 0)
    }
}

/// The data rows of a sweep CSV by step (none when it does not exist).
pub fn read_csv(path: &Path) -> Result<BTreeMap<u64, Vec<String>>, TrainError> {
    let mut out: BTreeMap<u64, Vec<String>> = BTreeMap::new();
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(io(path)(e)),
    };
    let mut lines = text.lines();
    if lines.next() != Some(CSV_HEADER) {
        return Err(TrainError::BadState {
            path: path.to_path_buf(),
            reason: format!("not a sweep CSV (its first line is not {CSV_HEADER:?})"),
        });
    }
    for (i, l) in lines.enumerate() {
        let step = l
            .split(',')
            .next()
            .and_then(|s| s.parse::<u64>().ok())
            .ok_or_else(|| TrainError::BadState {
                path: path.to_path_buf(),
                reason: format!("line {}: {l:?} does not start with a step", i + 2),
            })?;
        out.entry(step).or_default().push(l.to_string());
    }
    Ok(out)
}

fn write_csv(path: &Path, rows: &BTreeMap<u64, Vec<String>>) -> Result<(), TrainError> {
    let mut s = format!("{CSV_HEADER}\n");
    for r in rows.values().flatten() {
        s.push_str(r);
        s.push('\n');
    }
    crate::trainer::write_file(path, s.as_bytes())
}

fn plots(out: &Path, rows: &BTreeMap<u64, Vec<String>>) -> Result<Vec<PathBuf>, TrainError> {
    // (metric name) -> (step, mean, stderr)
    let mut by: BTreeMap<String, Vec<(f64, f64, f64)>> = BTreeMap::new();
    for (step, lines) in rows {
        for l in lines {
            let f: Vec<&str> = l.split(',').collect();
            if f.len() != 5 {
                continue;
            }
            let mean: f64 = f[2].parse().unwrap_or(f64::NAN);
            let se: f64 = f[3].parse().unwrap_or(0.0);
            by.entry(f[1].to_string()).or_default().push((
                *step as f64,
                mean,
                if se.is_finite() { se } else { 0.0 },
            ));
        }
    }
    let mut files = Vec::new();
    for (family, y_label) in [("mse", "MSE"), ("psnr", "PSNR (dB)"), ("ssim", "SSIM")] {
        let series = [("last", "last frame"), ("frames", "mean over frames")]
            .iter()
            .map(|(suffix, label)| Series {
                label: label.to_string(),
                points: by
                    .get(&format!("{family}_{suffix}"))
                    .cloned()
                    .unwrap_or_default(),
            })
            .collect();
        let plot = Plot {
            title: format!("{y_label} against training step (mean ± standard error)"),
            x_label: "training step".into(),
            y_label: y_label.into(),
            series,
            log_y: false,
        };
        let stem = out.join(format!("eval-sweep-{family}"));
        let (png, svg) = plot.write(&stem).map_err(io(&stem))?;
        files.push(png);
        files.push(svg);
    }
    Ok(files)
}

fn check_settings(out: &Path, want: &SweepSettings) -> Result<(), TrainError> {
    let path = out.join(SETTINGS);
    match std::fs::read_to_string(&path) {
        Ok(text) => {
            let have: SweepSettings =
                serde_json::from_str(&text).map_err(|e| TrainError::BadState {
                    path: path.clone(),
                    reason: format!("not a sweep settings file ({e})"),
                })?;
            if &have != want {
                return Err(TrainError::Usage {
                    flag: "--out",
                    reason: format!(
                        "{} holds a sweep with other settings ({}; asked now: {}): choose another --out",
                        out.display(),
                        serde_json::to_string(&have).unwrap_or_default(),
                        serde_json::to_string(want).unwrap_or_default()
                    ),
                });
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let mut s = serde_json::to_string_pretty(want).unwrap_or_default();
            s.push('\n');
            crate::trainer::write_file(&path, s.as_bytes())
        }
        Err(e) => Err(io(&path)(e)),
    }
}

/// Whether an evaluation failed because of its checkpoint (damaged, or removed by retention while the sweep
/// ran): the other checkpoints still count, and this one is tried again next time.
fn checkpoint_fault(e: &TrainError, checkpoint: &Path) -> bool {
    match e {
        TrainError::Store(_) | TrainError::State(_) => true,
        TrainError::BadState { path, .. } => path == checkpoint,
        _ => false,
    }
}

/// Runs (or continues) the sweep.
pub fn sweep(opts: &SweepOptions) -> Result<SweepSummary, TrainError> {
    let run = &opts.eval.model.checkpoint;
    if !run.join("checkpoints").is_dir() {
        return Err(TrainError::BadState {
            path: run.clone(),
            reason: "not a run folder (no checkpoints/): --checkpoints needs --run RUN".into(),
        });
    }
    let kept = avdc_checkpoints::CheckpointStore::open(run)?.list()?;
    let selected: Vec<(u64, PathBuf)> = match &opts.select {
        Selection::All => kept.iter().map(|c| (c.step, c.path.clone())).collect(),
        Selection::Every(n) => kept
            .iter()
            .filter(|c| c.step.is_multiple_of(*n))
            .map(|c| (c.step, c.path.clone()))
            .collect(),
        Selection::Steps(steps) => {
            let missing: Vec<String> = steps
                .iter()
                .filter(|s| !kept.iter().any(|c| c.step == **s))
                .map(u64::to_string)
                .collect();
            if !missing.is_empty() {
                return Err(TrainError::BadState {
                    path: run.clone(),
                    reason: format!(
                        "no checkpoint at step {} (kept: {})",
                        missing.join(", "),
                        kept.iter()
                            .map(|c| c.step.to_string())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                });
            }
            kept.iter()
                .filter(|c| steps.contains(&c.step))
                .map(|c| (c.step, c.path.clone()))
                .collect()
        }
    };
    if selected.is_empty() {
        return Err(TrainError::BadState {
            path: run.clone(),
            reason: "no kept checkpoint matches the selection".into(),
        });
    }
    std::fs::create_dir_all(&opts.out).map_err(io(&opts.out))?;
    let csv = opts.out.join(CSV);
    let mut rows = read_csv(&csv)?;
    let mut summary = SweepSummary {
        evaluated: Vec::new(),
        skipped: Vec::new(),
        failed: Vec::new(),
        csv: csv.clone(),
        plots: Vec::new(),
    };
    // One set for every step: resolved (given, already in the folder, or drawn now with the first selected
    // checkpoint's config) before anything is evaluated, so the settings check covers it.
    let mut eval = opts.eval.clone();
    eval.model.checkpoint = selected[0].1.clone();
    let (set_file, _) = super::report::resolve_set(&eval, &opts.out, None)?;
    eval.eval_set = Some(set_file.clone());
    check_settings(
        &opts.out,
        &SweepSettings {
            eval_set: EvalSet::read(&set_file)?.digest(),
            weights: eval.model.weights,
            sampling_steps: eval.model.steps,
            guidance: eval.model.guidance,
            seed: eval.seed,
            batch: eval.batch,
        },
    )?;
    for (step, path) in selected {
        if rows.contains_key(&step) {
            summary.skipped.push(step);
            continue;
        }
        eval.model.checkpoint = path.clone();
        match evaluate_into(&eval, &opts.out) {
            Ok((report, _)) => {
                rows.insert(step, csv_rows(&report));
                write_csv(&csv, &rows)?;
                summary.evaluated.push(step);
            }
            Err(e) if checkpoint_fault(&e, &path) => {
                eprintln!("warning: step {step} not evaluated: {e}");
                summary.failed.push((step, e.to_string()));
            }
            Err(e) => return Err(e),
        }
    }
    if !csv.exists() {
        write_csv(&csv, &rows)?;
    }
    summary.plots = plots(&opts.out, &rows)?;
    Ok(summary)
}
