//! Videos as pictures: a PNG strip (frames side by side) and an animated GIF, enlarged with nearest-neighbour
//! scaling so a 32×32 or 48×64 clip is visible.

use std::path::Path;

use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, Rgb, RgbImage, RgbaImage};

/// A clip of `frames` RGB frames, each `height × width`, values in [0, 1] (clipped when written).
#[derive(Debug, Clone, PartialEq)]
pub struct Video {
    /// Frame height.
    pub height: usize,
    /// Frame width.
    pub width: usize,
    /// One `[3, H, W]` channel-first f32 buffer per frame.
    pub frames: Vec<Vec<f32>>,
}

impl Video {
    /// Builds a video from the model's layout `[3F, H, W]` (frame-major: channel = 3f + c).
    pub fn from_frame_major(data: &[f32], frames: usize, height: usize, width: usize) -> Video {
        let n = 3 * height * width;
        Video {
            height,
            width,
            frames: (0..frames)
                .map(|f| data[f * n..(f + 1) * n].to_vec())
                .collect(),
        }
    }

    /// Frame `f` as an image enlarged `scale` times.
    pub fn frame_image(&self, f: usize, scale: u32) -> RgbImage {
        let (h, w) = (self.height, self.width);
        let data = &self.frames[f];
        let scale = scale.max(1);
        RgbImage::from_fn(w as u32 * scale, h as u32 * scale, |x, y| {
            let (xs, ys) = ((x / scale) as usize, (y / scale) as usize);
            let px =
                |c: usize| (data[c * h * w + ys * w + xs].clamp(0.0, 1.0) * 255.0).round() as u8;
            Rgb([px(0), px(1), px(2)])
        })
    }
}

/// Writes the frames of each video side by side, one video per row, as a PNG (atomically).
pub fn write_strip(path: &Path, rows: &[&Video], scale: u32) -> std::io::Result<()> {
    let scale = scale.max(1);
    let cols = rows
        .iter()
        .map(|v| v.frames.len())
        .max()
        .unwrap_or(0)
        .max(1);
    let (h, w) = rows.first().map(|v| (v.height, v.width)).unwrap_or((1, 1));
    let gap = 2;
    let fw = w as u32 * scale;
    let fh = h as u32 * scale;
    let mut img = RgbImage::from_pixel(
        cols as u32 * (fw + gap) - gap,
        (rows.len().max(1) as u32) * (fh + gap) - gap,
        Rgb([255, 255, 255]),
    );
    for (r, v) in rows.iter().enumerate() {
        for f in 0..v.frames.len() {
            let fi = v.frame_image(f, scale);
            image::imageops::overlay(
                &mut img,
                &fi,
                (f as u32 * (fw + gap)) as i64,
                (r as u32 * (fh + gap)) as i64,
            );
        }
    }
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(std::io::Error::other)?;
    write_bytes_atomic(path, &bytes)
}

/// Writes an animated, looping GIF of the video (atomically), `delay_ms` per frame.
pub fn write_gif(path: &Path, video: &Video, scale: u32, delay_ms: u32) -> std::io::Result<()> {
    let mut bytes = Vec::new();
    {
        let mut enc = GifEncoder::new_with_speed(&mut bytes, 10);
        enc.set_repeat(Repeat::Infinite)
            .map_err(std::io::Error::other)?;
        for f in 0..video.frames.len() {
            let rgb = video.frame_image(f, scale);
            let rgba: RgbaImage = image::DynamicImage::ImageRgb8(rgb).to_rgba8();
            let frame = Frame::from_parts(rgba, 0, 0, Delay::from_numer_denom_ms(delay_ms, 1));
            enc.encode_frame(frame).map_err(std::io::Error::other)?;
        }
    }
    write_bytes_atomic(path, &bytes)
}

fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    avdc_checkpoints::atomic::write_atomic(path, bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strip_and_gif_round_trip_pixels() {
        // Two frames of 2x3: frame f has red = f, green = 0.5, blue = 1.
        let (h, w) = (2, 3);
        let mut data = Vec::new();
        for f in 0..2 {
            data.extend(std::iter::repeat_n(f as f32, h * w));
            data.extend(std::iter::repeat_n(0.5, h * w));
            data.extend(std::iter::repeat_n(1.0, h * w));
        }
        let v = Video::from_frame_major(&data, 2, h, w);
        let dir = tempfile::tempdir().unwrap();
        let strip = dir.path().join("s.png");
        write_strip(&strip, &[&v, &v], 2).unwrap();
        let img = image::open(&strip).unwrap().to_rgb8();
        assert_eq!((img.width(), img.height()), (2 * 6 + 2, 2 * 4 + 2));
        assert_eq!(img.get_pixel(0, 0).0, [0, 128, 255]);
        assert_eq!(img.get_pixel(8, 0).0, [255, 128, 255]);
        let gif = dir.path().join("v.gif");
        write_gif(&gif, &v, 1, 100).unwrap();
        let decoded = image::open(&gif).unwrap().to_rgb8();
        assert_eq!((decoded.width(), decoded.height()), (3, 2));
    }
}
