//! Video files through the `ffmpeg` / `ffprobe` programs.
//!
//! Why programs and not a library binding: the Debian package `ffmpeg` is all a machine (or CI) needs, the build
//! stays fast (no bindgen, no `-dev` packages), and every codec Debian ships (H.264, H.265, VP9, AV1 via libdav1d)
//! works. Decoded frames stream through a pipe as `rgb24` (`-f rawvideo -pix_fmt rgb24 -`) one frame at a time,
//! and each frame is encoded (PNG by default) as soon as it arrives, so memory is proportional to the *encoded*
//! size of one video plus a small batch of raw frames, never to the decoded size of the whole video.
//!
//! - [`probe`]: `ffprobe` → [`probe::VideoInfo`] (codec, coded size, rotation, fps, frame count, start time).
//! - [`geometry`]: the user's `--fps`, `--max-side`, `--resize`, `--center-crop` → an exact ffmpeg filter chain
//!   whose output size is known before decoding starts.
//! - [`decode`]: the streaming decoder and the per-frame encoder.
//!
//! Requirements: ffmpeg ≥ 5.0 (`-fps_mode`); Debian 12's `apt-get install ffmpeg` (5.1) brings every decoder
//! and encoder used here (h264, hevc, vp9, libdav1d; libx264, libsvtav1). `AVDC_FFMPEG` / `AVDC_FFPROBE`
//! name other binaries.
//!
//! Rotation: ffmpeg auto-rotates phone videos by their display matrix, so frames come out upright; the coded
//! size, rotation, codec and fps are recorded in the row's `extra` by the readers.

pub mod decode;
pub mod encode;
pub mod geometry;
pub mod probe;

use std::collections::HashMap;
use std::ffi::OsString;
use std::path::PathBuf;
use std::sync::{Mutex, OnceLock};

/// The install hint given whenever `ffmpeg` or `ffprobe` cannot be run.
pub const INSTALL_HINT: &str = "install it with `apt-get install ffmpeg` (Debian/Ubuntu package `ffmpeg`, which provides ffmpeg and ffprobe)";

/// Environment variable naming the `ffmpeg` program to run (default: `ffmpeg` on `PATH`).
pub const ENV_FFMPEG: &str = "AVDC_FFMPEG";
/// Environment variable naming the `ffprobe` program to run (default: `ffprobe` on `PATH`).
pub const ENV_FFPROBE: &str = "AVDC_FFPROBE";

