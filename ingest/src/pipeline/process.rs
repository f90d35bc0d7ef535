//! Per-video frame work: verification, optional crop/resize, and conversion to the shard codec.
//!
//! Why every source frame is decoded even in passthrough: a dataset must never hold a frame that fails at
//! training time, so ingest proves each frame decodes (with the same decoder the readers use,
//! [`avdc_datasets::codec`]) and that all frames of a video share one size; the decoded pixels are then dropped
//! and the source bytes stored. Frames a video reader encoded itself from the pixels ffmpeg decoded
//! ([`FrameOrigin::Encoded`]) are the exception: they decode by construction, and decoding them again cost more
//! than the video decode itself, so they are checked by header (pass 1) and by the CRC-32C recorded when they
//! were encoded. Each frame is decoded at most once, and the per-frame work runs in parallel.
//!
//! Codec choice (`--codec` absent = passthrough):
//! - all frames PNG → `png`, source bytes kept; all JPEG → `jpeg` with quality 0 ("source bytes kept");
//! - decoded sources (`Frame::Rgb8`) → `png` (lossless);
//! - a video mixing PNG and JPEG frames → re-encoded to `png` from the decoded pixels (lossless with respect to
//!   what the decoder sees, never a second lossy step), with a warning;
//! - a dataset mixing PNG and JPEG *videos* keeps each video's own codec: the shard writer starts a new shard
//!   whenever the codec changes, so every shard is homogeneous and its `avdc.codec` metadata is true.
//!
//! With `--codec X`, frames already in `X` (and not transformed) are kept as they are; others are decoded and
//! encoded as `X`. `--center-crop` runs before `--resize` (AVDC's CenterCrop then Resize); a frame that already
//! has the output size is not transformed again (decoding readers may have applied the geometry themselves).

use avdc_datasets::codec::{self, EncodedKind};
use avdc_datasets::{Codec, Frame, VideoRecord};
use image::RgbImage;
use image::imageops::FilterType;
use rayon::prelude::*;

use crate::source::{FrameOrigin, Reject, Warning};
use crate::video::decode::frame_crc32c;

/// `--codec` values (a `clap::ValueEnum` with the `clap` feature: `png`, `jpeg` or `jpg`, `raw`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum CodecChoice {
    /// Lossless PNG.
    Png,
    /// JPEG at `--jpeg-quality`.
    #[cfg_attr(feature = "clap", value(alias = "jpg"))]
    Jpeg,
    /// Raw RGB8.
    Raw,
}

/// Frame options of an ingest run.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameOptions {
    /// `--resize WxH`.
    pub resize: Option<(u32, u32)>,
    /// `--center-crop WxH`.
    pub center_crop: Option<(u32, u32)>,
    /// `--codec` (None: passthrough).
    pub codec: Option<CodecChoice>,
    /// `--jpeg-quality` (used when encoding JPEG).
    pub jpeg_quality: u8,
}

impl Default for FrameOptions {
    fn default() -> Self {
        FrameOptions {
            resize: None,
            center_crop: None,
            codec: None,
            jpeg_quality: 90,
        }
    }
}

/// A video ready for the shard writer.
#[derive(Debug)]
pub struct Processed {
    /// The record with frames in `codec`.
    pub record: VideoRecord,
    /// Its shard codec.
    pub codec: Codec,
    /// Notes (e.g. a mixed-codec video re-encoded).
    pub warnings: Vec<Warning>,
}

/// Whether a stored id or path could escape a folder if used as a file name (absolute, `..`, NUL, backslash).
pub fn escapes(name: &str) -> bool {
    name.starts_with('/') || name.contains(['\0', '\\']) || name.split('/').any(|c| c == "..")
}

/// Name of frame `t` for messages: `source_path/<file>` when the reader listed `extra.frame_files`.
fn frame_name(rec: &VideoRecord, t: usize) -> String {
    let file = rec
        .extra
        .as_ref()
        .and_then(|e| e.get("frame_files"))
        .and_then(|f| f.get(t))
        .and_then(|f| f.as_str());
    match file {
        Some(f) => format!("{}/{f}", rec.source_path),
        None => format!("{}#frame{t}", rec.source_path),
    }
}

/// torchvision's CenterCrop offset: `int(round((size - crop) / 2))`, Python's round-half-to-even.
fn crop_offset(size: u32, crop: u32) -> u32 {
    let d = size - crop;
    let half = d / 2;
    if d % 2 == 1 && half % 2 == 1 {
        half + 1
    } else {
        half
    }
}

