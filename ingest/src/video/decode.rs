//! Streaming decode: `ffmpeg … -f rawvideo -pix_fmt rgb24 -` read one frame at a time, each frame compressed as
//! it arrives.
//!
//! Why this shape: a decoded 10-minute 1080p video is ~110 GB of RGB, so nothing may hold the decoded video. A
//! reader thread pulls fixed-size frames from the pipe into a small bounded channel (at most
//! [`QUEUE_FRAMES`] raw frames in flight) while the caller's thread compresses batches of frames in parallel
//! (rayon) into the frame codec — PNG by default. Memory is therefore the encoded video plus a few raw frames
//! (`Raw` keeps RGB8, so there memory is the decoded size: use it only with small frames). Decoding and
//! compression overlap because ffmpeg keeps decoding into the pipe while a batch is compressed.
//!
//! Verification: the frames are encoded here from the pixels ffmpeg produced, so they are valid by construction
//! and the pipeline does not decode them again; it checks the CRC-32C recorded for each frame in [`Decoded`]
//! instead. What can be wrong is the *video*: ffmpeg exits 0 on a truncated or damaged file after decoding what
//! it could, so any error it prints (it runs at `-loglevel error`) fails the clip with ffmpeg's message.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc;

use avdc_datasets::Frame;
use rayon::prelude::*;

use super::geometry::{Plan, Transform};
use super::probe::VideoInfo;
use super::{VideoError, ffmpeg_program, spawn_error};

/// Raw frames buffered between the pipe reader and the compressor.
pub const QUEUE_FRAMES: usize = 8;

/// Capacity asked for the pipe ffmpeg writes frames into (Linux; the default is 64 KiB, and 1 MiB is the
/// unprivileged limit `/proc/sys/fs/pipe-max-size` ships with). A 1080p RGB frame is 6 MB, so with the default
/// every frame costs ~95 wake-ups of each side; the larger pipe streams a 1080p video faster (measurements:
/// docs/benchmarks.md#history-ingest).
pub const PIPE_BYTES: usize = 1 << 20;

/// Half-width of the timestamp tolerance used for clip windows (LeRobot's `tolerance_s` is 1e-4).
pub const WINDOW_TOLERANCE_S: f64 = 1e-4;

/// A clip window in seconds, relative to the start of the video stream: frames with `start <= t < end`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// First timestamp kept.
    pub start: f64,
    /// Timestamps from here on are dropped (`None`: to the end).
    pub end: Option<f64>,
}

/// How decoded frames are stored in the [`VideoRecord`](avdc_datasets::VideoRecord).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum FrameEncoding {
    /// PNG (lossless, fast compression): the default for decoded sources.
    #[default]
    Png,
    /// JPEG at this quality (1..=100).
    Jpeg {
        /// Encoder quality.
        quality: u8,
    },
    /// Raw RGB8 (memory = decoded size).
    Raw,
}

/// A running `ffmpeg` whose stdout yields `width*height*3`-byte frames.
pub struct FrameStream {
    child: Child,
    stdout: Option<ChildStdout>,
    stderr: Option<std::thread::JoinHandle<String>>,
    path: PathBuf,
    /// Output width.
    pub width: u32,
    /// Output height.
    pub height: u32,
    finished: bool,
}

