//! Frame codecs: sniffing, header-only sizing, decoding to RGB8 and encoding PNG/JPEG.
//!
//! Why here: the ingest pipeline verifies and re-encodes frames, and every reader of shards decodes them; both must
//! use the same decoder (the `image` crate) and the same limits, so that a frame that passed ingest verification is
//! guaranteed to decode at training time. Sizes are checked from the header *before* any pixel buffer is allocated,
//! so a header claiming a 10^5-pixel side is refused without allocating gigabytes.

use std::io::Cursor;

use image::codecs::jpeg::JpegEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ImageEncoder, ImageFormat, ImageReader, Limits, RgbImage};

/// Largest accepted image side, in pixels (a header claiming more is refused before decoding).
pub const MAX_SIDE: u32 = 16_384;
/// Largest accepted frame, in pixels (`width * height`).
pub const MAX_PIXELS: u64 = 1 << 26;

/// The encoding of a frame's bytes, from its magic number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EncodedKind {
    /// PNG (`\x89PNG`).
    Png,
    /// JPEG (`\xFF\xD8\xFF`).
    Jpeg,
}

/// Errors of decoding and encoding frames.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// The bytes are neither PNG nor JPEG.
    #[error("not a PNG or JPEG image (first bytes {0})")]
    UnknownFormat(String),
    /// The header claims an absurd size.
    #[error(
        "absurd image size {width}x{height} (at most {MAX_SIDE} per side and {MAX_PIXELS} pixels)"
    )]
    TooLarge {
        /// Claimed width.
        width: u32,
        /// Claimed height.
        height: u32,
    },
    /// The decoder failed (corrupt or truncated data).
    #[error("{kind:?} decode failed: {message}")]
    Decode {
        /// The format being decoded.
        kind: EncodedKind,
        /// The decoder's message.
        message: String,
    },
    /// A raw frame has the wrong length.
    #[error("raw frame has {len} bytes, expected {width}x{height}x3 = {expected}")]
    RawLength {
        /// Actual length.
        len: usize,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Expected length.
        expected: usize,
    },
    /// The encoder failed.
    #[error("encoding {codec} failed: {message}")]
    Encode {
        /// `png` or `jpeg`.
        codec: &'static str,
        /// The encoder's message.
        message: String,
    },
}

/// Sniffs the encoding of frame bytes.
pub fn sniff(bytes: &[u8]) -> Result<EncodedKind, CodecError> {
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        Ok(EncodedKind::Png)
    } else if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Ok(EncodedKind::Jpeg)
    } else {
        Err(CodecError::UnknownFormat(hex::encode(
            &bytes[..bytes.len().min(8)],
        )))
    }
}

/// Refuses zero or absurd frame sizes (more than [`MAX_SIDE`] per side or [`MAX_PIXELS`] pixels).
pub fn check_size(width: u32, height: u32) -> Result<(), CodecError> {
    if width == 0
        || height == 0
        || width > MAX_SIDE
        || height > MAX_SIDE
        || (width as u64 * height as u64) > MAX_PIXELS
    {
        return Err(CodecError::TooLarge { width, height });
    }
    Ok(())
}

fn reader(bytes: &[u8], kind: EncodedKind) -> ImageReader<Cursor<&[u8]>> {
    let mut r = ImageReader::with_format(
        Cursor::new(bytes),
        match kind {
            EncodedKind::Png => ImageFormat::Png,
            EncodedKind::Jpeg => ImageFormat::Jpeg,
        },
    );
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    limits.max_alloc = Some(MAX_PIXELS * 8);
    r.limits(limits);
    r
}

/// `(width, height)` of encoded bytes, from the header only.
pub fn encoded_dimensions(bytes: &[u8]) -> Result<(u32, u32), CodecError> {
    let kind = sniff(bytes)?;
    // The header alone, without the allocation limits, so an absurd size is reported as such (then refused).
    let mut header = reader(bytes, kind);
    header.no_limits();
    let (w, h) = header.into_dimensions().map_err(|e| CodecError::Decode {
        kind,
        message: e.to_string(),
    })?;
    check_size(w, h)?;
    Ok((w, h))
}

/// Decodes a whole JPEG to RGB8 with zune-jpeg in strict mode.
///
/// Why not through `image`: it runs zune-jpeg with strict mode off, where a truncated file ("premature end of
/// buffer"), a damaged Huffman stream or a marker inside the entropy-coded data is logged and the rest of the
/// picture filled with grey, and the decode succeeds. A frame stored like that would verify and train on grey
/// blocks; in strict mode each of these is an error.
fn decode_jpeg_strict(bytes: &[u8], w: u32, h: u32) -> Result<RgbImage, CodecError> {
    use zune_jpeg::zune_core::{
        bytestream::ZCursor, colorspace::ColorSpace, options::DecoderOptions,
    };
    let fail = |message: String| CodecError::Decode {
        kind: EncodedKind::Jpeg,
        message,
    };
    let options = DecoderOptions::default()
        .set_strict_mode(true)
        .set_max_width(MAX_SIDE as usize)
        .set_max_height(MAX_SIDE as usize)
        .jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options);
    let pixels = decoder.decode().map_err(|e| fail(e.to_string()))?;
    let expected = w as usize * h as usize * 3;
    if pixels.len() != expected {
        return Err(fail(format!(
            "decoded {} bytes for a {w}x{h} RGB image ({expected} expected)",
            pixels.len()
        )));
    }
    RgbImage::from_raw(w, h, pixels).ok_or_else(|| fail("pixel buffer has the wrong size".into()))
}

