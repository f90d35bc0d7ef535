//! The scores of one evaluation: per clip, MSE, PSNR and SSIM of every predicted frame ([`crate::quality`]), and
//! their means ± standard errors over clips — overall, per task and per frame position.
//!
//! Why six numbers per clip: the paper's metric is the last frame's MSE (Figure 12); the video-prediction papers
//! AVDC is compared with average PSNR and SSIM over the predicted frames. Each metric is therefore kept at the
//! last frame (`*_last`) and as the mean over the predicted frames (`*_frames`), so a report answers both.
//!
//! JSON: a value that is `+∞` (PSNR of identical frames) is written as the string `"inf"` (JSON has no
//! infinity; the same convention as `testdata/quality/reference.json`), and a value that is undefined (the
//! standard error of a mean that contains `∞`, any statistic of zero clips) as `null`.

use std::collections::BTreeMap;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::quality::{self, FrameShape, QualityError};

/// The definitions a report carries (and `avdc-eval --help` and `docs/reference.md#metric-definitions` print):
/// what a reader needs to compare the numbers with another paper's.
pub const DEFINITIONS: [(&str, &str); 6] = [
    (
        "pixels",
        "RGB on [0, 1] (stored 8-bit value k is k/255); predictions are clipped to [0, 1]; only the F predicted \
frames are scored (not the conditioning frame); `last` is frame F",
    ),
    (
        "mse",
        "mean of (prediction - truth)^2 over every pixel and channel of a frame",
    ),
    (
        "psnr",
        "10 * log10(1 / MSE) dB (data range 1), per frame; \"inf\" for identical frames",
    ),
    (
        "ssim",
        "Wang et al. 2004 per frame: per channel, Gaussian-weighted local means, variances and covariance with an \
11x11 window of sigma 1.5, C1 = (0.01)^2, C2 = (0.03)^2, population moments, averaged over the window positions \
inside the frame, then over the 3 channels; null for frames smaller than 11x11 (scikit-image structural_similarity(gaussian_weights=True, \
sigma=1.5, use_sample_covariance=False, data_range=1, channel_axis=-1)); identical frames give 1",
    ),
    (
        "per_clip",
        "<metric>_last: the value at the last predicted frame; <metric>_frames: the mean over the predicted frames",
    ),
    (
        "aggregate",
        "mean over clips and its standard error (sample standard deviation / sqrt(n); 0 for n = 1; null when \
undefined, e.g. a mean that is inf); per_frame[i]: the same over clips at predicted frame i + 1",
    ),
];

/// The metric definitions as a JSON object (for reports).
pub fn definitions() -> BTreeMap<String, String> {
    DEFINITIONS
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

/// The definitions as a `--help` paragraph.
pub fn definitions_help() -> String {
    let mut s = String::from("Metrics:\n");
    for (k, v) in DEFINITIONS {
        s.push_str(&format!("  {k}: {v}\n"));
    }
    s
}

/// The six per-clip metrics, in report order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Metric {
    /// MSE of the last predicted frame (the paper's metric).
    MseLast,
    /// MSE averaged over the predicted frames.
    MseFrames,
    /// PSNR of the last predicted frame.
    PsnrLast,
    /// PSNR averaged over the predicted frames.
    PsnrFrames,
    /// SSIM of the last predicted frame.
    SsimLast,
    /// SSIM averaged over the predicted frames.
    SsimFrames,
}

impl Metric {
    /// Every metric, in report order.
    pub const ALL: [Metric; 6] = [
        Metric::MseLast,
        Metric::MseFrames,
        Metric::PsnrLast,
        Metric::PsnrFrames,
        Metric::SsimLast,
        Metric::SsimFrames,
    ];

    /// The name in JSON keys and CSV rows.
    pub fn name(self) -> &'static str {
        match self {
            Metric::MseLast => "mse_last",
            Metric::MseFrames => "mse_frames",
            Metric::PsnrLast => "psnr_last",
            Metric::PsnrFrames => "psnr_frames",
            Metric::SsimLast => "ssim_last",
            Metric::SsimFrames => "ssim_frames",
        }
    }

    /// The metric of a name ([`Metric::name`]).
    pub fn from_name(s: &str) -> Option<Metric> {
        Metric::ALL.into_iter().find(|m| m.name() == s)
    }
}

