//! LeRobot `stats.json` statistics: `{min, max, mean, std, count, q01, q10, q50, q90, q99}` per feature.
//!
//! Why exact and cheap: vectors keep every value per dimension (the data parquet already holds them), and
//! images are 8-bit, so a 256-bin histogram per channel gives exact quantiles over every pixel of every frame
//! without storing pixels. Image statistics are normalised to 0..1 and shaped `[3][1][1]` as LeRobot writes them.

use serde_json::{Value, json};

/// The quantiles LeRobot records.
pub const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];

/// Linear-interpolated quantile of sorted values (numpy's default).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Statistics of a vector feature: `rows[i]` is one row's vector (all of one length).
pub fn vector_stats(rows: &[Vec<f64>]) -> Value {
    let dim = rows.first().map_or(0, Vec::len);
    let mut out = serde_json::Map::new();
    let mut cols: Vec<Vec<f64>> = (0..dim)
        .map(|d| rows.iter().map(|r| r[d]).collect())
        .collect();
    for c in &mut cols {
        c.sort_by(f64::total_cmp);
    }
    let n = rows.len() as f64;
    let per =
        |f: &dyn Fn(&[f64]) -> f64| Value::from(cols.iter().map(|c| f(c)).collect::<Vec<f64>>());
    out.insert("min".into(), per(&|c| c.first().copied().unwrap_or(0.0)));
    out.insert("max".into(), per(&|c| c.last().copied().unwrap_or(0.0)));
    let mean = |c: &[f64]| c.iter().sum::<f64>() / n.max(1.0);
    out.insert("mean".into(), per(&mean));
    out.insert(
        "std".into(),
        per(&|c| {
            let m = mean(c);
            (c.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / n.max(1.0)).sqrt()
        }),
    );
    out.insert("count".into(), json!([rows.len()]));
    for (name, q) in QUANTILES {
        out.insert(name.into(), per(&|c| quantile(c, q)));
    }
    Value::Object(out)
}

/// Per-channel 8-bit histograms of every pixel of every frame of one camera.
#[derive(Debug, Clone)]
pub struct ImageHistogram {
    bins: [[u64; 256]; 3],
    frames: u64,
}

impl Default for ImageHistogram {
    fn default() -> Self {
        ImageHistogram {
            bins: [[0; 256]; 3],
            frames: 0,
        }
    }
}

impl ImageHistogram {
    /// Adds one RGB8 frame.
    pub fn add(&mut self, rgb: &[u8]) {
        for px in rgb.chunks_exact(3) {
            self.bins[0][px[0] as usize] += 1;
            self.bins[1][px[1] as usize] += 1;
            self.bins[2][px[2] as usize] += 1;
        }
        self.frames += 1;
    }

    /// LeRobot image statistics (0..1, shape `[3][1][1]`; `count` = frames).
    pub fn stats(&self) -> Value {
        let mut out = serde_json::Map::new();
        let chan = |f: &dyn Fn(&[u64; 256]) -> f64| {
            Value::from(
                self.bins
                    .iter()
                    .map(|b| vec![vec![f(b) / 255.0]])
                    .collect::<Vec<_>>(),
            )
        };
        let total = |b: &[u64; 256]| b.iter().sum::<u64>().max(1) as f64;
        let mean = |b: &[u64; 256]| {
            b.iter()
                .enumerate()
                .map(|(v, c)| v as f64 * *c as f64)
                .sum::<f64>()
                / total(b)
        };
        let q = |b: &[u64; 256], q: f64| -> f64 {
            let target = q * (total(b) - 1.0);
            let mut seen = 0.0;
            for (v, c) in b.iter().enumerate() {
                seen += *c as f64;
                if seen > target {
                    return v as f64;
                }
            }
            255.0
        };
        out.insert(
            "min".into(),
            chan(&|b| b.iter().position(|c| *c > 0).unwrap_or(0) as f64),
        );
        out.insert(
            "max".into(),
            chan(&|b| b.iter().rposition(|c| *c > 0).unwrap_or(0) as f64),
        );
        out.insert("mean".into(), chan(&mean));
        out.insert(
            "std".into(),
            chan(&|b| {
                let m = mean(b);
                (b.iter()
                    .enumerate()
                    .map(|(v, c)| (v as f64 - m).powi(2) * *c as f64)
                    .sum::<f64>()
                    / total(b))
                .sqrt()
            }),
        );
        out.insert("count".into(), json!([self.frames]));
        for (name, qq) in QUANTILES {
            out.insert(name.into(), chan(&|b| q(b, qq)));
        }
        Value::Object(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_stats_match_numpy() {
        // numpy: np.quantile([1,2,3,4], 0.1) = 1.3; std (ddof=0) of [1,2,3,4] = 1.118034
        let s = vector_stats(&[vec![1.0], vec![2.0], vec![3.0], vec![4.0]]);
        assert!((s["q10"][0].as_f64().unwrap() - 1.3).abs() < 1e-12);
        assert!((s["std"][0].as_f64().unwrap() - 1.118_034).abs() < 1e-6);
        assert_eq!(s["count"][0], 4);
    }

    #[test]
    fn image_stats_are_normalised() {
        let mut h = ImageHistogram::default();
        h.add(&[0, 255, 51, 255, 255, 51]);
        let s = h.stats();
        assert_eq!(s["min"][0][0][0].as_f64().unwrap(), 0.0);
        assert_eq!(s["max"][1][0][0].as_f64().unwrap(), 1.0);
        assert!((s["mean"][2][0][0].as_f64().unwrap() - 0.2).abs() < 1e-12);
        assert_eq!(s["count"][0], 1);
    }
}
