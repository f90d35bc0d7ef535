//! The user's resampling and resizing options as an exact ffmpeg filter chain.
//!
//! Why compute sizes here rather than let ffmpeg pick them (`scale=-2:…`): frames are read from a pipe in
//! fixed-size chunks, so the output size must be known exactly before decoding; computing it once in Rust also
//! makes the rounding rule documented and testable.
//!
//! Order of operations, after ffmpeg's auto-rotation: clip window (`trim`) → `fps` resample → center crop →
//! scale. Rules:
//! - `center_crop = Size(w, h)`: the central `w×h` window (clamped to the frame).
//! - `center_crop = Aspect` with `resize = W×H`: the largest central window of aspect `W:H`, then scaled to `W×H`
//!   (what dlimp does for Something-Something: crop to the target aspect, then resize). Without `resize`, the
//!   largest central square.
//! - `resize = W×H` without a crop: scaled to exactly `W×H` (aspect not kept).
//! - `max_side = N`: scaled down (never up) so that the longer side is `N`, aspect kept, the other side rounded
//!   to the nearest pixel (at least 1).

use super::VideoError;

/// How to center-crop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum CenterCrop {
    /// No crop.
    #[default]
    None,
    /// Largest central window with the aspect of `resize` (a square without `resize`).
    Aspect,
    /// The central window of this width and height.
    Size(u32, u32),
}

/// Frame-rate and geometry options of a video reader.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Transform {
    /// Resample to this many frames per second (ffmpeg's `fps` filter: drops or repeats frames).
    pub fps: Option<f64>,
    /// Scale down so that the longer side is at most this.
    pub max_side: Option<u32>,
    /// Scale to exactly this width and height.
    pub resize: Option<(u32, u32)>,
    /// Center crop, applied before scaling.
    pub center_crop: CenterCrop,
}

/// The crop and scale worked out for one input size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Plan {
    /// `(w, h, x, y)` of the crop window, when cropping.
    pub crop: Option<(u32, u32, u32, u32)>,
    /// Target `(w, h)` of the scaler, when scaling.
    pub scale: Option<(u32, u32)>,
    /// Output width.
    pub width: u32,
    /// Output height.
    pub height: u32,
}

impl Transform {
    /// Checks the options for contradictions and out-of-range values.
    pub fn validate(&self) -> Result<(), VideoError> {
        if self.resize.is_some() && self.max_side.is_some() {
            return Err(VideoError::Options(
                "`--resize` and `--max-side` exclude each other".into(),
            ));
        }
        if let Some(f) = self.fps
            && !(f.is_finite() && f > 0.0 && f <= 1000.0)
        {
            return Err(VideoError::Options(format!(
                "`--fps {f}` must be in (0, 1000]"
            )));
        }
        let ok = |v: u32| (1..=16384).contains(&v);
        if let Some(n) = self.max_side
            && !ok(n)
        {
            return Err(VideoError::Options(format!(
                "`--max-side {n}` must be in 1..=16384"
            )));
        }
        if let Some((w, h)) = self.resize
            && !(ok(w) && ok(h))
        {
            return Err(VideoError::Options(format!(
                "`--resize {w}x{h}`: sides must be in 1..=16384"
            )));
        }
        if let CenterCrop::Size(w, h) = self.center_crop
            && !(ok(w) && ok(h))
        {
            return Err(VideoError::Options(format!(
                "`--center-crop {w}x{h}`: sides must be in 1..=16384"
            )));
        }
        Ok(())
    }

    /// Whether the transform changes pixels (crop or scale) for some input.
    pub fn changes_geometry(&self) -> bool {
        self.max_side.is_some() || self.resize.is_some() || self.center_crop != CenterCrop::None
    }

    /// Works out the crop and scale for a `w×h` (displayed) input.
    pub fn plan(&self, w: u32, h: u32) -> Plan {
        let crop = match self.center_crop {
            CenterCrop::None => None,
            CenterCrop::Size(cw, ch) => Some((cw.min(w), ch.min(h))),
            CenterCrop::Aspect => {
                let (aw, ah) = self.resize.unwrap_or((1, 1));
                // Largest window of aspect aw:ah inside w×h.
                let (ww, hh) = if (w as u64) * (ah as u64) > (h as u64) * (aw as u64) {
                    (((h as u64 * aw as u64) / ah as u64).max(1) as u32, h)
                } else {
                    (w, ((w as u64 * ah as u64) / aw as u64).max(1) as u32)
                };
                Some((ww, hh))
            }
        }
        .filter(|&(cw, ch)| (cw, ch) != (w, h))
        .map(|(cw, ch)| (cw, ch, (w - cw) / 2, (h - ch) / 2));
        let (cw, ch) = crop.map_or((w, h), |c| (c.0, c.1));
        let target = if let Some(r) = self.resize {
            Some(r)
        } else if let Some(n) = self.max_side {
            let long = cw.max(ch);
            (long > n).then(|| {
                let s = |v: u32| (((v as f64) * (n as f64) / (long as f64)).round() as u32).max(1);
                (s(cw), s(ch))
            })
        } else {
            None
        };
        let scale = target.filter(|&t| t != (cw, ch));
        let (width, height) = scale.unwrap_or((cw, ch));
        Plan {
            crop,
            scale,
            width,
            height,
        }
    }
}

impl Plan {
    /// The ffmpeg filters of this plan (`crop=…`, `scale=…`), in order.
    pub fn filters(&self) -> Vec<String> {
        let mut f = Vec::new();
        if let Some((w, h, x, y)) = self.crop {
            f.push(format!("crop={w}:{h}:{x}:{y}"));
        }
        if let Some((w, h)) = self.scale {
            f.push(format!("scale={w}:{h}:flags=area"));
        }
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_side_keeps_aspect_and_never_upscales() {
        let t = Transform {
            max_side: Some(128),
            ..Default::default()
        };
        let p = t.plan(1920, 1080);
        assert_eq!((p.width, p.height), (128, 72));
        assert_eq!(t.plan(100, 50).scale, None);
    }

    #[test]
    fn aspect_crop_then_resize() {
        let t = Transform {
            resize: Some((240, 240)),
            center_crop: CenterCrop::Aspect,
            ..Default::default()
        };
        let p = t.plan(427, 240);
        assert_eq!(p.crop, Some((240, 240, 93, 0)));
        assert_eq!(p.scale, None);
        assert_eq!(p.filters(), vec!["crop=240:240:93:0".to_string()]);
        let p = t.plan(640, 480);
        assert_eq!(p.crop, Some((480, 480, 80, 0)));
        assert_eq!((p.width, p.height), (240, 240));
    }

    #[test]
    fn contradictions_are_refused() {
        let t = Transform {
            resize: Some((64, 64)),
            max_side: Some(64),
            ..Default::default()
        };
        assert!(t.validate().is_err());
        assert!(
            Transform {
                fps: Some(0.0),
                ..Default::default()
            }
            .validate()
            .is_err()
        );
    }
}
