//! `ffprobe` → what a reader needs to know about a video before decoding it.
//!
//! Why probe first: the decoder reads fixed-size `rgb24` frames from a pipe, so the output size must be known
//! exactly before the first byte arrives; and the row's `extra` records the source's codec, coded size,
//! rotation and fps so that a user can tell what the pixels were made from.

use std::path::Path;
use std::process::{Command, Stdio};

use serde_json::Value;

use super::{VideoError, ffprobe_program, spawn_error};

/// What `ffprobe` says about the first video stream of a file.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoInfo {
    /// Codec name (`h264`, `hevc`, `vp9`, `av1`, ...).
    pub codec: String,
    /// Pixel format of the stream (`yuv420p`, ...), empty when unknown.
    pub pix_fmt: String,
    /// Coded width (before rotation).
    pub width: u32,
    /// Coded height (before rotation).
    pub height: u32,
    /// Display rotation in degrees, normalised to 0, 90, 180 or 270 (from the display matrix or the `rotate` tag).
    pub rotation: u32,
    /// Average frame rate (`avg_frame_rate`, else `r_frame_rate`), when the container states one.
    pub fps: Option<f64>,
    /// Number of frames, when the container states it.
    pub num_frames: Option<u64>,
    /// Duration in seconds, when known.
    pub duration: Option<f64>,
    /// Start time of the stream in seconds (0 when unknown); clip windows are relative to it.
    pub start_time: f64,
}

impl VideoInfo {
    /// Width and height as displayed, i.e. after ffmpeg's auto-rotation (swapped for 90° and 270°).
    pub fn display_size(&self) -> (u32, u32) {
        if self.rotation % 180 == 90 {
            (self.height, self.width)
        } else {
            (self.width, self.height)
        }
    }

    /// The facts recorded in a row's `extra` JSON.
    pub fn to_extra(&self) -> serde_json::Map<String, Value> {
        let mut m = serde_json::Map::new();
        m.insert("codec".into(), Value::from(self.codec.clone()));
        m.insert("pix_fmt".into(), Value::from(self.pix_fmt.clone()));
        m.insert("original_width".into(), Value::from(self.width));
        m.insert("original_height".into(), Value::from(self.height));
        m.insert("rotation".into(), Value::from(self.rotation));
        m.insert(
            "source_fps".into(),
            self.fps.map(Value::from).unwrap_or(Value::Null),
        );
        m.insert(
            "source_frames".into(),
            self.num_frames.map(Value::from).unwrap_or(Value::Null),
        );
        m.insert(
            "source_duration".into(),
            self.duration.map(Value::from).unwrap_or(Value::Null),
        );
        m
    }
}

/// Runs `ffprobe` on `path` and parses its first video stream.
pub fn probe(path: &Path) -> Result<VideoInfo, VideoError> {
    let program = ffprobe_program();
    let out = Command::new(&program)
        .args([
            "-v",
            "error",
            "-print_format",
            "json",
            "-show_streams",
            "-show_format",
        ])
        .args(["-select_streams", "v:0"])
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| spawn_error(&program, e))?;
    let err = |reason: String| VideoError::Probe {
        path: path.to_path_buf(),
        reason,
    };
    if !out.status.success() {
        let msg = String::from_utf8_lossy(&out.stderr).trim().to_string();
        return Err(err(format!("ffprobe exited with {}: {msg}", out.status)));
    }
    let json: Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| err(format!("ffprobe output is not JSON: {e}")))?;
    parse_probe(&json).map_err(err)
}

