//! Winograd's minimal filtering F(m×m, 3×3) for the per-frame 3×3 stride-1 convs with many channels
//! (A. Lavin and S. Gray, "Fast Algorithms for Convolutional Neural Networks", CVPR 2016, section 4).
//!
//! Why: the im2col path does 9 multiply-adds per output pixel and channel pair, and on the Bridge preset
//! (160–1280 channels) those products run at gemm's speed already, so they set the step time. F(m×m, 3×3)
//! computes an m×m output tile from an (m+2)×(m+2) input tile with (m+2)² products per channel pair:
//! 4 per pixel for m = 2 (2.25× fewer), 2.25 for m = 4 (4× fewer). The transforms around the products cost
//! O(channels) per pixel, the products O(channels²), and the transformed kernel costs O(channels²) per call,
//! so the saving pays only with enough channels and tiles per call. [`choose`] keeps the other convs on
//! im2col; among them every conv with fewer than 64 input or output channels, where im2col is faster.
//! Speed: docs/benchmarks.md#history-winograd.
//!
//! Accuracy: both paths round in f32. Against im2col the largest difference, relative to the largest
//! output or gradient, measured in the tests below: about 1e-6 for F(2×2) and up to 1e-5 for F(4×4) (forward,
//! dx and dW, up to 128 channels at 32×32).
//! The Bridge preset's wider convs (160–1280 channels) were not compared element by element; the rounding of
//! a sum over more channels grows as it does on the im2col path.
//!
//! The algorithm, per frame, with `d` an input tile, `g` a 3×3 kernel and the constant matrices
//! `Bᵀ (α×α)`, `G (α×3)`, `Aᵀ (m×α)`, `α = m + 2`:
//!
//! ```text
//! Y_tile[o] = Aᵀ · ( Σ_c  (G g[o,c] Gᵀ) ⊙ (Bᵀ d[c] B) ) · A
//! ```
//!
//! Written per transformed position `ξ` (α² of them) the sum over `c` is a matrix product:
//! `M[ξ] (Co×tiles) = U[ξ] (Co×Ci) · V[ξ] (Ci×tiles)`, so one conv is α² gemms between the transforms.
//! The backward pass is the exact adjoint of the same expression: `dM[ξ] = (A · dY_tile · Aᵀ)[ξ]`,
//! `dU[ξ] = dM[ξ] · V[ξ]ᵀ`, `dW[o,c] = Gᵀ · dU[o,c] · G`; `dx` is the forward of `dY` with the flipped kernel
//! (as in the im2col path).
//!
//! Threads: the tiles are cut into blocks of a fixed size (chosen for the gemms' speed, [`BLOCK_BYTES`]), and
//! each block runs in three phases: the input transforms split by channel, the α² gemms split by `ξ` (each
//! single-threaded), the output transforms split by output channel. Every value is computed by one thread in
//! a fixed order and the blocks do not depend on the thread count, so the results are the same bits at any
//! thread count; `dU` sums the blocks in block order. (Another block size rounds differently.)

use super::{Mat, SharedPtr, SpatialShape, mm_with};
use gemm::Parallelism;

/// One of the F(m×m, 3×3) algorithms: its constant matrices, row-major.
#[derive(Debug)]
pub struct Tiles {
    /// Output tile side.
    pub m: usize,
    /// Input tile side (`m + 2`).
    a: usize,
    /// `Aᵀ`, `m × α`: the output transform.
    at: &'static [f32],
    /// `G`, `α × 3`: the kernel transform.
    g: &'static [f32],
    /// `Bᵀ`, `α × α`: the input transform.
    bt: &'static [f32],
}

/// F(2×2, 3×3), interpolation points 0, 1, −1 and ∞ (Lavin and Gray, section 4.1).
pub static F2: Tiles = Tiles {
    m: 2,
    a: 4,
    #[rustfmt::skip]
    at: &[
        1.0, 1.0, 1.0, 0.0,
        0.0, 1.0, -1.0, -1.0,
    ],
    #[rustfmt::skip]
    g: &[
        1.0, 0.0, 0.0,
        0.5, 0.5, 0.5,
        0.5, -0.5, 0.5,
        0.0, 0.0, 1.0,
    ],
    #[rustfmt::skip]
    bt: &[
        1.0, 0.0, -1.0, 0.0,
        0.0, 1.0, 1.0, 0.0,
        0.0, -1.0, 1.0, 0.0,
        0.0, 1.0, 0.0, -1.0,
    ],
};

/// F(4×4, 3×3), interpolation points 0, ±1, ±2 and ∞ (Lavin and Gray, section 4.2).
pub static F4: Tiles = Tiles {
    m: 4,
    a: 6,
    #[rustfmt::skip]
    at: &[
        1.0, 1.0, 1.0, 1.0, 1.0, 0.0,
        0.0, 1.0, -1.0, 2.0, -2.0, 0.0,
        0.0, 1.0, 1.0, 4.0, 4.0, 0.0,
        0.0, 1.0, -1.0, 8.0, -8.0, 1.0,
    ],
    #[rustfmt::skip]
    g: &[
        1.0 / 4.0, 0.0, 0.0,
        -1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0,
        -1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0,
        1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0,
        1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0,
        0.0, 0.0, 1.0,
    ],
    #[rustfmt::skip]
    bt: &[
        4.0, 0.0, -5.0, 0.0, 1.0, 0.0,
        0.0, -4.0, -4.0, 1.0, 1.0, 0.0,
        0.0, 4.0, -4.0, -1.0, 1.0, 0.0,
        0.0, -2.0, -1.0, 2.0, 1.0, 0.0,
        0.0, 2.0, -1.0, -2.0, 1.0, 0.0,
        0.0, 4.0, 0.0, -5.0, 0.0, 1.0,
    ],
};