/// Errors of probing, decoding and encoding videos.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    /// The program could not be started because it is not installed (or not on `PATH`).
    #[error("`{program}` was not found: {hint}")]
    MissingProgram {
        /// The program that was looked for.
        program: String,
        /// What to install.
        hint: &'static str,
    },
    /// The program exists but could not be started.
    #[error("could not run `{program}`: {source}")]
    Spawn {
        /// The program.
        program: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// `ffprobe` failed or its output is not what we expect.
    #[error("probing {path}: {reason}")]
    Probe {
        /// The video file.
        path: PathBuf,
        /// What went wrong (with ffprobe's own message when it gave one).
        reason: String,
    },
    /// `ffmpeg` failed while decoding, or its output stream is inconsistent.
    #[error("decoding {path}: {reason}")]
    Decode {
        /// The video file.
        path: PathBuf,
        /// What went wrong (with ffmpeg's own message when it gave one).
        reason: String,
    },
    /// `ffmpeg` failed while encoding.
    #[error("encoding {path}: {reason}")]
    Encode {
        /// The output file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A frame could not be compressed into the frame codec.
    #[error("compressing frame {frame} of {path}: {reason}")]
    Image {
        /// The video file.
        path: PathBuf,
        /// Frame index.
        frame: usize,
        /// The image encoder's message.
        reason: String,
    },
    /// The requested transform is contradictory (e.g. `--resize` together with `--max-side`).
    #[error("video options: {0}")]
    Options(String),
}

/// The `ffmpeg` program to run: `$AVDC_FFMPEG` or `ffmpeg`.
pub fn ffmpeg_program() -> OsString {
    std::env::var_os(ENV_FFMPEG).unwrap_or_else(|| OsString::from("ffmpeg"))
}

/// The `ffprobe` program to run: `$AVDC_FFPROBE` or `ffprobe`.
pub fn ffprobe_program() -> OsString {
    std::env::var_os(ENV_FFPROBE).unwrap_or_else(|| OsString::from("ffprobe"))
}

/// Maps a spawn error to [`VideoError::MissingProgram`] when the program does not exist.
/// Collects a child's stderr on a thread (so a chatty ffmpeg never blocks on a full pipe); join it for the
/// text once the child is done.
pub(crate) fn collect_stderr(
    child: &mut std::process::Child,
) -> Option<std::thread::JoinHandle<String>> {
    use std::io::Read;
    child.stderr.take().map(|mut s| {
        std::thread::spawn(move || {
            let mut msg = String::new();
            let _ = s.read_to_string(&mut msg);
            msg
        })
    })
}

pub(crate) fn spawn_error(program: &OsString, err: std::io::Error) -> VideoError {
    let program = program.to_string_lossy().into_owned();
    if err.kind() == std::io::ErrorKind::NotFound {
        VideoError::MissingProgram {
            program,
            hint: INSTALL_HINT,
        }
    } else {
        VideoError::Spawn {
            program,
            source: err,
        }
    }
}

/// Checks that `ffmpeg` and `ffprobe` can be run (`-version`), so a missing install is reported once, up front.
///
/// The answer is remembered per pair of program paths for the life of the process: auto-detection builds the
/// video readers for every input folder, and two process spawns per build cost more than ingesting a small
/// image dataset.
pub fn check_programs() -> Result<(), VideoError> {
    /// A check's outcome, replayable as the same error.
    #[derive(Clone)]
    enum Outcome {
        Ok,
        Missing(String, &'static str),
        Failed(String, String),
    }
    type Checked = Mutex<HashMap<(OsString, OsString), Outcome>>;
    static CHECKED: OnceLock<Checked> = OnceLock::new();
    let key = (ffmpeg_program(), ffprobe_program());
    let cache = CHECKED.get_or_init(|| Mutex::new(HashMap::new()));
    let known = cache.lock().ok().and_then(|c| c.get(&key).cloned());
    let outcome = match known {
        Some(o) => o,
        None => {
            let o = match run_version_checks(&key) {
                Ok(()) => Outcome::Ok,
                Err(VideoError::MissingProgram { program, hint }) => {
                    Outcome::Missing(program, hint)
                }
                Err(e) => Outcome::Failed(key.0.to_string_lossy().into_owned(), e.to_string()),
            };
            if let Ok(mut c) = cache.lock() {
                c.insert(key, o.clone());
            }
            o
        }
    };
    match outcome {
        Outcome::Ok => Ok(()),
        Outcome::Missing(program, hint) => Err(VideoError::MissingProgram { program, hint }),
        Outcome::Failed(program, message) => Err(VideoError::Spawn {
            program,
            source: std::io::Error::other(message),
        }),
    }
}

fn run_version_checks((ffmpeg, ffprobe): &(OsString, OsString)) -> Result<(), VideoError> {
    for program in [ffmpeg, ffprobe] {
        let out = std::process::Command::new(program)
            .arg("-version")
            .stdin(std::process::Stdio::null())
            .output()
            .map_err(|e| spawn_error(program, e))?;
        if !out.status.success() {
            return Err(VideoError::Spawn {
                program: program.to_string_lossy().into_owned(),
                source: std::io::Error::other(format!("`-version` exited with {}", out.status)),
            });
        }
    }
    Ok(())
}

/// The file extensions (lower case) taken as video files.
pub const VIDEO_EXTENSIONS: [&str; 4] = ["mp4", "mov", "mkv", "webm"];

/// Whether `path` has one of [`VIDEO_EXTENSIONS`] (case-insensitive).
pub fn is_video_file(path: &std::path::Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| VIDEO_EXTENSIONS.iter().any(|v| e.eq_ignore_ascii_case(v)))
}
