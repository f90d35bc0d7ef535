//! Frame-quality metrics of generated videos: MSE, PSNR and SSIM on [0, 1] RGB.
//!
//! Why these three: the paper reports last-frame MSE (its Figure 12); the video-prediction work AVDC is compared
//! with (Bridge world models, Open-Sora, Seer) reports PSNR and SSIM per frame. The definitions are the common
//! ones, so figures compare with other papers' tables:
//!
//! - `MSE  = mean((a − b)²)` over every pixel and channel;
//! - `PSNR = 10·log10(1 / MSE)` (data range 1), `+∞` for identical frames;
//! - `SSIM` (Wang et al. 2004): per channel, Gaussian-weighted local means `μ`, variances `σ²` and covariance
//!   `σ_ab` with an 11×11 window of σ = 1.5, `C1 = (0.01)²`, `C2 = (0.03)²`,
//!   `S = (2 μa μb + C1)(2 σ_ab + C2) / ((μa² + μb² + C1)(σa² + σb² + C2))`, averaged over the pixels whose window
//!   lies inside the frame, then over channels; population (not sample) moments.
//!
//! That is scikit-image's `structural_similarity(gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
//! data_range=1, channel_axis=-1)`; `testdata/quality/` holds reference values it computed, and the tests check
//! these functions against them. Everything is computed in f64.

/// Half-width of the SSIM window: scikit-image truncates its Gaussian at 3.5 σ, `⌊3.5·1.5 + 0.5⌋ = 5`, so 11×11.
pub const SSIM_RADIUS: usize = 5;
/// Standard deviation of the SSIM window, in pixels.
pub const SSIM_SIGMA: f64 = 1.5;
/// SSIM's luminance constant `K1` (data range 1).
pub const SSIM_K1: f64 = 0.01;
/// SSIM's contrast constant `K2` (data range 1).
pub const SSIM_K2: f64 = 0.03;

/// A metric could not be computed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum QualityError {
    /// The two frames, or a frame and its stated shape, disagree.
    #[error("frame sizes differ: {what}")]
    Shape {
        /// What disagrees.
        what: String,
    },
    /// SSIM needs frames at least as large as its window.
    #[error("SSIM needs frames of at least {min}x{min} pixels, got {w}x{h}")]
    TooSmall {
        /// Smallest side.
        min: usize,
        /// Width.
        w: usize,
        /// Height.
        h: usize,
    },
}

/// The shape of one planar frame: `[channels, height, width]`, row-major.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameShape {
    /// Channels.
    pub c: usize,
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
}

impl FrameShape {
    fn len(&self) -> usize {
        self.c * self.h * self.w
    }
}

fn same(a: &[f32], b: &[f32]) -> Result<(), QualityError> {
    if a.len() == b.len() {
        Ok(())
    } else {
        Err(QualityError::Shape {
            what: format!("{} vs {} values", a.len(), b.len()),
        })
    }
}

/// Mean squared error of two equally long value lists.
pub fn mse(a: &[f32], b: &[f32]) -> Result<f64, QualityError> {
    same(a, b)?;
    if a.is_empty() {
        return Ok(0.0);
    }
    let s: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = x as f64 - y as f64;
            d * d
        })
        .sum();
    Ok(s / a.len() as f64)
}

/// PSNR in dB for data range 1, from an MSE: `+∞` when the MSE is 0.
pub fn psnr_of_mse(mse: f64) -> f64 {
    if mse == 0.0 {
        f64::INFINITY
    } else {
        -10.0 * mse.log10()
    }
}

/// PSNR in dB of two frames on [0, 1].
pub fn psnr(a: &[f32], b: &[f32]) -> Result<f64, QualityError> {
    mse(a, b).map(psnr_of_mse)
}

/// The normalised 1-D Gaussian of the SSIM window (`2·SSIM_RADIUS + 1` taps).
fn window() -> [f64; 2 * SSIM_RADIUS + 1] {
    let mut g = [0.0; 2 * SSIM_RADIUS + 1];
    for (i, v) in g.iter_mut().enumerate() {
        let x = i as f64 - SSIM_RADIUS as f64;
        *v = (-0.5 * x * x / (SSIM_SIGMA * SSIM_SIGMA)).exp();
    }
    let s: f64 = g.iter().sum();
    g.iter_mut().for_each(|v| *v /= s);
    g
}