/// Fewest input and output channels for which the Winograd path runs. From 64 channels up F(4×4) ran faster
/// than im2col at the tiny preset's shapes; below it ran slower (`conv_kernels` example, one thread, batch 2
/// of 8 frames at 32×32: 32→32 forward 6.4 ms im2col against 8.2 ms F(4×4), 64→32 11.6 against 19.1 ms),
/// so 64 is the bound.
pub const MIN_CHANNELS: usize = 64;

/// Fewest tiles per call for F(4×4) and for F(2×2): the transformed kernel `U` costs `α²·Co·Ci` floats to
/// compute, write and read per call whatever the image size, the products `α²·Co·Ci` per tile, so the saving
/// needs enough tiles to amortise `U` (on the Bridge preset's deepest level, 640 channels at 12×16, batch 1:
/// 72 tiles of F(4×4) ran no faster than im2col, 288 of F(2×2) 1.3× faster; `conv_kernels` example).
const MIN_TILES: [usize; 2] = [256, 128];

/// The algorithm for a conv, or `None` for the im2col path: 3×3, stride 1, at least [`MIN_CHANNELS`] in and
/// out, and enough tiles per call ([`MIN_TILES`]): F(4×4) where it has them, else F(2×2).
pub fn choose(sh: &SpatialShape) -> Option<&'static Tiles> {
    if sh.k != 3 || sh.s != 1 || sh.ci < MIN_CHANNELS || sh.co < MIN_CHANNELS {
        return None;
    }
    let tiles = |m: usize| sh.b * sh.f * sh.h.div_ceil(m) * sh.w.div_ceil(m);
    if tiles(4) >= MIN_TILES[0] {
        Some(&F4)
    } else if tiles(2) >= MIN_TILES[1] {
        Some(&F2)
    } else {
        None
    }
}

/// Target bytes of one block's transformed input or output (`α² · channels · tiles` floats). Larger blocks
/// gave longer, faster gemms: at one thread, 160→160 at 48×64, F(4×4) forward 103 ms with 512 KiB blocks,
/// 62 ms at 4 MiB, 56–60 ms at 16–64 MiB (`conv_kernels` example).
const BLOCK_BYTES: usize = 32 << 20;

/// The tile grid of one conv: `th × tw` tiles per frame, `f` frames.
#[derive(Debug, Clone, Copy)]
struct Grid {
    f: usize,
    h: usize,
    w: usize,
    th: usize,
    tw: usize,
}

impl Grid {
    fn new(sh: &SpatialShape, tf: &Tiles) -> Self {
        Grid {
            f: sh.f,
            h: sh.h,
            w: sh.w,
            th: sh.h.div_ceil(tf.m),
            tw: sh.w.div_ceil(tf.m),
        }
    }
    /// Tiles per batch item.
    fn tiles(&self) -> usize {
        self.f * self.th * self.tw
    }
    /// `(frame, tile row, tile column)` of tile `t`.
    fn tile(&self, t: usize) -> (usize, usize, usize) {
        let per_frame = self.th * self.tw;
        (t / per_frame, (t % per_frame) / self.tw, t % self.tw)
    }
    /// The blocks of tiles `[t0, t1)` of one batch item, for `channels` (the larger side of the conv): about
    /// `bytes` of transformed values each, at least one tile.
    fn blocks(&self, tf: &Tiles, channels: usize, bytes: usize) -> Vec<(usize, usize)> {
        let per_tile = 4 * tf.a * tf.a * channels.max(1);
        let nb = (bytes / per_tile).max(1);
        let total = self.tiles();
        (0..total)
            .step_by(nb.max(1))
            .map(|t0| (t0, (t0 + nb).min(total)))
            .collect()
    }
}

/// `f(i)` for every `i` in `0..count`, on the pool's threads when it has several.
fn for_each_index(count: usize, f: impl Fn(usize) + Sync + Send) {
    use rayon::prelude::*;
    if rayon::current_num_threads() > 1 && count > 1 {
        (0..count).into_par_iter().for_each(f);
    } else {
        (0..count).for_each(f);
    }
}

