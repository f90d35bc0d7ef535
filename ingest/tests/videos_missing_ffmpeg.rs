//! Without ffmpeg, constructing a video reader fails and the message says exactly what to install.
//! (A separate test binary: it changes the process environment.)

use avdc_ingest::video::{ENV_FFMPEG, ENV_FFPROBE};
use avdc_ingest::videos::{VideoReaderConfig, VideosReader};

#[test]
fn missing_ffmpeg_names_the_package() {
    // SAFETY: the only test in this binary, so no other thread reads the environment concurrently.
    unsafe {
        std::env::set_var(ENV_FFMPEG, "/nonexistent/ffmpeg");
        std::env::set_var(ENV_FFPROBE, "/nonexistent/ffprobe");
    }
    let err = VideosReader::new(VideoReaderConfig::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("/nonexistent/ffmpeg") && err.contains("apt-get install ffmpeg"),
        "{err}"
    );
}