/// Mean SSIM of two planar frames `[c, h, w]` on [0, 1] (the definition is in the module doc).
pub fn ssim(a: &[f32], b: &[f32], shape: FrameShape) -> Result<f64, QualityError> {
    same(a, b)?;
    if a.len() != shape.len() {
        return Err(QualityError::Shape {
            what: format!(
                "{} values for a {}x{}x{} frame",
                a.len(),
                shape.c,
                shape.h,
                shape.w
            ),
        });
    }
    let (h, w, r) = (shape.h, shape.w, SSIM_RADIUS);
    let min = 2 * r + 1;
    if h < min || w < min {
        return Err(QualityError::TooSmall { min, w, h });
    }
    let g = window();
    let (c1, c2) = (SSIM_K1 * SSIM_K1, SSIM_K2 * SSIM_K2);
    let (vh, vw) = (h - 2 * r, w - 2 * r);
    let plane = h * w;
    let mut total = 0.0;
    // Five maps (a, b, a², b², ab), filtered along rows (valid columns only), then along columns (valid rows).
    let mut rows = vec![[0.0f64; 5]; h * vw];
    for ch in 0..shape.c {
        let (pa, pb) = (&a[ch * plane..][..plane], &b[ch * plane..][..plane]);
        for y in 0..h {
            for x in 0..vw {
                let mut acc = [0.0f64; 5];
                for (k, &gk) in g.iter().enumerate() {
                    let i = y * w + x + k;
                    let (u, v) = (pa[i] as f64, pb[i] as f64);
                    acc[0] += gk * u;
                    acc[1] += gk * v;
                    acc[2] += gk * u * u;
                    acc[3] += gk * v * v;
                    acc[4] += gk * u * v;
                }
                rows[y * vw + x] = acc;
            }
        }
        let mut sum = 0.0;
        for y in 0..vh {
            for x in 0..vw {
                let mut m = [0.0f64; 5];
                for (k, &gk) in g.iter().enumerate() {
                    let acc = &rows[(y + k) * vw + x];
                    for (mj, aj) in m.iter_mut().zip(acc) {
                        *mj += gk * aj;
                    }
                }
                let [ma, mb, maa, mbb, mab] = m;
                let (va, vb, cov) = (maa - ma * ma, mbb - mb * mb, mab - ma * mb);
                sum += ((2.0 * ma * mb + c1) * (2.0 * cov + c2))
                    / ((ma * ma + mb * mb + c1) * (va + vb + c2));
            }
        }
        total += sum / (vh * vw) as f64;
    }
    Ok(total / shape.c as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(c: usize, h: usize, w: usize) -> FrameShape {
        FrameShape { c, h, w }
    }

    #[test]
    fn identical_frames_give_infinite_psnr_and_ssim_one() {
        let a: Vec<f32> = (0..3 * 16 * 16).map(|i| (i % 17) as f32 / 16.0).collect();
        assert_eq!(psnr(&a, &a).unwrap(), f64::INFINITY);
        assert!((ssim(&a, &a, shape(3, 16, 16)).unwrap() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_shapes_are_errors() {
        let a = vec![0.5f32; 3 * 10 * 10];
        assert_eq!(
            ssim(&a, &a, shape(3, 10, 10)),
            Err(QualityError::TooSmall {
                min: 11,
                w: 10,
                h: 10
            })
        );
        assert!(matches!(mse(&a, &a[1..]), Err(QualityError::Shape { .. })));
        assert!(matches!(
            ssim(&a, &a, shape(3, 11, 11)),
            Err(QualityError::Shape { .. })
        ));
    }

    /// `testdata/quality/reference.json`: pairs of 8-bit RGB images (height × width × 3, value k means k/255)
    /// with the MSE, PSNR and SSIM that scikit-image computed for them (`make_reference.py` beside it):
    /// `peak_signal_noise_ratio(a, b, data_range=1)`, `structural_similarity(a, b, gaussian_weights=True,
    /// sigma=1.5, use_sample_covariance=False, data_range=1, channel_axis=-1)`.
    #[test]
    fn metrics_match_scikit_image_on_the_reference_pairs() {
        let path = avdc_testdata::repo_root().join("testdata/quality/reference.json");
        let text =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
        let cases = doc["cases"].as_array().unwrap();
        assert!(!cases.is_empty());
        for case in cases {
            let name = case["name"].as_str().unwrap();
            let (h, w) = (
                case["height"].as_u64().unwrap() as usize,
                case["width"].as_u64().unwrap() as usize,
            );
            // HWC 8-bit -> planar CHW f32 on [0, 1].
            let planar = |key: &str| -> Vec<f32> {
                let v: Vec<f64> = case[key]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect();
                assert_eq!(v.len(), h * w * 3, "{name}: {key}");
                let mut out = vec![0.0f32; v.len()];
                for y in 0..h {
                    for x in 0..w {
                        for c in 0..3 {
                            out[c * h * w + y * w + x] = (v[(y * w + x) * 3 + c] / 255.0) as f32;
                        }
                    }
                }
                out
            };
            let (a, b) = (planar("a"), planar("b"));
            let want_mse = case["mse"].as_f64().unwrap();
            let got_mse = mse(&a, &b).unwrap();
            // f32 pixels (k/255 rounded to f32) against skimage's f64: relative 1e-6.
            assert!(
                (got_mse - want_mse).abs() <= 1e-6 * want_mse.max(1e-12),
                "{name}: mse {got_mse} vs {want_mse}"
            );
            let got_psnr = psnr(&a, &b).unwrap();
            match case["psnr"].as_str() {
                Some("inf") => assert_eq!(got_psnr, f64::INFINITY, "{name}"),
                _ => {
                    let want = case["psnr"].as_f64().unwrap();
                    assert!(
                        (got_psnr - want).abs() < 1e-5,
                        "{name}: psnr {got_psnr} vs {want}"
                    );
                }
            }
            let want_ssim = case["ssim"].as_f64().unwrap();
            let got_ssim = ssim(&a, &b, shape(3, h, w)).unwrap();
            assert!(
                (got_ssim - want_ssim).abs() < 1e-6,
                "{name}: ssim {got_ssim} vs {want_ssim}"
            );
        }
    }

    #[test]
    fn window_is_normalised_and_symmetric() {
        let g = window();
        assert!((g.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        for k in 0..SSIM_RADIUS {
            assert_eq!(g[k], g[2 * SSIM_RADIUS - k]);
        }
    }
}