/// `dst[j] = Σ_i coef[i] · src_i[j]` over the nonzero coefficients, `src_i = src[i·stride..][..dst.len()]`,
/// in one pass over `dst` (the sums in coefficient order).
#[inline]
fn combine(dst: &mut [f32], coef: &[f32], src: &[f32], stride: usize) {
    let n = dst.len();
    let mut c = [0.0f32; 6];
    let mut s: [&[f32]; 6] = [&[]; 6];
    let mut k = 0;
    for (i, &v) in coef.iter().enumerate() {
        if v != 0.0 {
            c[k] = v;
            s[k] = &src[i * stride..][..n];
            k += 1;
        }
    }
    // One loop per term count, each of which vectorises (all slices re-cut to n: no bounds checks).
    let d = &mut dst[..n];
    let t = |i: usize| &s[i][..n];
    match k {
        0 => d.fill(0.0),
        1 => {
            let s0 = t(0);
            for j in 0..n {
                d[j] = c[0] * s0[j];
            }
        }
        2 => {
            let (s0, s1) = (t(0), t(1));
            for j in 0..n {
                d[j] = c[0] * s0[j] + c[1] * s1[j];
            }
        }
        3 => {
            let (s0, s1, s2) = (t(0), t(1), t(2));
            for j in 0..n {
                d[j] = c[0] * s0[j] + c[1] * s1[j] + c[2] * s2[j];
            }
        }
        4 => {
            let (s0, s1, s2, s3) = (t(0), t(1), t(2), t(3));
            for j in 0..n {
                d[j] = c[0] * s0[j] + c[1] * s1[j] + c[2] * s2[j] + c[3] * s3[j];
            }
        }
        5 => {
            let (s0, s1, s2, s3, s4) = (t(0), t(1), t(2), t(3), t(4));
            for j in 0..n {
                d[j] = c[0] * s0[j] + c[1] * s1[j] + c[2] * s2[j] + c[3] * s3[j] + c[4] * s4[j];
            }
        }
        _ => {
            let (s0, s1, s2, s3, s4, s5) = (t(0), t(1), t(2), t(3), t(4), t(5));
            for j in 0..n {
                d[j] = c[0] * s0[j]
                    + c[1] * s1[j]
                    + c[2] * s2[j]
                    + c[3] * s3[j]
                    + c[4] * s4[j]
                    + c[5] * s5[j];
            }
        }
    }
}

/// Where a transform writes: `β²` planes of `n` floats, `stride` floats apart from `ptr`. A pointer rather
/// than a slice because the tasks of one transform write interleaved planes of one buffer (channel `c`'s
/// rows of every plane), and a `&mut` view of the whole buffer in each task would alias.
#[derive(Clone, Copy)]
struct Planes {
    ptr: *mut f32,
    stride: usize,
}

impl Planes {
    /// The planes of a buffer of one's own, `stride` apart.
    fn of(buf: &mut [f32], stride: usize) -> Self {
        Planes {
            ptr: buf.as_mut_ptr(),
            stride,
        }
    }
}

/// The 2-D transform `out[r·β + s] = Σ_{i,j} L[r][i] · inp[i·γ + j] · L[s][j]` (`L` is `β × γ`, row-major)
/// of `n` tiles at once: `inp` holds `γ²` planes of `n` values `in_stride` floats apart, `out` gets `β²`
/// planes; `tmp` has room for `β·γ·n`.
///
/// # Safety
/// `out` addresses `β²` planes of `n` valid floats that nobody else reads or writes meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn transform2d(
    l: &[f32],
    (beta, gamma): (usize, usize),
    inp: &[f32],
    in_stride: usize,
    n: usize,
    tmp: &mut [f32],
    out: Planes,
) {
    // tmp[r][j] = Σ_i L[r][i] · inp[i][j]  (planes of n values)
    for r in 0..beta {
        for j in 0..gamma {
            let dst = &mut tmp[(r * gamma + j) * n..][..n];
            combine(
                dst,
                &l[r * gamma..][..gamma],
                &inp[j * in_stride..],
                gamma * in_stride,
            );
        }
    }
    // out[r][s] = Σ_j L[s][j] · tmp[r][j]
    for r in 0..beta {
        for s in 0..beta {
            // SAFETY: plane r·β + s of `out`, this call's alone (the caller's contract).
            let dst = unsafe {
                std::slice::from_raw_parts_mut(out.ptr.add((r * beta + s) * out.stride), n)
            };
            combine(dst, &l[s * gamma..][..gamma], &tmp[r * gamma * n..], n);
        }
    }
}

/// The tiles `t0..t0+n` as runs within one tile row: `(frame, tile row, first tile column, count, offset
/// in the block)`.
fn segments(
    grid: &Grid,
    (t0, n): (usize, usize),
) -> impl Iterator<Item = (usize, usize, usize, usize, usize)> {
    let mut t = t0;
    std::iter::from_fn(move || {
        if t >= t0 + n {
            return None;
        }
        let (fr, ty, tx) = grid.tile(t);
        let len = (grid.tw - tx).min(t0 + n - t);
        let seg = (fr, ty, tx, len, t - t0);
        t += len;
        Some(seg)
    })
}

/// Gathers the `side × side` patches at `(ty·m − off, tx·m − off)` of tiles `t0..t0+n` of one channel
/// `plane [F, H, W]` into `side²` planes of `n` values (zero outside the frame). `prow` has room for
/// `tw·m + side` floats.
#[allow(clippy::too_many_arguments)]
fn gather(
    grid: &Grid,
    m: usize,
    side: usize,
    off: usize,
    plane: &[f32],
    blk: (usize, usize),
    out: &mut [f32],
    prow: &mut [f32],
) {
    let n = blk.1;
    let prow = &mut prow[..grid.tw * m + side];
    for (fr, ty, tx0, len, j0) in segments(grid, blk) {
        let frame = &plane[fr * grid.h * grid.w..][..grid.h * grid.w];
        for i in 0..side {
            let y = (ty * m + i) as isize - off as isize;
            if y < 0 || y >= grid.h as isize {
                for jj in 0..side {
                    out[(i * side + jj) * n + j0..][..len].fill(0.0);
                }
                continue;
            }
            // prow[p] = row[p − off], zero outside the row.
            let row = &frame[y as usize * grid.w..][..grid.w];
            prow.fill(0.0);
            let avail = (prow.len() - off).min(grid.w);
            prow[off..off + avail].copy_from_slice(&row[..avail]);
            for jj in 0..side {
                let dst = &mut out[(i * side + jj) * n + j0..][..len];
                for (k, d) in dst.iter_mut().enumerate() {
                    *d = prow[(tx0 + k) * m + jj];
                }
            }
        }
    }
}