/// The ffmpeg arguments (after the program name) that decode `path` with `window` and `plan`.
pub fn ffmpeg_args(
    path: &Path,
    info: &VideoInfo,
    window: Option<Window>,
    t: &Transform,
    plan: &Plan,
) -> Vec<String> {
    let mut a: Vec<String> = ["-nostdin", "-hide_banner", "-loglevel", "error"]
        .map(String::from)
        .to_vec();
    let mut filters = Vec::new();
    if let Some(w) = window {
        let start = info.start_time + w.start;
        // Coarse seek one second early (ffmpeg then decodes and discards up to it); `trim` picks the exact frames
        // on the original timestamps (`-copyts`).
        a.extend([
            "-copyts".into(),
            "-ss".into(),
            format!("{:.6}", (start - 1.0).max(0.0)),
        ]);
        let mut trim = format!("trim=start={:.6}", start - WINDOW_TOLERANCE_S);
        if let Some(end) = w.end {
            trim.push_str(&format!(
                ":end={:.6}",
                info.start_time + end - WINDOW_TOLERANCE_S
            ));
        }
        filters.push(trim);
    }
    a.push("-i".into());
    a.push(path.to_string_lossy().into_owned());
    if let Some(f) = t.fps {
        filters.push(format!("fps={f}"));
    }
    filters.extend(plan.filters());
    a.extend(["-map", "0:v:0", "-an", "-sn", "-dn"].map(String::from));
    if !filters.is_empty() {
        a.push("-vf".into());
        a.push(filters.join(","));
    }
    a.extend(
        [
            "-fps_mode",
            "passthrough",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-",
        ]
        .map(String::from),
    );
    a
}

/// Lines of ffmpeg's error output quoted in a [`VideoError::Decode`].
const ERROR_LINES: usize = 3;

/// The first `n` non-empty lines of `msg`, joined with ` | `, with a count of the lines left out.
fn first_lines(msg: &str, n: usize) -> String {
    let lines: Vec<&str> = msg
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    let mut out = lines[..lines.len().min(n)].join(" | ");
    if lines.len() > n {
        out.push_str(&format!(" (and {} more lines)", lines.len() - n));
    }
    out
}

/// Asks for a [`PIPE_BYTES`] pipe; where that is refused (an older kernel, a lower limit) the default stays.
#[cfg(target_os = "linux")]
fn widen_pipe(out: &ChildStdout) {
    use std::os::fd::AsRawFd;
    // SAFETY: `fcntl(F_SETPIPE_SZ)` on a pipe descriptor this process owns (kept open by `out`) only changes the
    // pipe's capacity; it touches no memory of ours, and its failure is harmless (the capacity stays).
    let _ = unsafe {
        libc::fcntl(
            out.as_raw_fd(),
            libc::F_SETPIPE_SZ,
            PIPE_BYTES as libc::c_int,
        )
    };
}

#[cfg(not(target_os = "linux"))]
fn widen_pipe(_out: &ChildStdout) {}

impl FrameStream {
    /// Starts decoding `path` (already probed as `info`).
    pub fn open(
        path: &Path,
        info: &VideoInfo,
        window: Option<Window>,
        t: &Transform,
    ) -> Result<Self, VideoError> {
        t.validate()?;
        let (dw, dh) = info.display_size();
        let plan = t.plan(dw, dh);
        let program = ffmpeg_program();
        let mut child = Command::new(&program)
            .args(ffmpeg_args(path, info, window, t, &plan))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| spawn_error(&program, e))?;
        let stdout = child.stdout.take();
        if let Some(out) = &stdout {
            widen_pipe(out);
        }
        let stderr = super::collect_stderr(&mut child);
        Ok(FrameStream {
            child,
            stdout,
            stderr,
            path: path.to_path_buf(),
            width: plan.width,
            height: plan.height,
            finished: false,
        })
    }

    /// Bytes of one output frame.
    pub fn frame_bytes(&self) -> usize {
        self.width as usize * self.height as usize * 3
    }

    fn decode_err(&self, reason: String) -> VideoError {
        VideoError::Decode {
            path: self.path.clone(),
            reason,
        }
    }

    /// Fills `buf` (of [`Self::frame_bytes`] bytes) with the next frame; `false` at the end of the stream.
    pub fn read_frame(&mut self, buf: &mut [u8]) -> Result<bool, VideoError> {
        let Some(out) = self.stdout.as_mut() else {
            return Ok(false);
        };
        let mut filled = 0;
        while filled < buf.len() {
            match out.read(&mut buf[filled..]) {
                Ok(0) => break,
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(self.decode_err(format!("reading ffmpeg output: {e}"))),
            }
        }
        if filled == 0 {
            return Ok(false);
        }
        if filled < buf.len() {
            return Err(self.decode_err(format!(
                "ffmpeg output ended inside a frame ({filled} of {} bytes)",
                buf.len()
            )));
        }
        Ok(true)
    }

    /// Waits for ffmpeg; a failed exit, or any error ffmpeg printed (a truncated or damaged file decodes with
    /// exit status 0), becomes an error carrying ffmpeg's message.
    pub fn finish(mut self) -> Result<(), VideoError> {
        self.stdout = None;
        self.finished = true;
        let status = self
            .child
            .wait()
            .map_err(|e| self.decode_err(format!("waiting for ffmpeg: {e}")))?;
        let msg = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        if !status.success() {
            return Err(self.decode_err(format!("ffmpeg exited with {status}: {}", msg.trim())));
        }
        // ffmpeg runs at `-loglevel error` and exits 0 on a truncated or damaged file after decoding what it
        // could (concealed or missing frames): anything it printed means the clip is not the recording.
        if !msg.trim().is_empty() {
            return Err(self.decode_err(format!(
                "ffmpeg reported errors (the file is truncated or damaged): {}",
                first_lines(&msg, ERROR_LINES)
            )));
        }
        Ok(())
    }
}

