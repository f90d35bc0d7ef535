//! PIL's antialiased bilinear resize (`Image.resize(size, Image.BILINEAR)`), re-stated for RGB8.
//!
//! Why PIL's algorithm and not the `image` crate's: AVDC resizes with torchvision/torchvideotransforms on PIL
//! images (Bridge `Resize((48, 64))`, iTHOR `Resize((64, 64))`), and a model trained on PIL's pixels sees slightly
//! different pixels from any other resampler. This follows Pillow's `libImaging/Resample.c`
//! (`precompute_coeffs`, `normalize_coeffs_8bpc`, `ImagingResampleHorizontal_8bpc` / `Vertical_8bpc`):
//!
//! - separable: a horizontal pass (skipped when the width is unchanged) into an 8-bit intermediate, then a vertical
//!   pass (skipped when the height is unchanged);
//! - triangle filter `f(x) = max(0, 1 − |x|)` with support 1, widened by `scale = in/out` when downscaling
//!   (`filterscale = max(scale, 1)`, support `= filterscale`): this is the antialiasing;
//! - output pixel `o` is centred at `c = (o + 0.5)·scale`, taps `x ∈ [⌊c − support + 0.5⌋, ⌊c + support + 0.5⌋)`
//!   clipped to the image, weights `f((x − c + 0.5)/filterscale)` normalised to sum 1 in `f64`;
//! - weights are then rounded to fixed point with 22 fraction bits (`PRECISION_BITS = 32 − 8 − 2`), each pass
//!   accumulates `2^21 + Σ pixel·weight` in `i32` and keeps `clamp(acc >> 22, 0, 255)`.
//!
//! Doing the same integer arithmetic makes the output bit-identical to Pillow's, not merely close. One caveat:
//! Pillow 13 (python-pillow/Pillow#9549, 2026) runs the vertical pass first when the height shrinks much more
//! than the width; that changes some pixels by ±1. We keep the horizontal-first order of Pillow ≤ 12, which is
//! what AVDC's checkpoints were trained with (tested against both in `tests/transform.rs`).

/// Fraction bits of the fixed-point weights (Pillow's `PRECISION_BITS`).
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Precomputed taps of one 1-D resampling from `in_size` to `out_size` samples.
#[derive(Debug, Clone)]
pub(crate) struct Coeffs {
    in_size: usize,
    out_size: usize,
    /// Taps per output sample (the stride of `weights`).
    ksize: usize,
    /// `(first input sample, number of taps)` per output sample.
    bounds: Vec<(usize, usize)>,
    /// Fixed-point weights, `ksize` per output sample (unused tail entries are 0).
    weights: Vec<i32>,
}

impl Coeffs {
    /// Pillow's `precompute_coeffs` for the box `[0, in_size)` with the bilinear filter, then
    /// `normalize_coeffs_8bpc`.
    pub(crate) fn new(in_size: usize, out_size: usize) -> Coeffs {
        let scale = in_size as f64 / out_size as f64;
        let filterscale = scale.max(1.0);
        let support = filterscale; // bilinear support 1.0, times filterscale
        let ksize = support.ceil() as usize * 2 + 1;
        let ss = 1.0 / filterscale;
        let mut bounds = Vec::with_capacity(out_size);
        let mut weights = vec![0i32; out_size * ksize];
        let mut pre = vec![0f64; ksize];
        for xx in 0..out_size {
            let center = (xx as f64 + 0.5) * scale;
            // C's `(int)` truncates toward zero; negative values are clamped to 0 right after, so this agrees.
            let xmin = ((center - support + 0.5) as i64).max(0) as usize;
            let xmax = ((center + support + 0.5) as i64).min(in_size as i64) as usize;
            let n = xmax.saturating_sub(xmin).min(ksize);
            let mut ww = 0.0f64;
            for (x, w) in pre.iter_mut().enumerate().take(n) {
                let t = ((x + xmin) as f64 - center + 0.5) * ss;
                *w = triangle(t);
                ww += *w;
            }
            let k = &mut weights[xx * ksize..xx * ksize + ksize];
            for x in 0..n {
                let w = if ww != 0.0 { pre[x] / ww } else { pre[x] };
                let scaled = w * f64::from(1u32 << PRECISION_BITS);
                k[x] = if w < 0.0 {
                    (-0.5 + scaled) as i32
                } else {
                    (0.5 + scaled) as i32
                };
            }
            bounds.push((xmin, n));
        }
        Coeffs {
            in_size,
            out_size,
            ksize,
            bounds,
            weights,
        }
    }

