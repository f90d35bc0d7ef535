//! Test datasets for the loader tests: synthetic videos whose pixels say where they came from.
//!
//! Frame `t` of video `v` has, at pixel `(x, y)`: R = `v·40 + t`, G = `y`, B = `x`. So any output pixel tells
//! which video and frame it was read from and at which source coordinates (frames ≤ 255 px, ≤ 40 frames, ≤ 6
//! videos).

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use avdc_datasets::codec::encode_png;
use avdc_datasets::manifest::Manifest;
use avdc_datasets::schema::Codec;
use avdc_datasets::shard::{ShardWriter, ShardWriterOptions};
use avdc_datasets::{Frame, TextSource, VideoRecord};
use image::RgbImage;

/// Width and height of the synthetic frames.
pub const W: u32 = 40;
/// Height of the synthetic frames.
pub const H: u32 = 30;

/// Frame `t` of video `v` (module docs).
pub fn frame(v: usize, t: usize, w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(v * 40 + t) as u8, y as u8, x as u8])
    })
}

/// One synthetic video record.
pub fn record(v: usize, len: usize, w: u32, h: u32, codec: Codec) -> VideoRecord {
    let frames = (0..len)
        .map(|t| {
            let img = frame(v, t, w, h);
            match codec {
                Codec::Raw => Frame::Rgb8 {
                    width: w,
                    height: h,
                    data: img.into_raw(),
                },
                _ => Frame::Encoded(encode_png(&img).unwrap()),
            }
        })
        .collect();
    VideoRecord {
        video_id: format!("vid-{v}"),
        episode_id: format!("ep-{v}"),
        source: "metaworld".into(),
        source_path: format!("metaworld_dataset/task-{}/corner/{v:03}", v % 3),
        task: format!("task {}", v % 3),
        text_source: TextSource::FolderName,
        camera: "corner".into(),
        fps: None,
        frames,
        actions: None,
        states: None,
        extra: None,
    }
}

/// Writes `records` with the shard writer (shards of at most `target` bytes) plus a manifest into `dir`.
pub fn write_dataset(dir: &Path, records: &[VideoRecord], codec: Codec, target: u64) {
    let mut w = ShardWriter::new(
        dir,
        ShardWriterOptions {
            target_bytes: target,
            ..Default::default()
        },
    );
    let mut shards = Vec::new();
    for r in records {
        shards.extend(w.write(std::slice::from_ref(r), codec).unwrap());
    }
    shards.extend(w.finish().unwrap());
    Manifest::new("loader-test", "0", serde_json::json!({}), shards)
        .write(dir)
        .unwrap();
}

/// Video lengths of the standard test dataset (L = 1, L < T and long videos).
pub const LENGTHS: [usize; 6] = [5, 1, 12, 7, 3, 20];

/// The standard test dataset in `codec`, in several shards, inside a fresh temp dir.
pub fn standard(codec: Codec) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let recs: Vec<_> = LENGTHS
        .iter()
        .enumerate()
        .map(|(v, &len)| record(v, len, W, H, codec))
        .collect();
    // Small target: several shards, so global indexing across shards is exercised.
    write_dataset(dir.path(), &recs, codec, 40_000);
    let path = dir.path().to_path_buf();
    (dir, path)
}

/// The demonstrations folder (`avdc_testdata::data_dir`: `testdata/data` unless `AVDC_SHARED_DATA` is set).
pub use avdc_testdata::data_dir as shared_data;