impl Drop for FrameStream {
    fn drop(&mut self) {
        if !self.finished {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A decoded (and compressed) clip.
#[derive(Debug)]
pub struct Decoded {
    /// The frames in order, in the requested [`FrameEncoding`].
    pub frames: Vec<Frame>,
    /// CRC-32C of each frame's stored bytes ([`frame_crc32c`]), computed right after encoding: the pipeline
    /// checks it instead of decoding frames it knows to be valid (see [`crate::source::FrameOrigin`]).
    pub crc32c: Vec<u32>,
    /// Output width.
    pub width: u32,
    /// Output height.
    pub height: u32,
}

/// CRC-32C of a frame's stored bytes (the encoded bytes, or the RGB8 pixels of a raw frame).
pub fn frame_crc32c(frame: &Frame) -> u32 {
    match frame {
        Frame::Encoded(bytes) => crc32c::crc32c(bytes),
        Frame::Rgb8 { data, .. } => crc32c::crc32c(data),
    }
}

/// Compresses one RGB8 frame (`Raw` keeps the buffer as the frame).
pub fn encode_frame(
    rgb: Vec<u8>,
    width: u32,
    height: u32,
    enc: FrameEncoding,
) -> Result<Frame, String> {
    match enc {
        FrameEncoding::Raw => Ok(Frame::Rgb8 {
            width,
            height,
            data: rgb,
        }),
        _ => compress_rgb(&rgb, width, height, enc).map(Frame::Encoded),
    }
}

/// PNG or JPEG bytes of one RGB8 frame (`Raw`: a copy of the pixels).
pub fn compress_rgb(
    rgb: &[u8],
    width: u32,
    height: u32,
    enc: FrameEncoding,
) -> Result<Vec<u8>, String> {
    use image::ImageEncoder;
    match enc {
        FrameEncoding::Raw => Ok(rgb.to_vec()),
        FrameEncoding::Png => {
            let mut out = Vec::with_capacity(rgb.len() / 4);
            image::codecs::png::PngEncoder::new_with_quality(
                &mut out,
                image::codecs::png::CompressionType::Fast,
                // Paeth: as small as Adaptive on camera footage at a third to a half of its cost.
                image::codecs::png::FilterType::Paeth,
            )
            .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
            .map_err(|e| e.to_string())?;
            Ok(out)
        }
        FrameEncoding::Jpeg { quality } => {
            let mut out = Vec::with_capacity(rgb.len() / 10);
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100))
                .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
                .map_err(|e| e.to_string())?;
            Ok(out)
        }
    }
}

/// Decodes `path` (probed as `info`) between `window`, transformed by `t`, into frames compressed as `enc`.
///
/// `max_frames` guards against absurd inputs: decoding stops with an error once more frames arrive.
pub fn decode_video(
    path: &Path,
    info: &VideoInfo,
    window: Option<Window>,
    t: &Transform,
    enc: FrameEncoding,
    max_frames: usize,
) -> Result<Decoded, VideoError> {
    let mut stream = FrameStream::open(path, info, window, t)?;
    let (width, height, nbytes) = (stream.width, stream.height, stream.frame_bytes());
    let batch = (rayon::current_num_threads() * 2).max(2);
    let mut frames: Vec<Frame> = Vec::new();
    let mut crcs: Vec<u32> = Vec::new();
    let (tx, rx) = mpsc::sync_channel::<Vec<u8>>(QUEUE_FRAMES);
    // Compressed frames' raw buffers go back to the reader, so steady state allocates nothing.
    let (ret_tx, ret_rx) = mpsc::channel::<Vec<u8>>();
    let result = std::thread::scope(|s| -> Result<(), VideoError> {
        let reader = s.spawn(|| -> Result<(), VideoError> {
            let (tx, ret_rx) = (tx, ret_rx);
            let mut count = 0usize;
            loop {
                let mut buf = ret_rx.try_recv().unwrap_or_else(|_| vec![0u8; nbytes]);
                if !stream.read_frame(&mut buf)? {
                    return Ok(());
                }
                count += 1;
                if count > max_frames {
                    return Err(stream.decode_err(format!("more than {max_frames} frames")));
                }
                if tx.send(buf).is_err() {
                    return Ok(()); // the compressor stopped on an error of its own
                }
            }
        });
        let mut pending: Vec<Vec<u8>> = Vec::with_capacity(batch);
        let compress = |pending: &mut Vec<Vec<u8>>,
                        frames: &mut Vec<Frame>,
                        crcs: &mut Vec<u32>|
         -> Result<(), VideoError> {
            let first = frames.len();
            let done: Vec<Result<(Frame, u32), String>> = pending
                .par_drain(..)
                .map(|rgb| {
                    let frame = match enc {
                        FrameEncoding::Raw => encode_frame(rgb, width, height, enc),
                        _ => {
                            let out = compress_rgb(&rgb, width, height, enc).map(Frame::Encoded);
                            let _ = ret_tx.send(rgb);
                            out
                        }
                    }?;
                    let crc = frame_crc32c(&frame);
                    Ok((frame, crc))
                })
                .collect();
            for (i, f) in done.into_iter().enumerate() {
                let (frame, crc) = f.map_err(|reason| VideoError::Image {
                    path: path.to_path_buf(),
                    frame: first + i,
                    reason,
                })?;
                frames.push(frame);
                crcs.push(crc);
            }
            Ok(())
        };
        let mut own = Ok(());
        for buf in rx.iter() {
            pending.push(buf);
            if pending.len() == batch
                && let Err(e) = compress(&mut pending, &mut frames, &mut crcs)
            {
                own = Err(e);
                break;
            }
        }
        drop(rx);
        let read = reader.join().unwrap_or_else(|_| {
            Err(VideoError::Decode {
                path: path.to_path_buf(),
                reason: "frame reader thread panicked".into(),
            })
        });
        own?;
        read?;
        compress(&mut pending, &mut frames, &mut crcs)
    });
    result?; // on error, dropping `stream` kills ffmpeg
    stream.finish()?;
    if frames.is_empty() {
        let what = match window {
            Some(w) => format!("no frames in the window [{}, {:?}) s", w.start, w.end),
            None => "no frames decoded".to_string(),
        };
        return Err(VideoError::Decode {
            path: path.to_path_buf(),
            reason: what,
        });
    }
    Ok(Decoded {
        frames,
        crc32c: crcs,
        width,
        height,
    })
}