    /// Whether these taps were built for `in_size → out_size`.
    pub(crate) fn is_for(&self, in_size: usize, out_size: usize) -> bool {
        self.in_size == in_size && self.out_size == out_size
    }

    /// The input range `[first, end)` that output samples `[lo, hi)` read.
    fn input_span(&self, lo: usize, hi: usize) -> (usize, usize) {
        let first = self.bounds[lo].0;
        let end = self.bounds[lo..hi]
            .iter()
            .map(|&(x, n)| x + n)
            .max()
            .unwrap_or(first);
        (first, end)
    }
}

/// Pillow's `bilinear_filter`: the triangle `max(0, 1 − |x|)`.
fn triangle(x: f64) -> f64 {
    let x = x.abs();
    if x < 1.0 { 1.0 - x } else { 0.0 }
}

/// Pillow's `clip8`: the accumulator shifted back to 8 bits and clamped.
#[inline]
fn clip8(acc: i32) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// A borrowed RGB8 image, possibly a window of a larger one (`stride` bytes per row).
#[derive(Debug, Clone, Copy)]
pub struct RgbView<'a> {
    /// Pixels; row `y` starts at `y * stride`.
    pub data: &'a [u8],
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Bytes from one row to the next (≥ `3 * width`).
    pub stride: usize,
}

impl<'a> RgbView<'a> {
    /// A whole, tightly packed image; `None` when `data` is not `width * height * 3` bytes.
    pub fn packed(data: &'a [u8], width: usize, height: usize) -> Option<RgbView<'a>> {
        (data.len() == width * height * 3).then_some(RgbView {
            data,
            width,
            height,
            stride: width * 3,
        })
    }

    /// The whole of a decoded image: an `RgbImage` always holds exactly `width · height · 3` bytes,
    /// so unlike [`RgbView::packed`] this cannot fail.
    pub fn of_image(img: &'a image::RgbImage) -> RgbView<'a> {
        let (width, height) = (img.width() as usize, img.height() as usize);
        RgbView {
            data: img.as_raw(),
            width,
            height,
            stride: width * 3,
        }
    }

    /// The window `[x, x + w) × [y, y + h)`; `None` when it does not fit.
    pub fn window(&self, x: usize, y: usize, w: usize, h: usize) -> Option<RgbView<'a>> {
        if x + w > self.width || y + h > self.height || w == 0 || h == 0 {
            return None;
        }
        let start = y * self.stride + x * 3;
        let end = (y + h - 1) * self.stride + (x + w) * 3;
        Some(RgbView {
            data: &self.data[start..end],
            width: w,
            height: h,
            stride: self.stride,
        })
    }

    /// Row `y` (`3 * width` bytes).
    #[inline]
    pub fn row(&self, y: usize) -> &'a [u8] {
        let start = y * self.stride;
        &self.data[start..start + self.width * 3]
    }
}

/// Reusable buffers and taps for [`resize_into`] (one per worker thread).
#[derive(Debug, Default)]
pub(crate) struct ResizeScratch {
    horizontal: Option<Coeffs>,
    vertical: Option<Coeffs>,
    tmp: Vec<u8>,
}

fn cached(slot: &mut Option<Coeffs>, in_size: usize, out_size: usize) -> &Coeffs {
    if !slot.as_ref().is_some_and(|c| c.is_for(in_size, out_size)) {
        *slot = Some(Coeffs::new(in_size, out_size));
    }
    slot.get_or_insert_with(|| Coeffs::new(in_size, out_size))
}