/// Writes an f64 as a JSON number, `"inf"` / `"-inf"` for infinities and `null` for NaN.
pub fn ser_f64<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    if v.is_nan() {
        s.serialize_none()
    } else if *v == f64::INFINITY {
        s.serialize_str("inf")
    } else if *v == f64::NEG_INFINITY {
        s.serialize_str("-inf")
    } else {
        s.serialize_f64(*v)
    }
}

/// Reads what [`ser_f64`] writes.
pub fn de_f64<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Repr {
        Num(f64),
        Text(String),
    }
    match Option::<Repr>::deserialize(d)? {
        None => Ok(f64::NAN),
        Some(Repr::Num(v)) => Ok(v),
        Some(Repr::Text(t)) => match t.as_str() {
            "inf" => Ok(f64::INFINITY),
            "-inf" => Ok(f64::NEG_INFINITY),
            other => Err(serde::de::Error::custom(format!(
                "expected a number, \"inf\", \"-inf\" or null, not {other:?}"
            ))),
        },
    }
}

/// Formats a value for tables and CSV: `inf`, `nan` or the number with `digits` decimals.
pub fn fmt_value(v: f64, digits: usize) -> String {
    if v.is_nan() {
        "nan".into()
    } else if v.is_infinite() {
        if v > 0.0 { "inf".into() } else { "-inf".into() }
    } else {
        format!("{v:.digits$}")
    }
}

/// Mean, standard error and count of a metric over clips.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanErr {
    /// Mean (`inf` when a value is infinite; NaN, written `null`, for no values).
    #[serde(serialize_with = "ser_f64", deserialize_with = "de_f64")]
    pub mean: f64,
    /// Standard error of the mean: sample std / √n; 0 when n = 1; NaN (`null`) when undefined.
    #[serde(serialize_with = "ser_f64", deserialize_with = "de_f64")]
    pub stderr: f64,
    /// Count.
    pub n: usize,
}

impl MeanErr {
    /// Of a list of values.
    pub fn of(v: &[f64]) -> MeanErr {
        let n = v.len();
        if n == 0 {
            return MeanErr {
                mean: f64::NAN,
                stderr: f64::NAN,
                n,
            };
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let stderr = if !mean.is_finite() {
            f64::NAN
        } else if n > 1 {
            let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
            (var / n as f64).sqrt()
        } else {
            0.0
        };
        MeanErr { mean, stderr, n }
    }

    /// `mean ± stderr` with `digits` decimals.
    pub fn display(&self, digits: usize) -> String {
        format!(
            "{} ± {}",
            fmt_value(self.mean, digits),
            fmt_value(self.stderr, digits)
        )
    }
}

/// The scores of one clip: one value per predicted frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipScores {
    /// The clip's task text.
    pub task: String,
    /// MSE of each predicted frame.
    pub mse: Vec<f64>,
    /// PSNR (dB) of each predicted frame.
    pub psnr: Vec<f64>,
    /// SSIM of each predicted frame.
    pub ssim: Vec<f64>,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

impl ClipScores {
    /// Scores `frames` predicted frames against the truth, both `[3·frames, h, w]` frame-major on [0, 1]
    /// (the model's layout; `pred` is clipped to [0, 1] first).
    pub fn of(
        task: &str,
        pred: &[f32],
        truth: &[f32],
        frames: usize,
        h: usize,
        w: usize,
    ) -> Result<ClipScores, QualityError> {
        let n = 3 * h * w;
        if frames == 0 || pred.len() != frames * n || truth.len() != frames * n {
            return Err(QualityError::Shape {
                what: format!(
                    "{} predicted and {} true values for {frames} frames of 3x{h}x{w}",
                    pred.len(),
                    truth.len()
                ),
            });
        }
        let shape = FrameShape { c: 3, h, w };
        let (mut mse, mut psnr, mut ssim) = (Vec::new(), Vec::new(), Vec::new());
        for f in 0..frames {
            let p: Vec<f32> = pred[f * n..(f + 1) * n]
                .iter()
                .map(|v| v.clamp(0.0, 1.0))
                .collect();
            let t = &truth[f * n..(f + 1) * n];
            let m = quality::mse(&p, t)?;
            mse.push(m);
            psnr.push(quality::psnr_of_mse(m));
            // Frames smaller than the 11×11 window have no SSIM: NaN, reported as null.
            ssim.push(match quality::ssim(&p, t, shape) {
                Err(QualityError::TooSmall { .. }) => f64::NAN,
                other => other?,
            });
        }
        Ok(ClipScores {
            task: task.to_string(),
            mse,
            psnr,
            ssim,
        })
    }

