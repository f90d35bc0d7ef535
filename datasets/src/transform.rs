//! Clip preprocessing: the one function that turns stored frames into model input, for training, evaluation and
//! sampling alike.
//!
//! Why one function: AVDC preprocesses in three places (the training datasets, the inference code in
//! `train_*.py`, and the evaluation scripts) with slightly different transform stacks, and its Meta-World
//! inference crop (CenterCrop 128) only matches the non-augmented training crop by coincidence
//! (`docs/reference.md#transforms`). Here a [`Preprocess`] preset describes the whole stack once, and
//! [`Preprocess::geometry`] decides the crop window of a clip; training asks for a random window
//! ([`CropChoice::Random`]), evaluation and sampling for the centred one ([`CropChoice::Center`]), and both then
//! run the same per-frame code ([`ClipGeometry::frame_to_chw`]).
//!
//! The stack, in order (every step optional):
//! 1. `input_size`: resize the stored frame to this size first (PIL bilinear), when it differs;
//! 2. `center_crop`: the centred window of this size (torchvision/torchvideotransforms `CenterCrop`: offset
//!    `round((in − out)/2)` with Python's round-half-to-even);
//! 3. `random_crop`: a window of this size inside the previous one, offset `x ∈ [0, w − cw]`, `y ∈ [0, h − ch]`
//!    (inclusive, like `random.randint`), drawn **once per clip** and shared by all its frames; the centred
//!    window when not training;
//! 4. `resize`: PIL's antialiased bilinear resize to this size ([`resample`]), when it differs;
//! 5. to `f32` in `[0, 1]` as `v / 255` (channel-major `[3, H, W]`, like `ToTensor` / `ClipToTensor`).
//!
//! Crops compose into one window of the (possibly resized) input, so cropping never copies pixels.

pub mod resample;

use std::mem::MaybeUninit;

use rand_chacha::rand_core::RngCore;
use serde::{Deserialize, Serialize};

use crate::sampler::uniform_below;
pub use resample::RgbView;
use resample::{ResizeScratch, resize_into};

/// Errors of preprocessing.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TransformError {
    /// A crop is larger than the image it is taken from.
    #[error("{step} {crop_w}x{crop_h} does not fit in a {in_w}x{in_h} image")]
    CropTooLarge {
        /// `center_crop` or `random_crop`.
        step: &'static str,
        /// Crop width.
        crop_w: u32,
        /// Crop height.
        crop_h: u32,
        /// Image width.
        in_w: u32,
        /// Image height.
        in_h: u32,
    },
    /// A configured size has a zero side.
    #[error("preprocess `{step}`: size {width}x{height} has a zero side")]
    ZeroSize {
        /// The step.
        step: &'static str,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// A frame does not have the size the clip geometry was built for, or its buffer has the wrong length.
    #[error("frame is {width}x{height} with {len} bytes, expected {exp_w}x{exp_h} RGB8 ({} bytes)", exp_w * exp_h * 3)]
    FrameSize {
        /// Frame width.
        width: usize,
        /// Frame height.
        height: usize,
        /// Buffer length.
        len: usize,
        /// Expected width.
        exp_w: usize,
        /// Expected height.
        exp_h: usize,
    },
    /// An output buffer has the wrong length.
    #[error("output buffer holds {len} values, expected {expected}")]
    OutputSize {
        /// Buffer length.
        len: usize,
        /// Expected length.
        expected: usize,
    },
}

/// A width × height pair. Serialised as `{"width": W, "height": H}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Size {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl Size {
    /// `Size { width, height }`.
    pub const fn new(width: u32, height: u32) -> Size {
        Size { width, height }
    }

    /// `width * height`.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

impl std::fmt::Display for Size {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}x{}", self.width, self.height)
    }
}

/// The preprocessing preset of a dataset (steps in the order of the module docs; `None` skips a step).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Preprocess {
    /// Resize every stored frame to this size first (inference's `Resize((240, 320))` for Meta-World).
    #[serde(default)]
    pub input_size: Option<Size>,
    /// Centred crop.
    #[serde(default)]
    pub center_crop: Option<Size>,
    /// Clip-consistent random crop (centred when not training).
    #[serde(default)]
    pub random_crop: Option<Size>,
    /// Final PIL-bilinear resize.
    #[serde(default)]
    pub resize: Option<Size>,
}

/// How [`Preprocess::geometry`] places the random crop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CropChoice {
    /// The centred window (evaluation, sampling, and presets without a random crop).
    Center,
    /// This offset `(x, y)` inside the centre-cropped image (each clamped to the allowed range).
    Offset(u32, u32),
}

impl Preprocess {
    /// Whether training draws a crop offset (a `random_crop` is configured).
    pub fn is_random(&self) -> bool {
        self.random_crop.is_some()
    }