/// `out[ξ][c][j] = (L · patch · Lᵀ)[ξ]` for the tiles `t0..t0+n` of batch item `src [C, F, H, W]`, where
/// `patch` is channel `c`'s `side × side` patch of tile `j` at offset `off` (zero outside the frame) and `L`
/// is `α × side`; `out` has `α² · channels · n` floats. Split by channel over the pool's threads.
///
/// Two uses: the input transform `V = Bᵀ d B` (`L = Bᵀ`, patches of side α at offset 1) and the adjoint of
/// the output transform `dM = A · dY · Aᵀ` (`L = A`, the m × m output tiles at offset 0).
#[allow(clippy::too_many_arguments)]
fn transform_tiles(
    tf: &Tiles,
    l: &[f32],
    (side, off): (usize, usize),
    grid: &Grid,
    channels: usize,
    src: &[f32],
    blk: (usize, usize),
    out: &mut [f32],
) {
    let (a, n) = (tf.a, blk.1);
    let plane = grid.f * grid.h * grid.w;
    assert_eq!(l.len(), a * side, "winograd: an α × side transform");
    assert!(
        out.len() >= a * a * channels * n,
        "winograd: room for the block's transformed tiles"
    );
    let op = SharedPtr(out.as_mut_ptr());
    for_each_index(channels, |c| {
        let mut d = super::Scratch::new(side * side * n);
        let mut tmp = super::Scratch::new(a * side * n);
        let mut prow = super::Scratch::new(grid.tw * tf.m + side);
        gather(
            grid,
            tf.m,
            side,
            off,
            &src[c * plane..][..plane],
            blk,
            &mut d,
            &mut prow,
        );
        let planes = Planes {
            ptr: { &op }.0.wrapping_add(c * n),
            stride: channels * n,
        };
        // SAFETY: channel c writes only out[ξ][c][..n] of every plane ξ, which no other task touches; the α²
        // planes of `channels · n` floats are inside `out` (asserted above).
        unsafe { transform2d(l, (a, side), &d, n, n, &mut tmp, planes) };
    });
}

/// `V[ξ][c][j] = (Bᵀ d B)[ξ]` for the tiles of `blk` of batch item `xb [C, F, H, W]`.
fn input_transform(
    tf: &Tiles,
    grid: &Grid,
    channels: usize,
    xb: &[f32],
    blk: (usize, usize),
    v: &mut [f32],
) {
    transform_tiles(tf, tf.bt, (tf.a, 1), grid, channels, xb, blk, v);
}

/// `dM[ξ][o][j] = (A · dY_tile · Aᵀ)[ξ]` for the tiles of `blk` of `dyb [Co, F, H, W]`: the adjoint of the
/// output transform (outside the frame dY is zero).
fn output_adjoint(
    tf: &Tiles,
    grid: &Grid,
    channels: usize,
    dyb: &[f32],
    blk: (usize, usize),
    dm: &mut [f32],
) {
    // A = (Aᵀ)ᵀ, α × m.
    let (a, m) = (tf.a, tf.m);
    let amat: Vec<f32> = (0..a * m).map(|i| tf.at[(i % m) * a + i / m]).collect();
    transform_tiles(tf, &amat, (m, 0), grid, channels, dyb, blk, dm);
}

/// `Y[o][tile] = Aᵀ · M[·][o][j] · A (+ bias[o])`, written into `yb [Co, F, H, W]` (clipped to the frame).
/// Split by output channel.
///
/// # Safety
/// `yb` addresses the batch item's `Co · F · H · W` outputs; the tiles' pixels are written by nobody else.
unsafe fn output_transform(
    tf: &Tiles,
    grid: &Grid,
    channels: usize,
    mblk: &[f32],
    blk: (usize, usize),
    bias: Option<&[f32]>,
    yb: *mut f32,
) {
    let (a, m, n) = (tf.a, tf.m, blk.1);
    let plane = grid.f * grid.h * grid.w;
    let yp = SharedPtr(yb);
    for_each_index(channels, |o| {
        let mut tmp = super::Scratch::new(m * a * n);
        let mut y = super::Scratch::new(m * m * n);
        let mut orow = super::Scratch::new(grid.tw * m);
        // SAFETY: `y` is this task's own, m² planes of n.
        unsafe {
            transform2d(
                tf.at,
                (m, a),
                &mblk[o * n..],
                channels * n,
                n,
                &mut tmp,
                Planes::of(&mut y, n),
            )
        };
        let b = bias.map_or(0.0, |b| b[o]);
        // SAFETY: channel o's plane of the output, tiles t0..t0+n: pixels no other task writes.
        let out = unsafe { std::slice::from_raw_parts_mut({ &yp }.0.add(o * plane), plane) };
        for (fr, ty, tx0, len, j0) in segments(grid, blk) {
            let (x0, x1) = (tx0 * m, ((tx0 + len) * m).min(grid.w));
            for p in 0..m {
                let yy = ty * m + p;
                if yy >= grid.h {
                    break;
                }
                for q in 0..m {
                    let src = &y[(p * m + q) * n + j0..][..len];
                    for (k, &v) in src.iter().enumerate() {
                        orow[(tx0 + k) * m + q] = v + b;
                    }
                }
                out[(fr * grid.h + yy) * grid.w + x0..][..x1 - x0].copy_from_slice(&orow[x0..x1]);
            }
        }
    });
}