/// Parses `ffprobe -print_format json -show_streams -show_format` output (first video stream).
pub fn parse_probe(json: &Value) -> Result<VideoInfo, String> {
    let stream = json
        .get("streams")
        .and_then(Value::as_array)
        .and_then(|s| {
            s.iter()
                .find(|s| s.get("codec_type").and_then(Value::as_str) == Some("video"))
        })
        .ok_or_else(|| "no video stream".to_string())?;
    let dim = |key: &str| -> Result<u32, String> {
        let v = stream
            .get(key)
            .and_then(Value::as_u64)
            .ok_or_else(|| format!("stream has no `{key}`"))?;
        if v == 0 || v > 16384 {
            return Err(format!(
                "`{key}` = {v} is not a plausible frame size (1..=16384)"
            ));
        }
        Ok(v as u32)
    };
    let width = dim("width")?;
    let height = dim("height")?;
    let str_of = |v: Option<&Value>| v.and_then(Value::as_str).map(str::to_string);
    let num = |v: Option<&Value>| -> Option<f64> {
        match v? {
            Value::String(s) => s.trim().parse::<f64>().ok(),
            Value::Number(n) => n.as_f64(),
            _ => None,
        }
    };
    let fps = ["avg_frame_rate", "r_frame_rate"]
        .iter()
        .filter_map(|k| str_of(stream.get(*k)).and_then(|s| parse_rate(&s)))
        .next();
    let rotation = stream
        .get("side_data_list")
        .and_then(Value::as_array)
        .and_then(|l| l.iter().find_map(|d| num(d.get("rotation"))))
        .or_else(|| num(stream.get("tags").and_then(|t| t.get("rotate"))))
        .unwrap_or(0.0);
    let rotation = ((rotation.round() as i64).rem_euclid(360)) as u32;
    if !rotation.is_multiple_of(90) {
        return Err(format!("rotation {rotation}° is not a multiple of 90°"));
    }
    let format = json.get("format");
    Ok(VideoInfo {
        codec: str_of(stream.get("codec_name")).unwrap_or_default(),
        pix_fmt: str_of(stream.get("pix_fmt")).unwrap_or_default(),
        width,
        height,
        rotation,
        fps,
        num_frames: num(stream.get("nb_frames"))
            .filter(|n| *n > 0.0)
            .map(|n| n as u64),
        duration: num(stream.get("duration"))
            .or_else(|| num(format.and_then(|f| f.get("duration")))),
        start_time: num(stream.get("start_time"))
            .filter(|t| t.is_finite())
            .unwrap_or(0.0),
    })
}

/// Parses an ffprobe rate `"30000/1001"` or `"30"`; `0/0` and non-positive rates give `None`.
pub fn parse_rate(s: &str) -> Option<f64> {
    let r = match s.split_once('/') {
        Some((n, d)) => {
            let (n, d) = (n.trim().parse::<f64>().ok()?, d.trim().parse::<f64>().ok()?);
            if d == 0.0 {
                return None;
            }
            n / d
        }
        None => s.trim().parse::<f64>().ok()?,
    };
    (r.is_finite() && r > 0.0).then_some(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_parse() {
        assert_eq!(parse_rate("30/1"), Some(30.0));
        assert!((parse_rate("30000/1001").unwrap() - 29.97).abs() < 1e-3);
        assert_eq!(parse_rate("0/0"), None);
        assert_eq!(parse_rate("12"), Some(12.0));
    }

    #[test]
    fn rotation_from_display_matrix_swaps_display_size() {
        let json = serde_json::json!({"streams": [{"codec_type": "video", "codec_name": "h264", "width": 160,
            "height": 96, "avg_frame_rate": "10/1", "nb_frames": "20",
            "side_data_list": [{"side_data_type": "Display Matrix", "rotation": -90}]}], "format": {}});
        let info = parse_probe(&json).unwrap();
        assert_eq!(info.rotation, 270);
        assert_eq!(info.display_size(), (96, 160));
        assert_eq!(info.num_frames, Some(20));
        assert_eq!(info.fps, Some(10.0));
    }

    #[test]
    fn absurd_size_is_refused() {
        let json = serde_json::json!({"streams": [{"codec_type": "video", "width": 100000, "height": 96}]});
        assert!(parse_probe(&json).unwrap_err().contains("width"));
    }
}