/// Output size of a `w`×`h` frame under the options, or why it cannot be produced.
fn output_size(w: u32, h: u32, opts: &FrameOptions) -> Result<(u32, u32), String> {
    let (mut ow, mut oh) = (w, h);
    if let Some((cw, ch)) = opts.center_crop {
        if cw > w || ch > h {
            return Err(format!(
                "--center-crop {cw}x{ch} is larger than the {w}x{h} frames"
            ));
        }
        (ow, oh) = (cw, ch);
    }
    if let Some(r) = opts.resize {
        (ow, oh) = r;
    }
    Ok((ow, oh))
}

fn transform(img: RgbImage, opts: &FrameOptions) -> RgbImage {
    let mut img = img;
    if let Some((cw, ch)) = opts.center_crop
        && (cw, ch) != img.dimensions()
    {
        let (x, y) = (crop_offset(img.width(), cw), crop_offset(img.height(), ch));
        img = image::imageops::crop_imm(&img, x, y, cw, ch).to_image();
    }
    if let Some((rw, rh)) = opts.resize
        && (rw, rh) != img.dimensions()
    {
        img = image::imageops::resize(&img, rw, rh, FilterType::Triangle);
    }
    img
}

fn encode(img: RgbImage, codec: Codec) -> Result<Frame, String> {
    Ok(match codec {
        Codec::Raw => Frame::Rgb8 {
            width: img.width(),
            height: img.height(),
            data: img.into_raw(),
        },
        Codec::Png => Frame::Encoded(codec::encode_png(&img).map_err(|e| e.to_string())?),
        Codec::Jpeg { quality } => {
            Frame::Encoded(codec::encode_jpeg(&img, quality).map_err(|e| e.to_string())?)
        }
    })
}

/// Verifies, transforms and encodes one video whose frames are source bytes ([`FrameOrigin::Source`]: every
/// frame is decoded once). A failure rejects the video with a reason naming the frame file.
pub fn process_video(rec: VideoRecord, opts: &FrameOptions) -> Result<Processed, Reject> {
    process_loaded(rec, &FrameOrigin::Source, opts)
}

