//! The readers known to `avdc-ingest`, in auto-detection order: adding a reader is a [`Format`] variant and one
//! entry in [`READERS`].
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
//!
//! Why a [`Format`] enum beside the table: `--format` is one of a fixed set of names, so a front end can list them
//! in its help and refuse another as a usage error before anything runs (with the `clap` feature it is a
//! `clap::ValueEnum`); the names are spelt once, in [`Format::name`].

use std::path::PathBuf;

use crate::frames::{FramesReader, FramesReaderConfig};
use crate::ithor::IthorReader;
use crate::lerobot::LerobotReader;
use crate::metaworld::MetaworldReader;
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

/// A reader, as `--format` names it: one entry of [`READERS`] each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Format {
    /// AVDC's Meta-World frame folders.
    Metaworld,
    /// AVDC's iTHOR frame folders.
    Ithor,
    /// Bridge raw trajectories.
    BridgeRaw,
    /// Bridge numpy files.
    BridgeNumpy,
    /// RLDS/TFDS tfrecord shards.
    Rlds,
    /// LeRobot v2.1 / v3.0 datasets.
    Lerobot,
    /// Video files.
    Videos,
    /// Folders of frame images.
    Frames,
}

impl Format {
    /// Every format, in detection order (that of [`READERS`]).
    pub const ALL: [Format; 8] = [
        Format::Metaworld,
        Format::Ithor,
        Format::BridgeRaw,
        Format::BridgeNumpy,
        Format::Rlds,
        Format::Lerobot,
        Format::Videos,
        Format::Frames,
    ];

    /// The `--format` name (and the reader's `source` column value).
    pub fn name(self) -> &'static str {
        match self {
            Format::Metaworld => "metaworld",
            Format::Ithor => "ithor",
            Format::BridgeRaw => "bridge_raw",
            Format::BridgeNumpy => "bridge_numpy",
            Format::Rlds => "rlds",
            Format::Lerobot => "lerobot",
            Format::Videos => "videos",
            Format::Frames => "frames",
        }
    }

    /// The reader's entry in [`READERS`].
    pub fn entry(self) -> &'static ReaderEntry {
        READERS
            .iter()
            .find(|e| e.format == self)
            .expect("every format has an entry in READERS (tested)")
    }
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A `--format` name that no reader has.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown format `{}` (known: {})", .0, names().join(", "))]
pub struct UnknownFormat(pub String);

impl std::str::FromStr for Format {
    type Err = UnknownFormat;

    fn from_str(s: &str) -> Result<Format, UnknownFormat> {
        Format::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| UnknownFormat(s.to_string()))
    }
}

/// `--format` as a command-line choice: the names of [`Format::name`], each with what the reader looks for.
#[cfg(feature = "clap")]
impl clap::ValueEnum for Format {
    fn value_variants<'a>() -> &'a [Self] {
        &Format::ALL
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.name()).help(self.entry().looks_for))
    }
}

/// One registered reader.
pub struct ReaderEntry {
    /// The `--format` value.
    pub format: Format,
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
            .field("format", &self.format)
            .field("generic", &self.generic)
            .finish()
    }
}

impl ReaderEntry {
    /// The `--format` name (and the `source` column value).
    pub fn name(&self) -> &'static str {
        self.format.name()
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
        format: Format::Metaworld,
        generic: false,
        construct: |_| Ok(Box::new(MetaworldReader)),
        claims: None,
        looks_for: "`metaworld_dataset/<task>/<camera>/<seq>/<n>.png` frame folders",
        needs_ffmpeg: false,
    },
    ReaderEntry {
        format: Format::Ithor,
        generic: false,
        construct: |_| Ok(Box::new(IthorReader)),
        claims: None,
        looks_for: "`thor_dataset/<Object>/<seq>/frames/<n>.png` frame folders",
        needs_ffmpeg: false,
    },
    ReaderEntry {
        format: Format::BridgeRaw,
        generic: false,
        construct: |_| Ok(Box::new(crate::bridge_raw::BridgeRawReader)),
        claims: None,
        looks_for: "Bridge raw trajectories `raw/traj_group<G>/traj<N>/images<k>/im_<t>.jpg`",
        needs_ffmpeg: false,
    },
    ReaderEntry {
        format: Format::BridgeNumpy,
        generic: false,
        construct: |_| Ok(Box::new(crate::bridge_numpy::BridgeNumpyReader)),
        claims: None,
        looks_for: "Bridge numpy files `<split>/out.npy`",
        needs_ffmpeg: false,
    },
    ReaderEntry {
        format: Format::Rlds,
        generic: false,
        construct: |_| Ok(Box::new(RldsReader::new())),
        claims: None,
        looks_for: "RLDS/TFDS `*.tfrecord*` shards beside their `dataset_info.json`",
        needs_ffmpeg: false,
    },
    ReaderEntry {
        format: Format::Lerobot,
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
        format: Format::Videos,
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
        format: Format::Frames,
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
    READERS.iter().find(|e| e.name() == name)
}

/// All `--format` names, in detection order.
pub fn names() -> Vec<&'static str> {
    READERS.iter().map(ReaderEntry::name).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_format_has_one_entry_in_detection_order_and_its_name_parses_back() {
        let formats: Vec<Format> = READERS.iter().map(|e| e.format).collect();
        assert_eq!(formats, Format::ALL);
        for f in Format::ALL {
            assert_eq!(f.entry().format, f);
            assert_eq!(f.name().parse::<Format>(), Ok(f));
            let reader_name = (f.entry().construct)(&ReaderOptions::default()).map(|r| r.name());
            if let Ok(n) = reader_name {
                assert_eq!(n, f.name(), "the reader's own name");
            }
        }
        let e = "nope".parse::<Format>().unwrap_err().to_string();
        assert!(e.contains("`nope`") && e.contains("bridge_raw"), "{e}");
    }

    #[cfg(feature = "clap")]
    #[test]
    fn the_command_line_choices_are_the_format_names() {
        use clap::ValueEnum;
        for f in Format::ALL {
            assert_eq!(<Format as ValueEnum>::from_str(f.name(), false), Ok(f));
        }
        assert!(<Format as ValueEnum>::from_str("bridge-raw", false).is_err());
    }
}