/// Resizes `src` to `out_w × out_h` exactly as Pillow's `resize(BILINEAR)` does, writing a packed RGB8 image
/// into `out` (resized to `out_w * out_h * 3` bytes).
pub(crate) fn resize_into(
    src: RgbView<'_>,
    out_w: usize,
    out_h: usize,
    scratch: &mut ResizeScratch,
    out: &mut Vec<u8>,
) {
    out.clear();
    out.resize(out_w * out_h * 3, 0);
    let need_h = out_w != src.width;
    let need_v = out_h != src.height;
    let ResizeScratch {
        horizontal,
        vertical,
        tmp,
    } = scratch;
    match (need_h, need_v) {
        (false, false) => {
            for y in 0..src.height {
                out[y * out_w * 3..(y + 1) * out_w * 3].copy_from_slice(src.row(y));
            }
        }
        (true, false) => {
            let hk = cached(horizontal, src.width, out_w);
            horizontal_pass(src, 0, src.height, hk, out);
        }
        (false, true) => {
            let vk = cached(vertical, src.height, out_h);
            vertical_pass(src, 0, vk, out);
        }
        (true, true) => {
            // As Pillow: the horizontal pass only runs over the rows the vertical pass will read.
            let vk = cached(vertical, src.height, out_h).clone();
            let (y0, y1) = vk.input_span(0, out_h);
            let hk = cached(horizontal, src.width, out_w);
            tmp.clear();
            tmp.resize(out_w * (y1 - y0) * 3, 0);
            horizontal_pass(src, y0, y1, hk, tmp);
            let mid = RgbView {
                data: tmp,
                width: out_w,
                height: y1 - y0,
                stride: out_w * 3,
            };
            vertical_pass(mid, y0, &vk, out);
            *vertical = Some(vk);
        }
    }
}

/// Rows `[y0, y1)` of `src` resampled horizontally into `out` (packed, `hk.out_size` wide).
fn horizontal_pass(src: RgbView<'_>, y0: usize, y1: usize, hk: &Coeffs, out: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above), the only requirement of the `target_feature`.
        unsafe { simd::horizontal_pass_avx2(src, y0, y1, hk, out) };
        return;
    }
    horizontal_pass_scalar(src, y0, y1, hk, out);
}

/// [`horizontal_pass`] in plain Rust (the reference the SIMD version is tested against).
fn horizontal_pass_scalar(src: RgbView<'_>, y0: usize, y1: usize, hk: &Coeffs, out: &mut [u8]) {
    let out_w = hk.out_size;
    let half = 1i32 << (PRECISION_BITS - 1);
    for (row_out, y) in out.chunks_exact_mut(out_w * 3).zip(y0..y1) {
        let row = src.row(y);
        for (xx, px) in row_out.chunks_exact_mut(3).enumerate() {
            let (xmin, n) = hk.bounds[xx];
            let k = &hk.weights[xx * hk.ksize..xx * hk.ksize + n];
            let taps = &row[xmin * 3..(xmin + n) * 3];
            let (mut r, mut g, mut b) = (half, half, half);
            for (p, &w) in taps.chunks_exact(3).zip(k) {
                r += i32::from(p[0]) * w;
                g += i32::from(p[1]) * w;
                b += i32::from(p[2]) * w;
            }
            px[0] = clip8(r);
            px[1] = clip8(g);
            px[2] = clip8(b);
        }
    }
}

/// `src` (whose row 0 is input row `row_offset`) resampled vertically into `out` (packed).
fn vertical_pass(src: RgbView<'_>, row_offset: usize, vk: &Coeffs, out: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above), the only requirement of the `target_feature`.
        unsafe { simd::vertical_pass_avx2(src, row_offset, vk, out) };
        return;
    }
    vertical_pass_scalar(src, row_offset, vk, out);
}