/// The videos of an AVDC Meta-World folder (`metaworld_dataset/<task>/<camera>/<seq>/<n>.png`, frames sorted
/// numerically, task text = folder name with '-' → ' '), as records in `codec` (`png`: source bytes kept).
/// Panics with the path when the folder is missing (tests never skip silently).
pub fn metaworld_records(root: &Path, codec: Codec) -> Vec<VideoRecord> {
    let base = root.join("metaworld_dataset");
    assert!(
        base.is_dir(),
        "fixture missing: {} (set AVDC_SHARED_DATA)",
        base.display()
    );
    let dirs = |p: &Path| -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(p)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
            .map(|e| e.unwrap().path())
            .filter(|p| p.is_dir())
            .collect();
        v.sort();
        v
    };
    let mut out = Vec::new();
    for task in dirs(&base) {
        for cam in dirs(&task) {
            for seq in dirs(&cam) {
                let mut frames: Vec<(u64, PathBuf)> = std::fs::read_dir(&seq)
                    .unwrap()
                    .map(|e| e.unwrap().path())
                    .filter_map(|p| {
                        let n = p
                            .file_name()?
                            .to_str()?
                            .strip_suffix(".png")?
                            .parse()
                            .ok()?;
                        Some((n, p))
                    })
                    .collect();
                frames.sort();
                let frames = frames
                    .iter()
                    .map(|(_, p)| {
                        let bytes = std::fs::read(p).unwrap();
                        match codec {
                            Codec::Raw => {
                                let img = avdc_datasets::codec::decode_rgb8(&bytes).unwrap();
                                Frame::Rgb8 {
                                    width: img.width(),
                                    height: img.height(),
                                    data: img.into_raw(),
                                }
                            }
                            _ => Frame::Encoded(bytes),
                        }
                    })
                    .collect();
                let name = task.file_name().unwrap().to_str().unwrap().to_string();
                let mut r = record(out.len(), 0, 1, 1, codec);
                r.video_id = seq.strip_prefix(root).unwrap().display().to_string();
                r.task = name.replace('-', " ");
                r.frames = frames;
                out.push(r);
            }
        }
    }
    out
}

/// The data settings of AVDC's three training scripts, as the tests' fixtures (the library has no presets: a
/// run's settings come from `configs/*.toml`, whose `[data]` sections state the same values).
pub mod avdc {
    use avdc_datasets::loader::LoaderConfig;
    use avdc_datasets::sampler::Sampler;
    use avdc_datasets::transform::{Preprocess, Size};

    /// Meta-World's training stack (`randomcrop=True`): from 320×240, CenterCrop 160, a random 128 crop,
    /// Resize 128 (a no-op). Net: a 128×128 window with top-left `x ∈ [80, 112]`, `y ∈ [40, 72]`.
    pub fn metaworld_preprocess() -> Preprocess {
        Preprocess {
            input_size: Some(Size::new(320, 240)),
            center_crop: Some(Size::new(160, 160)),
            random_crop: Some(Size::new(128, 128)),
            resize: Some(Size::new(128, 128)),
        }
    }

    /// Meta-World without augmentation (`randomcrop=False`): CenterCrop 128 of the 320×240 frame.
    pub fn metaworld_center_preprocess() -> Preprocess {
        Preprocess {
            input_size: Some(Size::new(320, 240)),
            center_crop: Some(Size::new(128, 128)),
            random_crop: None,
            resize: Some(Size::new(128, 128)),
        }
    }

    /// Bridge: Resize((48, 64)), 64 wide and 48 high.
    pub fn bridge_preprocess() -> Preprocess {
        Preprocess {
            resize: Some(Size::new(64, 48)),
            ..Preprocess::default()
        }
    }

    /// Meta-World's sampler: adaptive, T = 8.
    pub fn metaworld_sampler() -> Sampler {
        Sampler::Adaptive { frames: 8 }
    }

    /// Meta-World's loader at batch `b`.
    pub fn metaworld_loader(b: usize) -> LoaderConfig {
        LoaderConfig::new(metaworld_sampler(), metaworld_preprocess(), b)
    }

    /// Bridge's loader at batch `b`: uniform T = 7, 1 GiB clip cache.
    pub fn bridge_loader(b: usize) -> LoaderConfig {
        LoaderConfig {
            cache_bytes: 1 << 30,
            ..LoaderConfig::new(Sampler::Uniform { frames: 7 }, bridge_preprocess(), b)
        }
    }
}