/// `U[ξ][o][c] = (G · g[o,c] · Gᵀ)[ξ]` for the weights `w [Co, Ci, 3, 3]`: `α² · Co · Ci` floats. Split by
/// output channel; each channel's `Ci` kernels are transformed together (one plane per kernel tap).
fn weight_transform(tf: &Tiles, co: usize, ci: usize, w: &[f32]) -> Vec<f32> {
    let a = tf.a;
    let mut u = crate::kernels::zeroed(a * a * co * ci);
    let up = SharedPtr(u.as_mut_ptr());
    for_each_index(co, |o| {
        // taps[k][c] = w[o][c][k]
        let mut taps = vec![0.0f32; 9 * ci];
        for c in 0..ci {
            for k in 0..9 {
                taps[k * ci + c] = w[(o * ci + c) * 9 + k];
            }
        }
        let mut tmp = vec![0.0f32; a * 3 * ci];
        let out = Planes {
            ptr: { &up }.0.wrapping_add(o * ci),
            stride: co * ci,
        };
        // SAFETY: output channel o writes only U[ξ][o][..] of every plane ξ, inside `u`.
        unsafe { transform2d(tf.g, (a, 3), &taps, ci, ci, &mut tmp, out) };
    });
    u
}

/// `dW[o][c] = Gᵀ · dU[·][o][c] · G`, `[Co, Ci, 3, 3]` (the adjoint of [`weight_transform`]).
fn weight_adjoint(tf: &Tiles, co: usize, ci: usize, du: &[f32]) -> Vec<f32> {
    let a = tf.a;
    // Gᵀ, 3 × α.
    let gt: Vec<f32> = (0..3 * a).map(|i| tf.g[(i % a) * 3 + i / a]).collect();
    let rows = crate::kernels::map_indices(co, rayon::current_num_threads() > 1, |o| {
        let mut taps = vec![0.0f32; 9 * ci];
        let mut tmp = vec![0.0f32; 3 * a * ci];
        // SAFETY: `taps` is this task's own, 9 planes of ci.
        unsafe {
            transform2d(
                &gt,
                (3, a),
                &du[o * ci..],
                co * ci,
                ci,
                &mut tmp,
                Planes::of(&mut taps, ci),
            )
        };
        let mut row = vec![0.0f32; ci * 9];
        for c in 0..ci {
            for k in 0..9 {
                row[c * 9 + k] = taps[k * ci + c];
            }
        }
        row
    });
    rows.concat()
}

/// The blocks of a conv over `channels` (its larger side).
fn blocks_of(sh: &SpatialShape, tf: &Tiles, grid: &Grid, bytes: usize) -> Vec<(usize, usize)> {
    grid.blocks(tf, sh.ci.max(sh.co), bytes)
}

/// The α² products `M[ξ] = U[ξ] · V[ξ]` of one block (`n` tiles), split by `ξ`, each gemm on one thread.
fn products(tf: &Tiles, co: usize, ci: usize, u: &[f32], v: &[f32], n: usize, m_out: &mut [f32]) {
    let mp = SharedPtr(m_out.as_mut_ptr());
    for_each_index(tf.a * tf.a, |xi| {
        // SAFETY: ξ's plane of M (`co × n`) is written by this task only; U and V are read.
        unsafe {
            mm_with(
                co,
                n,
                ci,
                { &mp }.0.add(xi * co * n),
                n as isize,
                1,
                false,
                Mat {
                    ptr: u.as_ptr().add(xi * co * ci),
                    rs: ci as isize,
                    cs: 1,
                },
                Mat {
                    ptr: v.as_ptr().add(xi * ci * n),
                    rs: n as isize,
                    cs: 1,
                },
                Parallelism::None,
            );
        }
    });
}