/// [`process_video`] for a video of the given origin: frames the reader encoded itself
/// ([`FrameOrigin::Encoded`]) and that are stored as they are are checked by header and CRC-32C, not decoded.
/// Frames are worked on in parallel on the current rayon pool; the result does not depend on its size.
pub fn process_loaded(
    mut rec: VideoRecord,
    origin: &FrameOrigin,
    opts: &FrameOptions,
) -> Result<Processed, Reject> {
    let reject = |path: String, reason: String| Reject { path, reason };
    if escapes(&rec.video_id) || escapes(&rec.source_path) || escapes(&rec.episode_id) {
        return Err(reject(
            rec.source_path.clone(),
            format!(
                "name would escape the output folder (video_id `{}`)",
                rec.video_id
            ),
        ));
    }
    if rec.frames.is_empty() {
        return Err(reject(
            rec.source_path.clone(),
            "empty trajectory: no frames".into(),
        ));
    }
    // Pass 1: header sizes and kinds, cheap; catches absurd sizes before any pixel allocation.
    let mut kinds = Vec::with_capacity(rec.frames.len());
    let mut size: Option<(u32, u32)> = None;
    for (t, f) in rec.frames.iter().enumerate() {
        let (kind, s) = match f {
            Frame::Encoded(bytes) => {
                let kind =
                    codec::sniff(bytes).map_err(|e| reject(frame_name(&rec, t), e.to_string()))?;
                (
                    Some(kind),
                    codec::encoded_dimensions(bytes)
                        .map_err(|e| reject(frame_name(&rec, t), e.to_string()))?,
                )
            }
            Frame::Rgb8 {
                width,
                height,
                data,
            } => {
                codec::check_size(*width, *height)
                    .map_err(|e| reject(frame_name(&rec, t), e.to_string()))?;
                if data.len() != *width as usize * *height as usize * 3 {
                    return Err(reject(
                        frame_name(&rec, t),
                        format!("raw frame has {} bytes, not {width}x{height}x3", data.len()),
                    ));
                }
                (None, (*width, *height))
            }
        };
        match size {
            None => size = Some(s),
            Some(first) if first != s => {
                return Err(reject(
                    frame_name(&rec, t),
                    format!(
                        "frames of different sizes: {}x{} here, {}x{} in frame 0",
                        s.0, s.1, first.0, first.1
                    ),
                ));
            }
            Some(_) => {}
        }
        kinds.push(kind);
    }
    let (w, h) = size.unwrap_or((0, 0));
    let out_size = output_size(w, h, opts).map_err(|e| reject(rec.source_path.clone(), e))?;
    let transforming = out_size != (w, h);
    let mut warnings = Vec::new();
    let all = |k: EncodedKind| kinds.iter().all(|x| *x == Some(k));
    let codec = match opts.codec {
        Some(CodecChoice::Png) => Codec::Png,
        Some(CodecChoice::Raw) => Codec::Raw,
        Some(CodecChoice::Jpeg) if !transforming && all(EncodedKind::Jpeg) => {
            Codec::Jpeg { quality: 0 }
        }
        Some(CodecChoice::Jpeg) => Codec::Jpeg {
            quality: opts.jpeg_quality,
        },
        None if !transforming && all(EncodedKind::Jpeg) => Codec::Jpeg { quality: 0 },
        None => {
            if kinds.contains(&Some(EncodedKind::Png)) && kinds.contains(&Some(EncodedKind::Jpeg)) {
                warnings.push(Warning {
                    path: rec.source_path.clone(),
                    message: "video mixes PNG and JPEG frames; stored as PNG re-encoded from the decoded pixels".into(),
                });
            }
            Codec::Png
        }
    };
    // Pass 2, in parallel over frames (results collected in frame order, and the first failing frame in order
    // is the one reported, so the outcome does not depend on the thread count):
    // - a frame this crate encoded itself and keeps as it is: its CRC-32C must match the one recorded at encode
    //   time (no decode: the bytes came out of our encoder, so they decode by construction);
    // - a source frame kept as it is: decoded once (verification), the pixels dropped, the bytes kept;
    // - anything else: decoded (or taken as raw pixels), transformed, encoded in the shard codec.
    let crcs = match origin {
        FrameOrigin::Source => None,
        FrameOrigin::Encoded { crc32c } if crc32c.len() == rec.frames.len() => Some(crc32c),
        FrameOrigin::Encoded { crc32c } => {
            return Err(reject(
                rec.source_path.clone(),
                format!(
                    "the reader recorded {} frame checksums for {} frames",
                    crc32c.len(),
                    rec.frames.len()
                ),
            ));
        }
    };
    let frames = std::mem::take(&mut rec.frames);
    let done: Vec<Result<Frame, Reject>> = frames
        .into_par_iter()
        .zip(kinds)
        .enumerate()
        .map(|(t, (f, kind))| {
            let keep = !transforming
                && matches!(
                    (kind, codec),
                    (Some(EncodedKind::Png), Codec::Png)
                        | (Some(EncodedKind::Jpeg), Codec::Jpeg { quality: 0 })
                        | (None, Codec::Raw)
                );
            let fail = |reason: String| reject(frame_name(&rec, t), reason);
            if keep {
                match (crcs, &f) {
                    (Some(crcs), _) => {
                        let got = frame_crc32c(&f);
                        if got != crcs[t] {
                            return Err(fail(format!(
                                "frame bytes changed after encoding (crc32c {got:08x}, encoded as {:08x})",
                                crcs[t]
                            )));
                        }
                    }
                    (None, Frame::Encoded(bytes)) => {
                        codec::verify_decodes(bytes).map_err(|e| fail(e.to_string()))?;
                    }
                    // Raw pixels kept as raw: pass 1 checked their length, there is nothing to decode.
                    (None, Frame::Rgb8 { .. }) => {}
                }
                return Ok(f);
            }
            let img = match &f {
                Frame::Encoded(bytes) => codec::decode_rgb8(bytes),
                Frame::Rgb8 {
                    width,
                    height,
                    data,
                } => codec::raw_rgb8(data, *width, *height),
            }
            .map_err(|e| fail(e.to_string()))?;
            drop(f);
            encode(transform(img, opts), codec).map_err(fail)
        })
        .collect();
    let mut out = Vec::with_capacity(done.len());
    for f in done {
        out.push(f?);
    }
    rec.frames = out;
    Ok(Processed {
        record: rec,
        codec,
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_offsets_follow_python_round() {
        // int(round((240 - 128) / 2)) = 56; round(0.5) = 0, round(1.5) = 2, round(2.5) = 2 (half to even).
        assert_eq!(crop_offset(240, 128), 56);
        assert_eq!(crop_offset(3, 2), 0);
        assert_eq!(crop_offset(5, 2), 2);
        assert_eq!(crop_offset(7, 2), 2);
        assert_eq!(crop_offset(9, 2), 4);
    }

    #[test]
    fn escaping_names_are_recognised() {
        assert!(escapes("../x"));
        assert!(escapes("a/../../x"));
        assert!(escapes("/etc/passwd"));
        assert!(!escapes("metaworld_dataset/a..b/corner/000"));
    }
}