/// [`vertical_pass`] in plain Rust (the reference the SIMD version is tested against).
fn vertical_pass_scalar(src: RgbView<'_>, row_offset: usize, vk: &Coeffs, out: &mut [u8]) {
    let w3 = src.width * 3;
    let mut acc = vec![0i32; w3];
    for (yy, row_out) in out.chunks_exact_mut(w3).enumerate() {
        let (ymin, n) = vk.bounds[yy];
        let k = &vk.weights[yy * vk.ksize..yy * vk.ksize + n];
        let row = |j: usize| src.row(ymin + j - row_offset);
        // The common tap counts get a loop that keeps the sum in a register (one pass over the row); the sums
        // and their order are the same as the generic path's.
        match n {
            2 => vertical_row::<2>([row(0), row(1)], k, row_out),
            3 => vertical_row::<3>([row(0), row(1), row(2)], k, row_out),
            4 => vertical_row::<4>([row(0), row(1), row(2), row(3)], k, row_out),
            5 => vertical_row::<5>([row(0), row(1), row(2), row(3), row(4)], k, row_out),
            6 => vertical_row::<6>([row(0), row(1), row(2), row(3), row(4), row(5)], k, row_out),
            7 => vertical_row::<7>(
                [row(0), row(1), row(2), row(3), row(4), row(5), row(6)],
                k,
                row_out,
            ),
            _ => {
                acc.fill(1i32 << (PRECISION_BITS - 1));
                for (j, &w) in k.iter().enumerate() {
                    for (a, &p) in acc.iter_mut().zip(row(j)) {
                        *a += i32::from(p) * w;
                    }
                }
                for (o, &a) in row_out.iter_mut().zip(&acc) {
                    *o = clip8(a);
                }
            }
        }
    }
}

/// One output row of the vertical pass with `N` taps: `out[x] = clip8(2^21 + Σ_j rows[j][x]·k[j])`.
#[inline]
fn vertical_row<const N: usize>(rows: [&[u8]; N], k: &[i32], out: &mut [u8]) {
    let mut w = [0i32; N];
    w.copy_from_slice(&k[..N]);
    let len = out.len();
    let rows = rows.map(|r| &r[..len]);
    for (x, o) in out.iter_mut().enumerate() {
        let mut a = 1i32 << (PRECISION_BITS - 1);
        for j in 0..N {
            a += i32::from(rows[j][x]) * w[j];
        }
        *o = clip8(a);
    }
}

/// AVX2 versions of the two passes: the same integer sums as the scalar code (`i32` products of `u8` pixels and
/// the fixed-point weights, added in the same order from the same `2^21` start, then `>> 22` and clamped to
/// `0..=255`), only several pixels at a time. Integer addition is exact, so the results are bit-identical.
///
/// Why hand-written: the workspace builds this crate at opt-level 1, where LLVM does not auto-vectorise, and the
/// horizontal pass (interleaved RGB, a variable number of taps) does not auto-vectorise well even at opt-level 3.
#[cfg(target_arch = "x86_64")]
mod simd {
    use std::arch::x86_64::*;

    use super::{Coeffs, PRECISION_BITS, RgbView, clip8};

