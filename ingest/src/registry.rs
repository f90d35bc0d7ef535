//! The readers known to `avdc-ingest`, in auto-detection order: adding a reader is one line in [`READERS`].
//!
//! Why a table of constructors rather than a list of instances: some readers need options from the command line
//! (captions file, frame rate, geometry for the video decoders) and some can fail to construct (ffmpeg missing),
//! and a reader that is not asked for must cost nothing.
//!
//! Auto-detection (no `--format`): every *specific* reader whose `detect` accepts the input is used (one input
//! may hold several layouts, e.g. AVDC's sample holds `metaworld_dataset/` and `thor_dataset/`); only when no
//! specific reader matches, the first *generic* one that does (`videos`, then `frames`) is used. A reader whose
//! [`ReaderEntry::claims`] finds its layout's marker file but cannot parse it stops the detection with that error
//! (a broken LeRobot `meta/info.json` is not a folder of videos), and one that claims an input but cannot run
//! (ffmpeg missing) says so instead of letting the input go unrecognised.

use std::path::PathBuf;

use crate::avdc::{IthorReader, MetaworldReader};
use crate::frames::{FramesReader, FramesReaderConfig};
use crate::lerobot::LerobotReader;
use crate::rlds::RldsReader;
use crate::source::SourceReader;
use crate::video::decode::FrameEncoding;
use crate::video::geometry::{CenterCrop, Transform};
use crate::videos::{VideoReaderConfig, VideosReader};

/// Command-line options a reader may use when it is constructed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReaderOptions {
    /// `--fps`: frame rate to record (frame folders) or to resample to (video files).
    pub fps: Option<f32>,
    /// `--captions FILE` for video readers.
    pub captions: Option<PathBuf>,
    /// `--resize WxH` (decoding readers may apply it while decoding; the pipeline skips frames already that size).
    pub resize: Option<(u32, u32)>,
    /// `--center-crop WxH` (likewise).
    pub center_crop: Option<(u32, u32)>,
    /// `--codec jpeg --jpeg-quality Q`: decoding readers may encode decoded frames as JPEG at this quality.
    pub jpeg_quality: Option<u8>,
    /// `--max-side N`: video decoders scale down so the longer side is at most N (aspect kept).
    pub max_side: Option<u32>,
}

/// Builds a reader from the options; the error says why it cannot run (e.g. a missing program).
pub type Construct = fn(&ReaderOptions) -> Result<Box<dyn SourceReader>, String>;

/// One registered reader.
pub struct ReaderEntry {
    /// The `--format` name (and the `source` column value).
    pub name: &'static str,
    /// Generic readers (any folder of videos or images) are only auto-detected when no specific one matches.
    pub generic: bool,
    /// Constructor.
    pub construct: Construct,
    /// For readers whose construction is costly (the video readers run `ffmpeg -version`): a cheap layout check
    /// that auto-detection runs first, so other datasets never pay for the construction. `Ok(true)`: the input
    /// has this layout; `Err(why)`: it has the layout's marker file but the file is broken (detection stops).
    pub claims: Option<Claims>,
    /// What the reader looks for, for the message of a run that found nothing.
    pub looks_for: &'static str,
    /// The reader runs `ffmpeg`/`ffprobe` (a missing ffmpeg is reported as such).
    pub needs_ffmpeg: bool,
}

/// A layout check: `Ok(true)` the input has the layout, `Ok(false)` not, `Err(why)` its marker file is broken.
pub type Claims = fn(&std::path::Path) -> Result<bool, String>;

impl std::fmt::Debug for ReaderEntry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReaderEntry")
            .field("name", &self.name)
            .field("generic", &self.generic)
            .finish()
    }
}

fn video_config(o: &ReaderOptions) -> VideoReaderConfig {
    VideoReaderConfig {
        transform: Transform {
            fps: o.fps.map(f64::from),
            max_side: o.max_side,
            resize: o.resize,
            center_crop: o
                .center_crop
                .map_or(CenterCrop::None, |(w, h)| CenterCrop::Size(w, h)),
        },
        encoding: o
            .jpeg_quality
            .map_or(FrameEncoding::Png, |quality| FrameEncoding::Jpeg {
                quality,
            }),
        captions: o.captions.clone(),
        ..VideoReaderConfig::default()
    }
}

/// Every reader, in detection order. Adding a reader: one line here (and its module in `lib.rs`).
pub const READERS: &[ReaderEntry] = &[
    ReaderEntry {
        name: "metaworld",
        generic: false,
        construct: |_| Ok(Box::new(MetaworldReader)),
        claims: None,
        looks_for: "`metaworld_dataset/<task>/<camera>/<seq>/<n>.png` frame folders",
        needs_ffmpeg: false,
    },
    ReaderEntry {
        name: "ithor",
        generic: false,
        construct: |_| Ok(Box::new(IthorReader)),
        claims: None,
        looks_for: "`thor_dataset/<Object>/<seq>/frames/<n>.png` frame folders",
        needs_ffmpeg: false,
    },
    ReaderEntry {
        name: "bridge_raw",
        generic: false,
        construct: |_| Ok(Box::new(crate::bridge_raw::BridgeRawReader)),
        claims: None,
        looks_for: "Bridge raw trajectories `raw/traj_group<G>/traj<N>/images<k>/im_<t>.jpg`",
        needs_ffmpeg: false,
    },
    ReaderEntry {
        name: "bridge_numpy",
        generic: false,
        construct: |_| Ok(Box::new(crate::bridge_numpy::BridgeNumpyReader)),
        claims: None,
        looks_for: "Bridge numpy files `<split>/out.npy`",
        needs_ffmpeg: false,
    },
    ReaderEntry {
        name: "rlds",
        generic: false,
        construct: |_| Ok(Box::new(RldsReader::new())),
        claims: None,
        looks_for: "RLDS/TFDS `*.tfrecord*` shards beside their `dataset_info.json`",
        needs_ffmpeg: false,
    },
    ReaderEntry {
        name: "lerobot",
        generic: false,
        construct: |o| {
            LerobotReader::new(video_config(o))
                .map(|r| Box::new(r) as Box<dyn SourceReader>)
                .map_err(|e| e.to_string())
        },
        claims: Some(crate::lerobot::LerobotReader::looks_like),
        looks_for: "a LeRobot dataset (`meta/info.json`)",
        needs_ffmpeg: true,
    },
    ReaderEntry {
        name: "videos",
        generic: true,
        construct: |o| {
            VideosReader::new(video_config(o))
                .map(|r| Box::new(r) as Box<dyn SourceReader>)
                .map_err(|e| e.to_string())
        },
        claims: Some(crate::videos::VideosReader::claims),
        looks_for: "video files (mp4, mov, mkv, webm, ...)",
        needs_ffmpeg: true,
    },
    ReaderEntry {
        name: "frames",
        generic: true,
        construct: |o| {
            Ok(Box::new(FramesReader::new(FramesReaderConfig {
                fps: o.fps,
            })))
        },
        claims: None,
        looks_for: "folders of png/jpg frame images",
        needs_ffmpeg: false,
    },
];

/// The entry named `name`.
pub fn find(name: &str) -> Option<&'static ReaderEntry> {
    READERS.iter().find(|e| e.name == name)
}

/// All `--format` names, in detection order.
pub fn names() -> Vec<&'static str> {
    READERS.iter().map(|e| e.name).collect()
}