/// The per-frame 3×3 conv (stride 1, padding 1) of `x [B, Ci, F, H, W]` with `w [Co, Ci, 3, 3]`, plus `bias`
/// when given: `[B, Co, F, H, W]`. `bytes` sets the block size (tests vary it; the result does not depend on
/// it beyond rounding).
pub fn forward(
    tf: &Tiles,
    sh: &SpatialShape,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    bytes: usize,
) -> Vec<f32> {
    assert!(
        sh.k == 3 && sh.s == 1,
        "winograd: a 3x3 stride-1 conv, got {sh:?}"
    );
    assert_eq!(x.len(), sh.x_len(), "winograd conv: input length");
    assert_eq!(w.len(), sh.co * sh.ci * 9, "winograd conv: weight length");
    let grid = Grid::new(sh, tf);
    let u = weight_transform(tf, sh.co, sh.ci, w);
    let block_list = blocks_of(sh, tf, &grid, bytes);
    let widest = block_list.iter().map(|(t0, t1)| t1 - t0).max().unwrap_or(0);
    let aa = tf.a * tf.a;
    let mut v = super::Scratch::new(aa * sh.ci * widest);
    let mut mblk = super::Scratch::new(aa * sh.co * widest);
    let (x_per_b, y_per_b) = (sh.ci * grid.f * sh.h * sh.w, sh.co * grid.f * sh.h * sh.w);
    // Zeroed so the tasks' plane views are of initialised memory.
    let mut out = crate::kernels::zeroed(sh.out_len());
    for bi in 0..sh.b {
        let xb = &x[bi * x_per_b..][..x_per_b];
        for &(t0, t1) in &block_list {
            let n = t1 - t0;
            input_transform(tf, &grid, sh.ci, xb, (t0, n), &mut v[..aa * sh.ci * n]);
            products(tf, sh.co, sh.ci, &u, &v, n, &mut mblk[..aa * sh.co * n]);
            // SAFETY: batch item bi's output; block (t0, t1)'s tiles are written by this call only.
            unsafe {
                output_transform(
                    tf,
                    &grid,
                    sh.co,
                    &mblk,
                    (t0, n),
                    bias,
                    out.as_mut_ptr().add(bi * y_per_b),
                );
            }
        }
    }
    out
}

/// Gradients `(dx, dw)` of [`forward`] for `dy [B, Co, F, H, W]`; `dx` only when `need_dx`. (The bias
/// gradient is the im2col path's, [`super::bias_grad`].)
pub fn backward(
    tf: &Tiles,
    sh: &SpatialShape,
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    need_dx: bool,
    bytes: usize,
) -> (Option<Vec<f32>>, Vec<f32>) {
    assert_eq!(
        dy.len(),
        sh.out_len(),
        "winograd conv backward: gradient length"
    );
    assert_eq!(x.len(), sh.x_len(), "winograd conv backward: input length");
    assert_eq!(
        w.len(),
        sh.co * sh.ci * 9,
        "winograd conv backward: weight length"
    );
    let grid = Grid::new(sh, tf);
    let block_list = blocks_of(sh, tf, &grid, bytes);
    let widest = block_list.iter().map(|(t0, t1)| t1 - t0).max().unwrap_or(0);
    let aa = tf.a * tf.a;
    let mut v = super::Scratch::new(aa * sh.ci * widest);
    let mut dm = super::Scratch::new(aa * sh.co * widest);
    let mut du = crate::kernels::zeroed(aa * sh.co * sh.ci);
    let (x_per_b, y_per_b) = (sh.ci * grid.f * sh.h * sh.w, sh.co * grid.f * sh.h * sh.w);
    for bi in 0..sh.b {
        let xb = &x[bi * x_per_b..][..x_per_b];
        let dyb = &dy[bi * y_per_b..][..y_per_b];
        for &(t0, t1) in &block_list {
            let n = t1 - t0;
            input_transform(tf, &grid, sh.ci, xb, (t0, n), &mut v[..aa * sh.ci * n]);
            output_adjoint(tf, &grid, sh.co, dyb, (t0, n), &mut dm[..aa * sh.co * n]);
            // dU[ξ] (Co × Ci) += dM[ξ] (Co × n) · V[ξ]ᵀ (n × Ci), split by ξ, blocks in order.
            let dup = SharedPtr(du.as_mut_ptr());
            let (vr, dmr) = (&v, &dm);
            for_each_index(aa, |xi| {
                // SAFETY: ξ's plane of dU is this task's alone.
                unsafe {
                    mm_with(
                        sh.co,
                        sh.ci,
                        n,
                        { &dup }.0.add(xi * sh.co * sh.ci),
                        sh.ci as isize,
                        1,
                        true,
                        Mat {
                            ptr: dmr.as_ptr().add(xi * sh.co * n),
                            rs: n as isize,
                            cs: 1,
                        },
                        Mat {
                            ptr: vr.as_ptr().add(xi * sh.ci * n),
                            rs: 1,
                            cs: n as isize,
                        },
                        Parallelism::None,
                    );
                }
            });
        }
    }
    let dw = weight_adjoint(tf, sh.co, sh.ci, &du);
    drop((v, dm));
    let dx = need_dx.then(|| {
        // dx is the conv of dY (Co → Ci) with the flipped kernel W̃[i, o] = W[o, i] rotated by 180°.
        let wf = super::flipped_kernel(sh, w);
        let dsh = SpatialShape {
            ci: sh.co,
            co: sh.ci,
            ..*sh
        };
        forward(tf, &dsh, dy, &wf, None, bytes)
    });
    (dx, dw)
}