/// Decodes PNG/JPEG bytes to RGB8 (grey, alpha and 16-bit images are converted). A JPEG must decode whole: a
/// truncated or garbled one is an error, not a picture padded with grey ([`decode_jpeg_strict`]).
pub fn decode_rgb8(bytes: &[u8]) -> Result<RgbImage, CodecError> {
    let kind = sniff(bytes)?;
    let (w, h) = encoded_dimensions(bytes)?;
    if kind == EncodedKind::Jpeg {
        return decode_jpeg_strict(bytes, w, h);
    }
    let img = reader(bytes, kind)
        .decode()
        .map_err(|e| CodecError::Decode {
            kind,
            message: e.to_string(),
        })?;
    debug_assert_eq!((img.width(), img.height()), (w, h));
    Ok(match img {
        image::DynamicImage::ImageRgb8(rgb) => rgb,
        other => other.to_rgb8(),
    })
}

/// Checks that PNG/JPEG bytes decode, without keeping the pixels.
///
/// Why not [`decode_rgb8`]: ingest verifies every source frame it stores as it is, and a fresh image per frame
/// (allocated, zeroed, page-faulted and freed: 230 KB for a 320×240 frame) was a measurable share of a
/// passthrough ingest, more with two threads, whose frees unmap pages under each other (measurements:
/// docs/benchmarks.md#history-ingest). A PNG decodes here with the png
/// decoder `image` itself uses, with the same checks (chunk CRCs, the zlib stream and its Adler-32, row filters,
/// the data length), into a buffer each thread keeps. JPEG goes through [`decode_rgb8`], which decodes it whole in
/// strict mode (a truncated or garbled JPEG is an error).
pub fn verify_decodes(bytes: &[u8]) -> Result<(), CodecError> {
    let kind = sniff(bytes)?;
    if kind == EncodedKind::Jpeg {
        return decode_rgb8(bytes).map(drop);
    }
    let fail = |e: png::DecodingError| CodecError::Decode {
        kind,
        message: e.to_string(),
    };
    // Absurd sizes are refused from the header, as decode_rgb8 does; and the decoder's own allocations get the
    // same allowance `image` gives it there (png's default is 64 MiB), so both accept the same files.
    encoded_dimensions(bytes)?;
    let limits = png::Limits {
        bytes: (MAX_PIXELS * 8) as usize,
    };
    let mut reader = png::Decoder::new_with_limits(Cursor::new(bytes), limits)
        .read_info()
        .map_err(fail)?;
    let need = reader
        .output_buffer_size()
        .ok_or_else(|| CodecError::Decode {
            kind,
            message: "image too large for this platform".into(),
        })?;
    thread_local! {
        static PIXELS: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    PIXELS.with_borrow_mut(|buf| {
        if buf.len() < need {
            buf.resize(need, 0);
        }
        reader.next_frame(&mut buf[..need]).map(drop).map_err(fail)
    })
}

/// Wraps raw RGB8 bytes as an image, checking the length.
pub fn raw_rgb8(bytes: &[u8], width: u32, height: u32) -> Result<RgbImage, CodecError> {
    check_size(width, height)?;
    let expected = width as usize * height as usize * 3;
    if bytes.len() != expected {
        return Err(CodecError::RawLength {
            len: bytes.len(),
            width,
            height,
            expected,
        });
    }
    RgbImage::from_raw(width, height, bytes.to_vec()).ok_or(CodecError::RawLength {
        len: bytes.len(),
        width,
        height,
        expected,
    })
}

/// Encodes RGB8 pixels as PNG (fast deflate, adaptive filter: lossless, deterministic).
pub fn encode_png(img: &RgbImage) -> Result<Vec<u8>, CodecError> {
    let mut out = Vec::with_capacity(img.as_raw().len() / 2);
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive)
        .write_image(
            img.as_raw(),
            img.width(),
            img.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| CodecError::Encode {
            codec: "png",
            message: e.to_string(),
        })?;
    Ok(out)
}

/// Encodes RGB8 pixels as baseline JPEG at `quality` (1..=100).
pub fn encode_jpeg(img: &RgbImage, quality: u8) -> Result<Vec<u8>, CodecError> {
    let mut out = Vec::with_capacity(img.as_raw().len() / 8);
    JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100))
        .write_image(
            img.as_raw(),
            img.width(),
            img.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| CodecError::Encode {
            codec: "jpeg",
            message: e.to_string(),
        })?;
    Ok(out)
}
