//! Streaming encode: RGB8 frames written into `ffmpeg -f rawvideo -pix_fmt rgb24 -i - … out.mp4`.
//!
//! Why streaming: a LeRobot v3.0 mp4 concatenates many episodes of one camera, far more frames than fit in
//! memory; frames are written one at a time into ffmpeg's stdin and ffmpeg's stderr is drained by a thread so
//! neither side can block the other.
//!
//! Encoder choice ([`Encoder::Auto`]): `libsvtav1` (LeRobot's default: AV1, yuv420p, GOP 2, crf 30) when both
//! sides are even and at least 64 px (SVT-AV1 1.4 refuses anything else); otherwise `libx264` (crf 18, GOP 2),
//! with yuv420p for even sizes and yuv444p for odd ones (4:2:0 needs even sides).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};

use super::{VideoError, ffmpeg_program, spawn_error};

/// Which encoder writes the mp4s.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Encoder {
    /// `libsvtav1` where it can encode the size, else `libx264`.
    #[default]
    Auto,
    /// AV1 through SVT-AV1 (even sides ≥ 64 px only).
    Libsvtav1,
    /// H.264 through x264.
    Libx264,
}

/// The concrete encoder settings for one size.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncoderSettings {
    /// ffmpeg encoder name.
    pub codec: &'static str,
    /// Codec name as ffprobe reports it (`av1`, `h264`), for LeRobot's `video.codec`.
    pub codec_name: &'static str,
    /// Output pixel format.
    pub pix_fmt: &'static str,
    /// Constant rate factor.
    pub crf: u32,
    /// GOP length (keyframe interval).
    pub gop: u32,
}

impl Encoder {
    /// Settings for `width × height`, or an error when the chosen encoder cannot encode that size.
    pub fn settings(self, width: u32, height: u32) -> Result<EncoderSettings, VideoError> {
        let even = width.is_multiple_of(2) && height.is_multiple_of(2);
        let av1_ok = even && width >= 64 && height >= 64;
        let x264 = EncoderSettings {
            codec: "libx264",
            codec_name: "h264",
            pix_fmt: if even { "yuv420p" } else { "yuv444p" },
            crf: 18,
            gop: 2,
        };
        let av1 = EncoderSettings {
            codec: "libsvtav1",
            codec_name: "av1",
            pix_fmt: "yuv420p",
            crf: 30,
            gop: 2,
        };
        match self {
            Encoder::Auto => Ok(if av1_ok { av1 } else { x264 }),
            Encoder::Libx264 => Ok(x264),
            Encoder::Libsvtav1 if av1_ok => Ok(av1),
            Encoder::Libsvtav1 => Err(VideoError::Options(format!(
                "libsvtav1 cannot encode {width}x{height} (needs even sides of at least 64 px); use libx264"
            ))),
        }
    }
}

/// A running `ffmpeg` encoding RGB8 frames into an mp4.
pub struct FrameSink {
    child: Child,
    stdin: Option<ChildStdin>,
    stderr: Option<std::thread::JoinHandle<String>>,
    path: PathBuf,
    width: u32,
    height: u32,
    frames: u64,
    finished: bool,
}

impl FrameSink {
    /// Starts encoding `width × height` frames at `fps` into `path`.
    pub fn create(
        path: &Path,
        width: u32,
        height: u32,
        fps: f64,
        s: &EncoderSettings,
    ) -> Result<Self, VideoError> {
        let program = ffmpeg_program();
        let mut cmd = Command::new(&program);
        cmd.args([
            "-nostdin",
            "-hide_banner",
            "-loglevel",
            "error",
            "-y",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
        ])
        .args([
            "-s",
            &format!("{width}x{height}"),
            "-r",
            &format!("{fps}"),
            "-i",
            "-",
        ])
        .args([
            "-an",
            "-c:v",
            s.codec,
            "-g",
            &s.gop.to_string(),
            "-crf",
            &s.crf.to_string(),
            "-pix_fmt",
            s.pix_fmt,
        ]);
        if s.codec == "libx264" {
            cmd.args(["-preset", "veryfast"]);
        } else {
            cmd.args(["-preset", "10", "-svtav1-params", "enable-stat-report=0"]);
        }
        cmd.args(["-f", "mp4"]).arg(path);
        let mut child = cmd
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| spawn_error(&program, e))?;
        let stdin = child.stdin.take();
        let stderr = super::collect_stderr(&mut child);
        Ok(FrameSink {
            child,
            stdin,
            stderr,
            path: path.to_path_buf(),
            width,
            height,
            frames: 0,
            finished: false,
        })
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Bytes of the output file so far (ffmpeg writes the media data progressively).
    pub fn bytes_so_far(&self) -> u64 {
        std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0)
    }

    /// Writes one frame of `width*height*3` bytes.
    pub fn write_frame(&mut self, rgb: &[u8]) -> Result<(), VideoError> {
        let want = self.width as usize * self.height as usize * 3;
        let err = |reason: String| VideoError::Encode {
            path: self.path.clone(),
            reason,
        };
        if rgb.len() != want {
            return Err(err(format!(
                "frame has {} bytes, expected {want}",
                rgb.len()
            )));
        }
        let Some(stdin) = self.stdin.as_mut() else {
            return Err(err("encoder already closed".into()));
        };
        if let Err(e) = stdin.write_all(rgb) {
            // ffmpeg died: report its own message.
            self.stdin = None;
            let _ = self.child.wait();
            self.finished = true;
            let msg = self
                .stderr
                .take()
                .and_then(|h| h.join().ok())
                .unwrap_or_default();
            return Err(err(format!("writing to ffmpeg: {e}: {}", msg.trim())));
        }
        self.frames += 1;
        Ok(())
    }

    /// Closes ffmpeg's input, waits for it and checks its exit status.
    pub fn finish(mut self) -> Result<u64, VideoError> {
        self.stdin = None;
        self.finished = true;
        let status = self.child.wait().map_err(|e| VideoError::Encode {
            path: self.path.clone(),
            reason: e.to_string(),
        })?;
        let msg = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        if !status.success() {
            return Err(VideoError::Encode {
                path: self.path.clone(),
                reason: format!("ffmpeg exited with {status}: {}", msg.trim()),
            });
        }
        Ok(self.frames)
    }
}

impl Drop for FrameSink {
    fn drop(&mut self) {
        if !self.finished {
            self.stdin = None;
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