    /// The window and sizes for clips whose stored frames are `width × height`.
    pub fn geometry(
        &self,
        width: u32,
        height: u32,
        choice: CropChoice,
    ) -> Result<ClipGeometry, TransformError> {
        for (step, s) in [
            ("input_size", self.input_size),
            ("center_crop", self.center_crop),
            ("random_crop", self.random_crop),
            ("resize", self.resize),
        ] {
            if let Some(s) = s.filter(|s| s.width == 0 || s.height == 0) {
                return Err(TransformError::ZeroSize {
                    step,
                    width: s.width,
                    height: s.height,
                });
            }
        }
        if width == 0 || height == 0 {
            return Err(TransformError::ZeroSize {
                step: "frame",
                width,
                height,
            });
        }
        let stored = Size::new(width, height);
        let input = self.input_size.unwrap_or(stored);
        let (mut x, mut y, mut w, mut h) = (0u32, 0u32, input.width, input.height);
        if let Some(c) = self.center_crop {
            check_fit("center_crop", c, w, h)?;
            x += round_half_even_half(w - c.width);
            y += round_half_even_half(h - c.height);
            (w, h) = (c.width, c.height);
        }
        if let Some(r) = self.random_crop {
            check_fit("random_crop", r, w, h)?;
            let (dx, dy) = match choice {
                CropChoice::Center => (
                    round_half_even_half(w - r.width),
                    round_half_even_half(h - r.height),
                ),
                CropChoice::Offset(ox, oy) => (ox.min(w - r.width), oy.min(h - r.height)),
            };
            x += dx;
            y += dy;
            (w, h) = (r.width, r.height);
        }
        let output = self.resize.unwrap_or(Size::new(w, h));
        Ok(ClipGeometry {
            stored,
            input,
            window: (x, y, Size::new(w, h)),
            output,
        })
    }

    /// Draws the random crop offset of one clip from `rng` (x first, then y, each with
    /// [`uniform_below`]; no draw without a `random_crop`) and returns its geometry.
    pub fn draw_geometry(
        &self,
        width: u32,
        height: u32,
        rng: &mut impl RngCore,
    ) -> Result<ClipGeometry, TransformError> {
        let Some(r) = self.random_crop else {
            return self.geometry(width, height, CropChoice::Center);
        };
        // The range of the offset is the size left by the earlier steps.
        let base = self.geometry(width, height, CropChoice::Center)?;
        let before = self.center_crop.unwrap_or(base.input);
        let ox = uniform_below(rng, u64::from(before.width - r.width) + 1) as u32;
        let oy = uniform_below(rng, u64::from(before.height - r.height) + 1) as u32;
        self.geometry(width, height, CropChoice::Offset(ox, oy))
    }
}

fn check_fit(step: &'static str, crop: Size, in_w: u32, in_h: u32) -> Result<(), TransformError> {
    if crop.width > in_w || crop.height > in_h {
        return Err(TransformError::CropTooLarge {
            step,
            crop_w: crop.width,
            crop_h: crop.height,
            in_w,
            in_h,
        });
    }
    Ok(())
}

/// Python's `int(round(d / 2))` for a non-negative integer `d` (round half to even: 1 → 0, 3 → 2, 5 → 2).
fn round_half_even_half(d: u32) -> u32 {
    let k = d / 2;
    if d % 2 == 1 && k % 2 == 1 { k + 1 } else { k }
}

/// Where one clip's pixels come from and what size they end up: the result of [`Preprocess::geometry`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClipGeometry {
    /// Size of the stored frames.
    pub stored: Size,
    /// Size after the `input_size` resize (= `stored` without one).
    pub input: Size,
    /// The crop window `(x, y, size)` inside the `input`-sized image.
    pub window: (u32, u32, Size),
    /// Size of the result.
    pub output: Size,
}

/// Per-thread buffers for [`ClipGeometry::frame_to_chw`] and [`ClipGeometry::frame_to_rgb8`].
#[derive(Debug, Default)]
pub struct Scratch {
    input: Vec<u8>,
    input_rs: ResizeScratch,
    output: Vec<u8>,
    output_rs: ResizeScratch,
}

/// `v / 255` as `f32` for every byte, exactly torchvision's `ToTensor` (`tensor.float().div(255)`).
static TO_UNIT: [f32; 256] = {
    let mut t = [0f32; 256];
    let mut i = 0;
    while i < 256 {
        t[i] = i as f32 / 255.0;
        i += 1;
    }
    t
};

impl ClipGeometry {
    /// Values of one output frame (`3 * output.width * output.height`).
    pub fn frame_len(&self) -> usize {
        3 * self.output.pixels()
    }