    /// The value of one per-clip metric.
    pub fn get(&self, m: Metric) -> f64 {
        let last = |v: &[f64]| v.last().copied().unwrap_or(f64::NAN);
        match m {
            Metric::MseLast => last(&self.mse),
            Metric::MseFrames => mean(&self.mse),
            Metric::PsnrLast => last(&self.psnr),
            Metric::PsnrFrames => mean(&self.psnr),
            Metric::SsimLast => last(&self.ssim),
            Metric::SsimFrames => mean(&self.ssim),
        }
    }
}

/// Every metric's mean ± standard error over a group of clips.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Clips.
    pub n: usize,
    /// Last-frame MSE.
    pub mse_last: MeanErr,
    /// MSE averaged over the predicted frames.
    pub mse_frames: MeanErr,
    /// Last-frame PSNR (dB).
    pub psnr_last: MeanErr,
    /// PSNR averaged over the predicted frames (dB).
    pub psnr_frames: MeanErr,
    /// Last-frame SSIM.
    pub ssim_last: MeanErr,
    /// SSIM averaged over the predicted frames.
    pub ssim_frames: MeanErr,
}

impl Summary {
    /// Of a group of clips.
    pub fn of(clips: &[&ClipScores]) -> Summary {
        let me = |m: Metric| MeanErr::of(&clips.iter().map(|c| c.get(m)).collect::<Vec<_>>());
        Summary {
            n: clips.len(),
            mse_last: me(Metric::MseLast),
            mse_frames: me(Metric::MseFrames),
            psnr_last: me(Metric::PsnrLast),
            psnr_frames: me(Metric::PsnrFrames),
            ssim_last: me(Metric::SsimLast),
            ssim_frames: me(Metric::SsimFrames),
        }
    }

    /// One metric's statistic.
    pub fn get(&self, m: Metric) -> MeanErr {
        match m {
            Metric::MseLast => self.mse_last,
            Metric::MseFrames => self.mse_frames,
            Metric::PsnrLast => self.psnr_last,
            Metric::PsnrFrames => self.psnr_frames,
            Metric::SsimLast => self.ssim_last,
            Metric::SsimFrames => self.ssim_frames,
        }
    }
}

/// The three metrics at one predicted-frame position, over clips.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameSummary {
    /// Predicted frame number, 1 to F (frame 0 is the conditioning frame).
    pub frame: usize,
    /// MSE.
    pub mse: MeanErr,
    /// PSNR (dB).
    pub psnr: MeanErr,
    /// SSIM.
    pub ssim: MeanErr,
}

/// Overall, per-task and per-frame summaries of a list of clips.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// Every clip.
    pub overall: Summary,
    /// Per task text, sorted.
    pub per_task: BTreeMap<String, Summary>,
    /// Per predicted-frame position.
    pub per_frame: Vec<FrameSummary>,
}

impl Scores {
    /// Summarises clips (all with the same number of predicted frames).
    pub fn of(clips: &[ClipScores]) -> Scores {
        let all: Vec<&ClipScores> = clips.iter().collect();
        let mut by_task: BTreeMap<String, Vec<&ClipScores>> = BTreeMap::new();
        for c in clips {
            by_task.entry(c.task.clone()).or_default().push(c);
        }
        let frames = clips.iter().map(|c| c.mse.len()).min().unwrap_or(0);
        let at = |f: usize, pick: fn(&ClipScores) -> &Vec<f64>| {
            MeanErr::of(&clips.iter().map(|c| pick(c)[f]).collect::<Vec<_>>())
        };
        Scores {
            overall: Summary::of(&all),
            per_task: by_task
                .into_iter()
                .map(|(k, v)| (k, Summary::of(&v)))
                .collect(),
            per_frame: (0..frames)
                .map(|f| FrameSummary {
                    frame: f + 1,
                    mse: at(f, |c| &c.mse),
                    psnr: at(f, |c| &c.psnr),
                    ssim: at(f, |c| &c.ssim),
                })
                .collect(),
        }
    }
}