    /// `clamp(v >> 22, 0, 255)` of 16 lanes (`lo` = lanes 0..8, `hi` = lanes 8..16) as 16 bytes.
    ///
    /// `packs_epi32` saturates to `i16`, `packus_epi16` then to `0..=255`: together exactly the clamp.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn clip16(lo: __m256i, hi: __m256i) -> __m128i {
        let lo = _mm256_srai_epi32::<{ PRECISION_BITS as i32 }>(lo);
        let hi = _mm256_srai_epi32::<{ PRECISION_BITS as i32 }>(hi);
        // In-lane pack: [lo0..3, hi0..3 | lo4..7, hi4..7] as i16; reorder the 64-bit quarters to lo, hi.
        let p = _mm256_packs_epi32(lo, hi);
        let p = _mm256_permute4x64_epi64::<0b11_01_10_00>(p);
        _mm_packus_epi16(_mm256_castsi256_si128(p), _mm256_extracti128_si256::<1>(p))
    }

    /// `out[x] = clip8(2^21 + Σ_j rows[j][x]·k[j])` for every `x` (each row at least `out.len()` long).
    #[target_feature(enable = "avx2")]
    fn taps_rows(rows: &[&[u8]], k: &[i32], out: &mut [u8]) {
        let len = out.len();
        let half = 1i32 << (PRECISION_BITS - 1);
        let mut x = 0;
        while x + 16 <= len {
            let mut lo = _mm256_set1_epi32(half);
            let mut hi = lo;
            for (r, &w) in rows.iter().zip(k) {
                let px = &r[x..x + 16];
                // SAFETY: `px` holds 16 readable bytes; the loads are unaligned.
                let v = unsafe { _mm_loadu_si128(px.as_ptr().cast()) };
                let wv = _mm256_set1_epi32(w);
                lo = _mm256_add_epi32(lo, _mm256_mullo_epi32(_mm256_cvtepu8_epi32(v), wv));
                hi = _mm256_add_epi32(
                    hi,
                    _mm256_mullo_epi32(_mm256_cvtepu8_epi32(_mm_srli_si128::<8>(v)), wv),
                );
            }
            let o = &mut out[x..x + 16];
            // SAFETY: `o` holds 16 writable bytes; the store is unaligned.
            unsafe { _mm_storeu_si128(o.as_mut_ptr().cast(), clip16(lo, hi)) };
            x += 16;
        }
        for (xi, o) in out.iter_mut().enumerate().skip(x) {
            let mut a = half;
            for (r, &w) in rows.iter().zip(k) {
                a += i32::from(r[xi]) * w;
            }
            *o = clip8(a);
        }
    }

    /// The vertical pass of [`super::vertical_pass_scalar`], 16 bytes of a row at a time.
    #[target_feature(enable = "avx2")]
    pub(super) fn vertical_pass_avx2(
        src: RgbView<'_>,
        row_offset: usize,
        vk: &Coeffs,
        out: &mut [u8],
    ) {
        let w3 = src.width * 3;
        let mut rows: Vec<&[u8]> = Vec::with_capacity(vk.ksize);
        for (yy, row_out) in out.chunks_exact_mut(w3).enumerate() {
            let (ymin, n) = vk.bounds[yy];
            let k = &vk.weights[yy * vk.ksize..yy * vk.ksize + n];
            rows.clear();
            rows.extend((0..n).map(|j| src.row(ymin + j - row_offset)));
            taps_rows(&rows, k, row_out);
        }
    }

    /// The horizontal pass of [`super::horizontal_pass_scalar`] as a vertical one: rows `[y0, y1)` are
    /// transposed (pixel columns become contiguous rows of `3·(y1 − y0)` bytes), each output column is then
    /// one [`taps_rows`] over whole transposed rows (16 bytes per instruction instead of one pixel's 3 channels),
    /// and the result is transposed back. Same sums in the same order, so the same bytes.
    #[target_feature(enable = "avx2")]
    pub(super) fn horizontal_pass_avx2(
        src: RgbView<'_>,
        y0: usize,
        y1: usize,
        hk: &Coeffs,
        out: &mut [u8],
    ) {
        let (in_w, out_w) = (src.width, hk.out_size);
        let h3 = 3 * (y1 - y0);
        let mut tsrc = vec![0u8; in_w * h3];
        for (yi, y) in (y0..y1).enumerate() {
            let row = src.row(y);
            // SAFETY: `row` has `3·in_w` bytes and `tsrc` `in_w·h3`; pixel `x` of this row goes to bytes
            // `x·h3 + 3·yi .. + 3` with `3·yi + 3 ≤ h3`, so every access is in bounds. Raw pointers because the
            // bounds checks of three byte stores cost more than the stores at opt-level 1.
            unsafe { transpose_row(row.as_ptr(), in_w, tsrc.as_mut_ptr().add(3 * yi), h3) };
        }
        let mut tout = vec![0u8; out_w * h3];
        let mut rows: Vec<&[u8]> = Vec::with_capacity(hk.ksize);
        for (xx, col) in tout.chunks_exact_mut(h3).enumerate() {
            let (xmin, n) = hk.bounds[xx];
            let k = &hk.weights[xx * hk.ksize..xx * hk.ksize + n];
            rows.clear();
            rows.extend((xmin..xmin + n).map(|x| &tsrc[x * h3..(x + 1) * h3]));
            taps_rows(&rows, k, col);
        }
        let ow3 = 3 * out_w;
        assert!(
            out.len() >= ow3 * (y1 - y0),
            "horizontal pass output too small"
        );
        for (xx, col) in tout.chunks_exact(h3).enumerate() {
            // SAFETY: `col` has `h3 = 3·(y1 − y0)` bytes; pixel `yi` of it goes to `out` bytes
            // `yi·ow3 + 3·xx .. + 3` with `3·xx + 3 ≤ ow3` and `yi < y1 − y0`, inside `out` (asserted above).
            unsafe { transpose_row(col.as_ptr(), y1 - y0, out.as_mut_ptr().add(3 * xx), ow3) };
        }
    }

    /// Copies the `n` RGB pixels at `src` (packed) to `dst`, `dst + stride`, `dst + 2·stride`, …
    ///
    /// # Safety
    /// `src` must be readable for `3n` bytes and `dst + i·stride .. + 3` writable for every `i < n`.
    #[inline]
    unsafe fn transpose_row(src: *const u8, n: usize, dst: *mut u8, stride: usize) {
        let (mut s, mut d) = (src, dst);
        for i in 0..n {
            // SAFETY: by the contract, pixel `i` is readable and its destination writable.
            unsafe {
                *d = *s;
                *d.add(1) = *s.add(1);
                *d.add(2) = *s.add(2);
                s = s.add(3);
                if i + 1 < n {
                    d = d.add(stride);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_sum_to_one_in_fixed_point_within_rounding() {
        for (i, o) in [(128, 48), (128, 64), (48, 64), (320, 128), (7, 3), (3, 7)] {
            let c = Coeffs::new(i, o);
            for xx in 0..o {
                let s: i32 = c.weights[xx * c.ksize..xx * c.ksize + c.bounds[xx].1]
                    .iter()
                    .sum();
                assert!(
                    (s - (1 << PRECISION_BITS)).abs() <= c.ksize as i32,
                    "{i}->{o} sample {xx}: {s}"
                );
            }
        }
    }

    /// The dispatched passes (AVX2 where the CPU has it) against the scalar reference, on windows of a noisy
    /// image (odd strides, the last pixel of the buffer) and on up- and downscales.
    #[test]
    fn dispatched_passes_match_scalar() {
        let (w, h) = (131usize, 97usize);
        let data: Vec<u8> = (0..w * h * 3)
            .map(|i| ((i as u64 * 2_654_435_761) >> 13) as u8)
            .collect();
        let full = RgbView::packed(&data, w, h).unwrap();
        for (x, y, ww, wh) in [(0, 0, w, h), (3, 5, 128, 90), (w - 40, h - 33, 40, 33)] {
            let src = full.window(x, y, ww, wh).unwrap();
            for (ow, oh) in [(64, 48), (17, 9), (200, 150), (ww, 31), (45, wh)] {
                let hk = Coeffs::new(ww, ow);
                let mut a = vec![0u8; ow * wh * 3];
                let mut b = a.clone();
                horizontal_pass(src, 0, wh, &hk, &mut a);
                horizontal_pass_scalar(src, 0, wh, &hk, &mut b);
                assert_eq!(a, b, "horizontal {ww}x{wh} -> {ow} at ({x}, {y})");
                let vk = Coeffs::new(wh, oh);
                let mut a = vec![0u8; ww * oh * 3];
                let mut b = a.clone();
                vertical_pass(src, 0, &vk, &mut a);
                vertical_pass_scalar(src, 0, &vk, &mut b);
                assert_eq!(a, b, "vertical {ww}x{wh} -> {oh} at ({x}, {y})");
            }
        }
    }
}