    /// Runs steps 1–4 on one frame and hands the resulting RGB8 view to `f`.
    fn with_output<R>(
        &self,
        frame: RgbView<'_>,
        scratch: &mut Scratch,
        f: impl FnOnce(RgbView<'_>) -> R,
    ) -> Result<R, TransformError> {
        let (sw, sh) = (self.stored.width as usize, self.stored.height as usize);
        if frame.width != sw
            || frame.height != sh
            || frame.data.len() < frame.stride * (sh - 1) + sw * 3
        {
            return Err(TransformError::FrameSize {
                width: frame.width,
                height: frame.height,
                len: frame.data.len(),
                exp_w: sw,
                exp_h: sh,
            });
        }
        let Scratch {
            input,
            input_rs,
            output,
            output_rs,
        } = scratch;
        let (iw, ih) = (self.input.width as usize, self.input.height as usize);
        let full = if (iw, ih) != (sw, sh) {
            resize_into(frame, iw, ih, input_rs, input);
            RgbView {
                data: input,
                width: iw,
                height: ih,
                stride: iw * 3,
            }
        } else {
            frame
        };
        let (x, y, wsize) = self.window;
        let win = full
            .window(
                x as usize,
                y as usize,
                wsize.width as usize,
                wsize.height as usize,
            )
            .ok_or(TransformError::CropTooLarge {
                step: "window",
                crop_w: wsize.width,
                crop_h: wsize.height,
                in_w: self.input.width,
                in_h: self.input.height,
            })?;
        let (ow, oh) = (self.output.width as usize, self.output.height as usize);
        if (ow, oh) != (win.width, win.height) {
            resize_into(win, ow, oh, output_rs, output);
            Ok(f(RgbView {
                data: output,
                width: ow,
                height: oh,
                stride: ow * 3,
            }))
        } else {
            Ok(f(win))
        }
    }

    /// Preprocesses one frame into `out` (`[3, H, W]` channel-major `f32` in `[0, 1]`, [`Self::frame_len`]
    /// values).
    pub fn frame_to_chw(
        &self,
        frame: RgbView<'_>,
        out: &mut [f32],
        scratch: &mut Scratch,
    ) -> Result<(), TransformError> {
        // SAFETY: `MaybeUninit<f32>` has the layout of `f32`, and `frame_to_chw_uninit` only ever stores
        // initialised values through the slice, so `out` stays fully initialised.
        let out = unsafe { &mut *(out as *mut [f32] as *mut [MaybeUninit<f32>]) };
        self.frame_to_chw_uninit(frame, out, scratch)
    }

    /// [`Self::frame_to_chw`] into possibly uninitialised memory (the loader's batch buffers, which are never
    /// zeroed first). On `Ok`, **every** element of `out` has been written.
    pub fn frame_to_chw_uninit(
        &self,
        frame: RgbView<'_>,
        out: &mut [MaybeUninit<f32>],
        scratch: &mut Scratch,
    ) -> Result<(), TransformError> {
        if out.len() != self.frame_len() {
            return Err(TransformError::OutputSize {
                len: out.len(),
                expected: self.frame_len(),
            });
        }
        self.with_output(frame, scratch, |v| rgb8_to_chw_uninit(v, out))?
    }

    /// Preprocesses one frame to packed RGB8 (steps 1–4 only: what [`Self::frame_to_chw`] would scale to
    /// `[0, 1]`), for writing images.
    pub fn frame_to_rgb8(
        &self,
        frame: RgbView<'_>,
        scratch: &mut Scratch,
    ) -> Result<Vec<u8>, TransformError> {
        self.with_output(frame, scratch, |v| {
            let mut out = Vec::with_capacity(v.width * v.height * 3);
            for y in 0..v.height {
                out.extend_from_slice(v.row(y));
            }
            out
        })
    }
}

/// Step 5 alone: RGB8 pixels to `[3, H, W]` channel-major `v / 255` into possibly uninitialised `out`
/// (`3 · width · height` values). On `Ok`, every element of `out` has been written.
pub fn rgb8_to_chw_uninit(
    v: RgbView<'_>,
    out: &mut [MaybeUninit<f32>],
) -> Result<(), TransformError> {
    let plane = v.width * v.height;
    if 3 * plane != out.len() {
        return Err(TransformError::OutputSize {
            len: out.len(),
            expected: 3 * plane,
        });
    }
    let (r, rest) = out.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    // Rows 0..height, columns 0..width of three planes of width*height: every element once.
    for y in 0..v.height {
        let row = v.row(y);
        let o = y * v.width;
        let (r, g, b) = (
            &mut r[o..o + v.width],
            &mut g[o..o + v.width],
            &mut b[o..o + v.width],
        );
        for (((px, r), g), b) in row.chunks_exact(3).zip(r).zip(g).zip(b) {
            r.write(TO_UNIT[px[0] as usize]);
            g.write(TO_UNIT[px[1] as usize]);
            b.write(TO_UNIT[px[2] as usize]);
        }
    }
    Ok(())
}

/// Preprocesses a single image for evaluation or sampling (centred crops): `([3, H, W]` values, output size).
pub fn preprocess_image(
    preset: &Preprocess,
    frame: RgbView<'_>,
) -> Result<(Vec<f32>, Size), TransformError> {
    let geom = preset.geometry(frame.width as u32, frame.height as u32, CropChoice::Center)?;
    let mut out = vec![0f32; geom.frame_len()];
    geom.frame_to_chw(frame, &mut out, &mut Scratch::default())?;
    Ok((out, geom.output))
}