/// The default block size in bytes ([`BLOCK_BYTES`]).
pub const DEFAULT_BYTES: usize = BLOCK_BYTES;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_values as lcg;

    /// Largest `|a − b|` over the largest `|b|` (errors relative to the output's scale).
    fn rel_err(a: &[f32], b: &[f32]) -> f64 {
        let scale = b.iter().fold(0.0f64, |m, v| m.max(f64::from(v.abs())));
        let diff = a
            .iter()
            .zip(b)
            .fold(0.0f64, |m, (x, y)| m.max(f64::from((x - y).abs())));
        diff / scale.max(1e-30)
    }

    /// The 1-D identity behind both algorithms (Lavin and Gray, eq. 5), in f64:
    /// `y = Aᵀ [(G g) ⊙ (Bᵀ d)]` equals the correlation `y[i] = Σ_k d[i + k] · g[k]`, `i < m`, `k < 3`.
    #[test]
    fn the_one_dimensional_transforms_compute_a_correlation() {
        for tf in [&F2, &F4] {
            let (a, m) = (tf.a, tf.m);
            for seed in 0..8 {
                let d: Vec<f64> = lcg(a, 100 + seed).iter().map(|&v| v as f64).collect();
                let g: Vec<f64> = lcg(3, 200 + seed).iter().map(|&v| v as f64).collect();
                let gg: Vec<f64> = (0..a)
                    .map(|r| (0..3).map(|k| tf.g[r * 3 + k] as f64 * g[k]).sum())
                    .collect();
                let bd: Vec<f64> = (0..a)
                    .map(|r| (0..a).map(|k| tf.bt[r * a + k] as f64 * d[k]).sum())
                    .collect();
                for i in 0..m {
                    let y: f64 = (0..a)
                        .map(|r| tf.at[i * a + r] as f64 * gg[r] * bd[r])
                        .sum();
                    let want: f64 = (0..3).map(|k| d[i + k] * g[k]).sum();
                    assert!(
                        (y - want).abs() < 1e-6,
                        "F({m},3) output {i}: {y} vs {want}"
                    );
                }
            }
        }
    }

    /// Shapes with frames not a multiple of the tile (partial tiles on both edges), frames smaller than one
    /// tile, several frames and batch items.
    const SHAPES: [SpatialShape; 5] = [
        SpatialShape {
            b: 1,
            ci: 3,
            f: 1,
            h: 4,
            w: 4,
            co: 2,
            k: 3,
            s: 1,
        },
        SpatialShape {
            b: 2,
            ci: 5,
            f: 3,
            h: 13,
            w: 18,
            co: 4,
            k: 3,
            s: 1,
        },
        SpatialShape {
            b: 1,
            ci: 2,
            f: 2,
            h: 1,
            w: 3,
            co: 3,
            k: 3,
            s: 1,
        },
        SpatialShape {
            b: 1,
            ci: 7,
            f: 2,
            h: 6,
            w: 9,
            co: 6,
            k: 3,
            s: 1,
        },
        SpatialShape {
            b: 2,
            ci: 4,
            f: 1,
            h: 9,
            w: 5,
            co: 5,
            k: 3,
            s: 1,
        },
    ];

    /// Block sizes: one tile per block, a few tiles, the default (one block at these sizes).
    const BYTES: [usize; 3] = [1, 4 * 36 * 8 * 5, DEFAULT_BYTES];

    // Largest |Winograd − im2col| over the largest |im2col| value, measured (values in [−0.5, 0.5)): 8e-7
    // for F(2×2) and 4.7e-6 for F(4×4) on these shapes (F(4×4)'s transforms have entries up to 8 and 1/24,
    // so its rounding is larger), up to 1.0e-5 for F(4×4) on the 128-channel shape below. Both paths round
    // in f32; the bound leaves room for other CPUs' gemm kernels.
    const TOL: f64 = 3e-5;

    #[test]
    fn winograd_forward_matches_the_im2col_conv() {
        for (i, sh) in SHAPES.iter().enumerate() {
            let x = lcg(sh.x_len(), 1 + i as u64);
            let w = lcg(sh.co * sh.ci * 9, 3 + i as u64);
            let bias = lcg(sh.co, 5 + i as u64);
            let want = super::super::spatial_forward_with(
                sh,
                &x,
                &w,
                &bias,
                super::super::Blocking::DEFAULT,
            );
            for tf in [&F2, &F4] {
                for bytes in BYTES {
                    let got = forward(tf, sh, &x, &w, Some(&bias), bytes);
                    let e = rel_err(&got, &want);
                    assert!(
                        e < TOL,
                        "F({}) {sh:?} bytes {bytes}: relative error {e}",
                        tf.m
                    );
                }
            }
        }
    }

    #[test]
    fn winograd_backward_matches_the_im2col_gradients() {
        for (i, sh) in SHAPES.iter().enumerate() {
            let x = lcg(sh.x_len(), 11 + i as u64);
            let w = lcg(sh.co * sh.ci * 9, 13 + i as u64);
            let dy = lcg(sh.out_len(), 17 + i as u64);
            let (want_dx, want_dw, _) = super::super::spatial_backward_with(
                sh,
                &x,
                &w,
                &dy,
                true,
                super::super::Blocking::DEFAULT,
            );
            let want_dx = want_dx.expect("dx requested");
            for tf in [&F2, &F4] {
                for bytes in BYTES {
                    let (dx, dw) = backward(tf, sh, &x, &w, &dy, true, bytes);
                    let e_dx = rel_err(&dx.expect("dx requested"), &want_dx);
                    let e_dw = rel_err(&dw, &want_dw);
                    assert!(
                        e_dx < TOL,
                        "F({}) {sh:?} bytes {bytes}: dx relative error {e_dx}",
                        tf.m
                    );
                    assert!(
                        e_dw < TOL,
                        "F({}) {sh:?} bytes {bytes}: dw relative error {e_dw}",
                        tf.m
                    );
                    let (none, dw2) = backward(tf, sh, &x, &w, &dy, false, bytes);
                    assert!(none.is_none());
                    assert_eq!(dw, dw2, "dw without dx");
                }
            }
        }
    }

    /// Every value is computed by one thread in a fixed order (transforms per channel, gemms per ξ, blocks
    /// in order), so forward, dx and dw are the same bits at 1, 2 and 3 threads.
    #[test]
    fn winograd_gives_the_same_bits_at_any_thread_count() {
        for (i, sh) in SHAPES.iter().enumerate() {
            let x = lcg(sh.x_len(), 21 + i as u64);
            let w = lcg(sh.co * sh.ci * 9, 23 + i as u64);
            let bias = lcg(sh.co, 25);
            let dy = lcg(sh.out_len(), 27 + i as u64);
            for tf in [&F2, &F4] {
                for bytes in BYTES {
                    let run = |t: usize| {
                        crate::kernels::on_threads(t, || {
                            (
                                forward(tf, sh, &x, &w, Some(&bias), bytes),
                                backward(tf, sh, &x, &w, &dy, true, bytes),
                            )
                        })
                    };
                    let one = run(1);
                    for t in [2, 3] {
                        assert_eq!(
                            run(t),
                            one,
                            "F({}) {sh:?} bytes {bytes} at {t} threads",
                            tf.m
                        );
                    }
                }
            }
        }
    }

    /// `spatial_forward` / `spatial_backward` take this path for 3×3 stride-1 convs of at least
    /// [`MIN_CHANNELS`] each way, and the im2col path otherwise (strided, 1×1, or fewer channels).
    #[test]
    fn the_conv_entry_points_choose_winograd_for_wide_3x3_convs() {
        // 2·2·8·8 = 256 tiles of F(4×4); with one batch item 128 of F(4×4), 512 of F(2×2).
        let wide = SpatialShape {
            b: 2,
            ci: MIN_CHANNELS,
            f: 2,
            h: 32,
            w: 32,
            co: MIN_CHANNELS,
            k: 3,
            s: 1,
        };
        assert!(std::ptr::eq(choose(&wide).expect("wide 3x3"), &F4));
        assert!(std::ptr::eq(
            choose(&SpatialShape { b: 1, ..wide }).expect("fewer tiles"),
            &F2
        ));
        for narrow in [
            SpatialShape {
                ci: MIN_CHANNELS - 1,
                ..wide
            },
            SpatialShape {
                co: MIN_CHANNELS - 1,
                ..wide
            },
            SpatialShape { s: 2, ..wide },
            SpatialShape { k: 1, ..wide },
            SpatialShape {
                b: 1,
                h: 4,
                w: 4,
                ..wide
            },
        ] {
            assert!(choose(&narrow).is_none(), "{narrow:?}");
        }
        let x = lcg(wide.x_len(), 31);
        let w = lcg(wide.co * wide.ci * 9, 33);
        let bias = lcg(wide.co, 35);
        let dy = lcg(wide.out_len(), 37);
        let y = super::super::spatial_forward(&wide, &x, &w, &bias);
        assert_eq!(y, forward(&F4, &wide, &x, &w, Some(&bias), DEFAULT_BYTES));
        let im2col = super::super::spatial_forward_with(
            &wide,
            &x,
            &w,
            &bias,
            super::super::Blocking::DEFAULT,
        );
        assert!(rel_err(&y, &im2col) < TOL);
        let (dx, dw, db) = super::super::spatial_backward(&wide, &x, &w, &dy, true);
        let (wdx, wdw) = backward(&F4, &wide, &x, &w, &dy, true, DEFAULT_BYTES);
        assert_eq!((&dx, &dw), (&wdx, &wdw));
        // Accuracy at this width, both algorithms, one block per batch item and blocks of 32 tiles (4 per
        // item for F(4×4), 16 for F(2×2)), dW summed over 2·2·32·32 pixels. Measured: F(4×4) 1.0e-5 forward,
        // 8.6e-6 dx, 3.4e-6 and 7.6e-6 dW; F(2×2) at most 1.0e-6.
        let (want_dx, want_dw, _) = super::super::spatial_backward_with(
            &wide,
            &x,
            &w,
            &dy,
            true,
            super::super::Blocking::DEFAULT,
        );
        let want_dx = want_dx.expect("dx requested");
        for tf in [&F2, &F4] {
            for bytes in [4 * tf.a * tf.a * MIN_CHANNELS * 32, DEFAULT_BYTES] {
                let got = forward(tf, &wide, &x, &w, Some(&bias), bytes);
                let e = rel_err(&got, &im2col);
                assert!(
                    e < TOL,
                    "F({}) bytes {bytes}: forward relative error {e}",
                    tf.m
                );
                let (gdx, gdw) = backward(tf, &wide, &x, &w, &dy, true, bytes);
                let e_dx = rel_err(&gdx.expect("dx requested"), &want_dx);
                let e_dw = rel_err(&gdw, &want_dw);
                assert!(
                    e_dx < TOL,
                    "F({}) bytes {bytes}: dx relative error {e_dx}",
                    tf.m
                );
                assert!(
                    e_dw < TOL,
                    "F({}) bytes {bytes}: dw relative error {e_dw}",
                    tf.m
                );
            }
        }
        assert_eq!(
            db,
            super::super::bias_grad(&dy, wide.b, wide.co, wide.n_out())
        );
    }
}
