//! The factorized conv's forward and backward passes on plain `f32` slices (CPU).
//!
//! Why not burn-flex's `conv3d`: AVDC's conv is a per-frame k×k conv then a per-pixel temporal conv
//! (see `model/conv.rs`). Expressed through burn's generic ops, each of them pays layout copies
//! (permutes, padding, strided packing) on every call and again in the backward pass; on the tiny
//! preset those copies cost more than the arithmetic (measurements:
//! docs/benchmarks.md#history-the-model-on-the-cpu). Here each stage is an im2col (or
//! none), built one cache-sized column block at a time ([`Blocking`]), plus large gemm calls on
//! contiguous `[B, C, F, H, W]` memory, and the backward pass is the exact adjoint of the same index
//! map.
//!
//! Layouts (all contiguous, row-major):
//! - spatial: `x [B, Ci, F, H, W]`, `w [Co, Ci, k, k]`, `bias [Co]` → `[B, Co, F, Ho, Wo]` with
//!   padding `k/2`, stride `s` in H and W, `Ho = (H + 2·(k/2) − k)/s + 1`;
//! - temporal: `x [B, C, F, P]` (`P = H·W`), `w [C, C, kt]`, `bias [C]` → `[B, C, F, P]`, zero
//!   padding `kt/2` on the frame axis.

use gemm::Parallelism;

pub mod winograd;

/// Shape of a spatial conv: `x [b, ci, f, h, w]`, weight `[co, ci, k, k]`, stride `s`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SpatialShape {
    /// Batch.
    pub b: usize,
    /// Input channels.
    pub ci: usize,
    /// Frames.
    pub f: usize,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Output channels.
    pub co: usize,
    /// Kernel size (square, odd).
    pub k: usize,
    /// Spatial stride.
    pub s: usize,
}

impl SpatialShape {
    fn pad(&self) -> usize {
        self.k / 2
    }
    /// Output height.
    pub fn ho(&self) -> usize {
        (self.h + 2 * self.pad() - self.k) / self.s + 1
    }
    /// Output width.
    pub fn wo(&self) -> usize {
        (self.w + 2 * self.pad() - self.k) / self.s + 1
    }
    /// Output columns per batch item (`F·Ho·Wo`).
    fn n_out(&self) -> usize {
        self.f * self.ho() * self.wo()
    }
    /// Rows of the im2col matrix (`Ci·k·k`).
    fn rows(&self) -> usize {
        self.ci * self.k * self.k
    }
    /// True when the conv is a plain per-pixel matmul (1×1, stride 1): no im2col needed.
    fn is_pointwise(&self) -> bool {
        self.k == 1 && self.s == 1
    }
    /// Elements of the input.
    pub fn x_len(&self) -> usize {
        self.b * self.ci * self.f * self.h * self.w
    }
    /// Elements of the output.
    pub fn out_len(&self) -> usize {
        self.b * self.co * self.n_out()
    }
}

/// A reusable working buffer (im2col matrices): taken from a per-thread pool and given back on
/// drop, so the multi-megabyte buffers are neither zeroed nor page-faulted in on every call.
/// Contents are whatever the previous user left; every user overwrites all of it.
struct Scratch(Vec<f32>);

thread_local! {
    static POOL: std::cell::RefCell<Vec<Vec<f32>>> = const { std::cell::RefCell::new(Vec::new()) };
}

impl Scratch {
    /// Buffers larger than this (in floats, 128 MiB) are freed rather than pooled.
    const MAX_POOLED: usize = 32 << 20;
    /// Buffers kept per thread (the backward pass holds three at once).
    const POOL_SIZE: usize = 4;

    fn new(len: usize) -> Self {
        // The smallest pooled buffer with room for `len`; otherwise a fresh one (calloc'd pages,
        // cheaper than growing a pooled buffer, which would copy its old contents).
        let pooled = POOL.with(|p| {
            let mut p = p.borrow_mut();
            let best = (0..p.len())
                .filter(|&i| p[i].capacity() >= len)
                .min_by_key(|&i| p[i].capacity());
            best.map(|i| p.swap_remove(i))
        });
        let buf = match pooled {
            Some(mut buf) => {
                if buf.len() >= len {
                    buf.truncate(len);
                } else {
                    buf.resize(len, 0.0); // within capacity: no reallocation
                }
                buf
            }
            None => super::zeroed(len),
        };
        Scratch(buf)
    }
}

impl std::ops::Deref for Scratch {
    type Target = Vec<f32>;
    fn deref(&self) -> &Vec<f32> {
        &self.0
    }
}

impl std::ops::DerefMut for Scratch {
    fn deref_mut(&mut self) -> &mut Vec<f32> {
        &mut self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let buf = std::mem::take(&mut self.0);
        if buf.capacity() == 0 || buf.capacity() > Self::MAX_POOLED {
            return;
        }
        // A thread being torn down has no pool any more; the buffer is then simply freed.
        // A full pool keeps its largest buffers: a small one is cheap to allocate again, a large
        // one costs its page faults (or calloc's memset) on every call.
        let _ = POOL.try_with(|p| {
            let mut p = p.borrow_mut();
            if p.len() < Self::POOL_SIZE {
                p.push(buf);
            } else if let Some(i) = (0..p.len()).min_by_key(|&i| p[i].capacity())
                && p[i].capacity() < buf.capacity()
            {
                p[i] = buf;
            }
        });
    }
}

fn parallelism(m: usize, n: usize, k: usize) -> Parallelism {
    if rayon::current_num_threads() > 1 && m.saturating_mul(n).saturating_mul(k) >= 1 << 21 {
        Parallelism::Rayon(0)
    } else {
        Parallelism::None
    }
}

/// Strided matrix view: element (r, c) at `ptr + r·rs + c·cs`.
#[derive(Clone, Copy)]
struct Mat {
    ptr: *const f32,
    rs: isize,
    cs: isize,
}

/// `dst (m×n, strides dst_rs/dst_cs) (+)= lhs (m×k) · rhs (k×n)`; accumulates when `acc`.
///
/// # Safety
/// Every view must address valid memory for its extent; `dst` must not alias `lhs` or `rhs`.
#[allow(clippy::too_many_arguments)]
unsafe fn mm(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_rs: isize,
    dst_cs: isize,
    acc: bool,
    lhs: Mat,
    rhs: Mat,
) {
    unsafe {
        mm_with(
            m,
            n,
            k,
            dst,
            dst_rs,
            dst_cs,
            acc,
            lhs,
            rhs,
            parallelism(m, n, k),
        )
    }
}

/// [`mm`] with the given parallelism (`Parallelism::None` inside a parallel loop over work items).
///
/// # Safety
/// As [`mm`].
#[allow(clippy::too_many_arguments)]
unsafe fn mm_with(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_rs: isize,
    dst_cs: isize,
    acc: bool,
    lhs: Mat,
    rhs: Mat,
    par: Parallelism,
) {
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    // gemm: dst := alpha·dst + beta·lhs·rhs (alpha read only when read_dst).
    unsafe {
        gemm::gemm(
            m, n, k, dst, dst_cs, dst_rs, acc, lhs.ptr, lhs.cs, lhs.rs, rhs.ptr, rhs.cs, rhs.rs,
            1.0, 1.0, false, false, false, par,
        );
    }
}

/// The output columns `[lo, hi)` of a row of length `n_out` (stride `s`, tap offset `d − p`)
/// whose input index `o·s + d − p` falls inside `[0, n_in)`.
fn valid_range(n_out: usize, n_in: usize, s: usize, d: usize, p: usize) -> (usize, usize) {
    // o·s + d − p ≥ 0  ⇔  o ≥ ceil((p − d)/s)
    let lo = if p > d { (p - d).div_ceil(s) } else { 0 };
    // o·s + d − p ≤ n_in − 1  ⇔  o ≤ (n_in − 1 + p − d)/s
    let hi = if n_in + p > d {
        ((n_in - 1 + p - d) / s + 1).min(n_out)
    } else {
        0
    };
    (lo.min(hi), hi)
}

/// How a conv's im2col matrix is split into column blocks of whole output rows.
///
/// Why blocks: the matrix of a whole batch item (9·Ci·F·H·W floats; 106 MB for one of the bridge preset's
/// 160-channel convs) went out to memory and came back for gemm. Built and multiplied one block at a time it
/// is still in cache when gemm reads it, and the tiny and bridge presets' convs ran faster forward and
/// backward (`conv_kernels` example; measurements: docs/benchmarks.md#history-the-model-on-the-cpu).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Blocking {
    /// Target size of one block's matrix in bytes (about the L2 cache).
    pub bytes: usize,
    /// Fewest columns per block: a gemm over few columns runs below its speed.
    pub min_cols: usize,
    /// At least this many columns per output channel of the gemm: every block repacks the weights
    /// and, in the weight gradient, reads and writes all of `dWᵀ`.
    pub per_channel: usize,
}

impl Blocking {
    /// The blocking every caller uses (chosen on the tiny and bridge presets' shapes with the `conv_kernels`
    /// example).
    pub const DEFAULT: Blocking = Blocking {
        bytes: 1 << 20,
        min_cols: 256,
        per_channel: 2,
    };
}

/// The column blocks of a conv's output, as ranges of global output rows `g = f·Ho + oy`
/// (columns `g0·Wo..g1·Wo`): whole output rows, each block's matrix (`rows` rows) about
/// `bl.bytes`, at least `bl.min_cols` and `bl.per_channel · m` columns wide.
///
/// The last bound is for the weights: every block repacks the weight matrix (`m` by `rows`) and, in the
/// weight gradient, reads and writes all of `dWᵀ`; that traffic exceeds what the block saves
/// (`rows · cols` floats each way) once a block has fewer columns than `m`. Convs with many channels on
/// small images then get a single block, as before; so does a pointwise conv, which multiplies its input
/// in place (no im2col).
fn blocks(sh: &SpatialShape, rows: usize, m: usize, bl: Blocking) -> Vec<(usize, usize)> {
    let total = sh.f * sh.ho();
    if sh.is_pointwise() {
        return vec![(0, total)];
    }
    let cols = (bl.bytes / (4 * rows).max(1))
        .max(bl.min_cols)
        .max(bl.per_channel * m);
    let step = (cols / sh.wo().max(1)).clamp(1, total.max(1));
    (0..total)
        .step_by(step)
        .map(|g0| (g0, (g0 + step).min(total)))
        .collect()
}

/// Scratch room for the im2col matrix (`rows` rows) of the widest of `blocks`; none for a pointwise conv.
fn block_scratch(sh: &SpatialShape, rows: usize, blocks: &[(usize, usize)]) -> Scratch {
    let cols = blocks
        .iter()
        .map(|(g0, g1)| (g1 - g0) * sh.wo())
        .max()
        .unwrap_or(0);
    Scratch::new(if sh.is_pointwise() { 0 } else { rows * cols })
}

/// A pointer the work items of a parallel loop share; each item writes a part no other item touches.
#[derive(Clone, Copy)]
struct SharedPtr(*mut f32);
// SAFETY: used only for writes to disjoint ranges, one work item each, joined before the buffer is read.
unsafe impl Send for SharedPtr {}
unsafe impl Sync for SharedPtr {}

/// The work items of a conv: every column block of every batch item, in order.
fn work_items(b: usize, blocks: &[(usize, usize)]) -> Vec<(usize, (usize, usize))> {
    (0..b)
        .flat_map(|bi| blocks.iter().map(move |&blk| (bi, blk)))
        .collect()
}

/// True when a conv's `items` work items run in parallel across the calling pool's threads, each with a
/// single-threaded gemm, rather than one after another with gemm splitting each product.
///
/// Why: gemm's own split parallelises the multiply but leaves the im2col, the bias, the first touch of the
/// output pages and the block loop on one thread, and forks and joins once per block; whole blocks on
/// different threads parallelise all of it with one fork per conv. It needs an item per thread at least (a
/// conv of one block — many channels on a small image, or a 1×1 conv — keeps gemm's split). On one thread,
/// and inside a replica's one-thread pool ([`crate::parallel`]), the serial loop runs, bit for bit as before.
fn item_parallel(items: usize) -> bool {
    let t = rayon::current_num_threads();
    t > 1 && items >= t
}

/// im2col of the output rows `g0..g1` of batch item `xb [Ci, F, H, W]` into
/// `cols [Ci·k·k, (g1 − g0)·Wo]`.
fn im2col_block(sh: &SpatialShape, xb: &[f32], g: (usize, usize), cols: &mut [f32]) {
    im2col_channels(sh, xb, g, cols, 0..sh.ci);
}

/// [`im2col_block`] split by input channel across the pool's threads (each channel's rows of `cols` are
/// written by one thread, with the same copies, so the matrix is the same): for a conv whose column blocks
/// run one after another because there are fewer than the threads (many channels on a small image), whose
/// im2col would otherwise run on one thread while the others wait for gemm.
fn im2col_block_split(sh: &SpatialShape, xb: &[f32], g: (usize, usize), cols: &mut [f32]) {
    use rayon::prelude::*;
    let per = sh.k * sh.k * (g.1 - g.0) * sh.wo();
    match channel_split(sh.ci, per) {
        Some(chunk) => cols[..sh.ci * per]
            .par_chunks_mut(chunk * per)
            .enumerate()
            .for_each(|(j, c)| {
                let c0 = j * chunk;
                im2col_channels(sh, xb, g, c, c0..c0 + c.len() / per);
            }),
        None => im2col_block(sh, xb, g, cols),
    }
}

/// Channels per task (four tasks per thread, for balance) for [`im2col_block_split`] and
/// [`col2im_block_split`], or `None` to stay on this thread (one thread, one channel, or too little to copy
/// for a fork to pay).
fn channel_split(channels: usize, per_channel: usize) -> Option<usize> {
    let t = rayon::current_num_threads();
    (t > 1 && channels > 1 && channels * per_channel >= 1 << 17).then(|| channels.div_ceil(4 * t))
}

/// The rows of `chans` of [`im2col_block`]: `cols` holds those channels' `k·k` rows each, from the first.
fn im2col_channels(
    sh: &SpatialShape,
    xb: &[f32],
    (g0, g1): (usize, usize),
    cols: &mut [f32],
    chans: std::ops::Range<usize>,
) {
    let (k, s, p) = (sh.k, sh.s, sh.pad());
    let (ho, wo) = (sh.ho(), sh.wo());
    let nb = (g1 - g0) * wo;
    if nb == 0 {
        return;
    }
    let c_first = chans.start;
    for ci in chans {
        for dy in 0..k {
            let (ylo, yhi) = valid_range(ho, sh.h, s, dy, p);
            for dx in 0..k {
                let (xlo, xhi) = valid_range(wo, sh.w, s, dx, p);
                let row = &mut cols[(((ci - c_first) * k + dy) * k + dx) * nb..][..nb];
                for f in g0 / ho..=(g1 - 1) / ho {
                    // Output rows a..b of frame f fall inside the block.
                    let (a, b) = (g0.max(f * ho) - f * ho, g1.min((f + 1) * ho) - f * ho);
                    let plane = &xb[(ci * sh.f + f) * sh.h * sh.w..][..sh.h * sh.w];
                    let out = &mut row[(f * ho + a - g0) * wo..][..(b - a) * wo];
                    if s == 1 {
                        shifted_rows(
                            plane,
                            out,
                            sh.w,
                            (a, b),
                            (ylo, yhi),
                            (xlo, xhi),
                            (dy, dx),
                            p,
                        );
                        continue;
                    }
                    for oy in a..b {
                        let orow = &mut out[(oy - a) * wo..][..wo];
                        if oy < ylo || oy >= yhi {
                            orow.fill(0.0);
                            continue;
                        }
                        let iy = oy * s + dy - p;
                        let irow = &plane[iy * sh.w..][..sh.w];
                        orow[..xlo].fill(0.0);
                        orow[xhi..].fill(0.0);
                        // Input columns xlo·s + dx − p, then every s-th: no index arithmetic or bounds
                        // check per element.
                        if xlo < xhi {
                            let taps = irow[xlo * s + dx - p..].iter().step_by(s);
                            for (o, i) in orow[xlo..xhi].iter_mut().zip(taps) {
                                *o = *i;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The output rows `a..b` of one im2col plane of a stride-1 conv (`Ho = H`, `Wo = W`):
/// `out[oy − a, ox] = plane[oy + dy − p, ox + dx − p]` inside the valid rows `ylo..yhi` and columns
/// `xlo..xhi`, zero outside.
///
/// Why not row by row: with stride 1 the valid rows of `out` are one contiguous run of `plane` shifted by
/// `(dy − p)·W + (dx − p)`; the only elements that run gets wrong are the ones that wrap into the next or
/// previous row, which are exactly the out-of-range columns, zeroed afterwards. One copy per plane instead of
/// one per row: on the tiny preset's 32-pixel rows the per-row copies and their index checks were a visible
/// share of the instructions of a training step's forward (callgrind; measurements:
/// docs/benchmarks.md#history-the-model-on-the-cpu).
#[allow(clippy::too_many_arguments)]
fn shifted_rows(
    plane: &[f32],
    out: &mut [f32],
    w: usize,
    (a, b): (usize, usize),
    (ylo, yhi): (usize, usize),
    (xlo, xhi): (usize, usize),
    (dy, dx): (usize, usize),
    p: usize,
) {
    // Flat output indices: `out[i − base]` is output element i of the plane.
    let base = a * w;
    let ra = ylo.max(a).min(b);
    let rb = yhi.min(b).max(ra);
    let (lo, hi) = (ra * w, rb * w);
    out[..lo - base].fill(0.0);
    out[hi - base..].fill(0.0);
    if lo < hi {
        // out[i] = plane[i + shift] for i in lo..hi, with shift = (dy − p)·w + (dx − p) (may be negative);
        // where i + shift falls outside the plane the column is out of range and zeroed below.
        let shift = (dy * w + dx) as isize - (p * w + p) as isize;
        let first = lo.max((-shift).max(0) as usize);
        let last = hi.min((plane.len() as isize - shift).max(0) as usize);
        if first < last {
            let src = (first as isize + shift) as usize;
            out[first - base..last - base].copy_from_slice(&plane[src..src + (last - first)]);
        }
        out[lo - base..first.max(lo).min(hi) - base].fill(0.0);
        out[last.max(lo).min(hi) - base..hi - base].fill(0.0);
        for r in out[lo - base..hi - base].chunks_exact_mut(w) {
            r[..xlo].fill(0.0);
            r[xhi..].fill(0.0);
        }
    }
}

/// Adjoint of [`im2col_block`]: `dxb [Ci, F, H, W] += col2im(dcols)` for the output rows `g0..g1`.
fn col2im_block(sh: &SpatialShape, dcols: &[f32], g: (usize, usize), dxb: &mut [f32]) {
    col2im_channels(sh, dcols, g, dxb, 0..sh.ci);
}

/// [`col2im_block`] split by input channel across the pool's threads: channel `ci`'s rows of `dcols` add
/// only into channel `ci` of `dxb`, in the same order as on one thread, so the sums are the same bits.
fn col2im_block_split(sh: &SpatialShape, dcols: &[f32], g: (usize, usize), dxb: &mut [f32]) {
    use rayon::prelude::*;
    let per = sh.k * sh.k * (g.1 - g.0) * sh.wo();
    let plane = sh.f * sh.h * sh.w;
    match channel_split(sh.ci, per) {
        Some(chunk) => dxb[..sh.ci * plane]
            .par_chunks_mut(chunk * plane)
            .enumerate()
            .for_each(|(j, d)| {
                let c0 = j * chunk;
                let c1 = c0 + d.len() / plane;
                col2im_channels(sh, &dcols[c0 * per..c1 * per], g, d, c0..c1);
            }),
        None => col2im_block(sh, dcols, g, dxb),
    }
}

/// The channels `chans` of [`col2im_block`]: `dcols` holds their `k·k` rows each and `dxb` their planes,
/// both from the first of them.
fn col2im_channels(
    sh: &SpatialShape,
    dcols: &[f32],
    (g0, g1): (usize, usize),
    dxb: &mut [f32],
    chans: std::ops::Range<usize>,
) {
    let (k, s, p) = (sh.k, sh.s, sh.pad());
    let (ho, wo) = (sh.ho(), sh.wo());
    let nb = (g1 - g0) * wo;
    if nb == 0 {
        return;
    }
    let c_first = chans.start;
    for ci in chans {
        let cl = ci - c_first;
        for dy in 0..k {
            let (ylo, yhi) = valid_range(ho, sh.h, s, dy, p);
            for dx in 0..k {
                let (xlo, xhi) = valid_range(wo, sh.w, s, dx, p);
                let row = &dcols[((cl * k + dy) * k + dx) * nb..][..nb];
                for f in g0 / ho..=(g1 - 1) / ho {
                    let (a, b) = (g0.max(f * ho) - f * ho, g1.min((f + 1) * ho) - f * ho);
                    let plane = &mut dxb[(cl * sh.f + f) * sh.h * sh.w..][..sh.h * sh.w];
                    for oy in a.max(ylo)..b.min(yhi) {
                        let iy = oy * s + dy - p;
                        let irow = &mut plane[iy * sh.w..][..sh.w];
                        let orow = &row[(f * ho + oy - g0) * wo..][..wo];
                        if s == 1 {
                            let ix0 = xlo + dx - p;
                            for (d, g) in
                                irow[ix0..ix0 + (xhi - xlo)].iter_mut().zip(&orow[xlo..xhi])
                            {
                                *d += g;
                            }
                        } else if xlo < xhi {
                            let taps = irow[xlo * s + dx - p..].iter_mut().step_by(s);
                            for (d, g) in taps.zip(&orow[xlo..xhi]) {
                                *d += g;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The gemm parallelism of one work item: none inside a parallel loop over items, else gemm's own for a
/// product this large.
fn item_gemm(in_items: bool, m: usize, n: usize, k: usize) -> Parallelism {
    if in_items {
        Parallelism::None
    } else {
        parallelism(m, n, k)
    }
}

/// One column block of the forward: `out_b[:, c0..c0+nb] = W [Co, rows] · rhs [rows, nb] + bias`.
///
/// # Safety
/// `ob` is batch item b's output `[Co, n]`; `rhs` addresses `rows × nb` valid elements.
unsafe fn forward_block(
    sh: &SpatialShape,
    w: &[f32],
    bias: &[f32],
    rhs: Mat,
    ob: *mut f32,
    (c0, nb): (usize, usize),
    in_items: bool,
) {
    let (n, rows) = (sh.n_out(), sh.rows());
    // A write-only gemm, then the bias: faster than accumulating onto a bias-filled output.
    unsafe {
        mm_with(
            sh.co,
            nb,
            rows,
            ob.add(c0),
            n as isize,
            1,
            false,
            Mat {
                ptr: w.as_ptr(),
                rs: rows as isize,
                cs: 1,
            },
            rhs,
            item_gemm(in_items, sh.co, nb, rows),
        );
        add_bias_rows(ob, bias, n, (c0, nb), !in_items);
    }
}

/// `ob[o, c0..c0+nb] += bias[o]` for every row `o`; split by row over the pool's threads when `par` (a
/// one-block conv, whose bias pass would otherwise run on one thread while the others wait).
///
/// # Safety
/// `ob` addresses `bias.len()` rows of `n` elements, columns `c0..c0+nb` written by nobody else meanwhile.
unsafe fn add_bias_rows(ob: *mut f32, bias: &[f32], n: usize, (c0, nb): (usize, usize), par: bool) {
    use rayon::prelude::*;
    let ob = SharedPtr(ob);
    let add = |o: usize| {
        // SAFETY: row o's columns c0..c0+nb, which only this call of `add` touches.
        let row = unsafe { std::slice::from_raw_parts_mut({ &ob }.0.add(o * n + c0), nb) };
        let b = bias[o];
        row.iter_mut().for_each(|v| *v += b);
    };
    if par && rayon::current_num_threads() > 1 && bias.len() * nb >= PAR_ELEMENTS {
        (0..bias.len())
            .into_par_iter()
            .with_min_len(4)
            .for_each(add);
    } else {
        (0..bias.len()).for_each(add);
    }
}

/// One column block of dW: `dWᵀ [rows, Co] += lhs [rows, nb] · dY_b[:, c0..c0+nb]ᵀ`.
///
/// # Safety
/// `dwt` addresses `rows × Co` elements no other thread writes; `lhs` addresses `rows × nb`.
unsafe fn dw_block(
    sh: &SpatialShape,
    lhs: Mat,
    dyb: &[f32],
    dwt: *mut f32,
    (c0, nb): (usize, usize),
    in_items: bool,
) {
    let (n, rows) = (sh.n_out(), sh.rows());
    unsafe {
        mm_with(
            rows,
            sh.co,
            nb,
            dwt,
            sh.co as isize,
            1,
            true,
            lhs,
            Mat {
                ptr: dyb.as_ptr().add(c0),
                rs: 1,
                cs: n as isize,
            },
            item_gemm(in_items, rows, sh.co, nb),
        );
    }
}

/// One column block of the stride-1 dx, a conv of dY with the flipped kernel (`dsh`: Co → Ci):
/// `dx_b[:, c0..c0+nb] = W̃ [Ci, Co·k·k] · im2col(dY_b) [Co·k·k, nb]`.
///
/// # Safety
/// `dxb` is batch item b's `[Ci, n]` gradient, columns `c0..c0+nb` written by this call only; `dycols` holds
/// `Co·k·k × nb` elements.
unsafe fn dx_block(
    dsh: &SpatialShape,
    wf: &[f32],
    dycols: &[f32],
    dxb: *mut f32,
    (c0, nb): (usize, usize),
    in_items: bool,
) {
    let (kk, n) = (dsh.rows(), dsh.n_out());
    unsafe {
        mm_with(
            dsh.co,
            nb,
            kk,
            dxb.add(c0),
            n as isize,
            1,
            false,
            Mat {
                ptr: wf.as_ptr(),
                rs: kk as isize,
                cs: 1,
            },
            Mat {
                ptr: dycols.as_ptr(),
                rs: nb as isize,
                cs: 1,
            },
            item_gemm(in_items, dsh.co, nb, kk),
        );
    }
}

/// Per-frame k×k conv (stride `s`, padding k/2): `[B, Ci, F, H, W]` → `[B, Co, F, Ho, Wo]`.
/// The im2col matrix is built and multiplied one column block at a time ([`Blocking`]).
/// The 3×3 stride-1 convs with many channels run Winograd's F(m×m, 3×3) instead ([`winograd::choose`]).
pub fn spatial_forward(sh: &SpatialShape, x: &[f32], w: &[f32], bias: &[f32]) -> Vec<f32> {
    if let Some(tf) = winograd::choose(sh) {
        assert_eq!(bias.len(), sh.co, "spatial conv: bias length");
        return winograd::forward(tf, sh, x, w, Some(bias), winograd::DEFAULT_BYTES);
    }
    spatial_forward_with(sh, x, w, bias, Blocking::DEFAULT)
}

/// [`spatial_forward`] with a given blocking (the result does not depend on it beyond rounding).
pub fn spatial_forward_with(
    sh: &SpatialShape,
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    bl: Blocking,
) -> Vec<f32> {
    assert_eq!(x.len(), sh.x_len(), "spatial conv: input length");
    assert_eq!(w.len(), sh.co * sh.rows(), "spatial conv: weight length");
    assert_eq!(bias.len(), sh.co, "spatial conv: bias length");
    let (n, rows, wo) = (sh.n_out(), sh.rows(), sh.wo());
    let block_list = blocks(sh, rows, sh.co, bl);
    if !sh.is_pointwise() && item_parallel(sh.b * block_list.len()) {
        return spatial_forward_items(sh, x, w, bias, &block_list);
    }
    let mut out = super::zeroed(sh.out_len());
    let mut cols = block_scratch(sh, rows, &block_list);
    let x_per_b = sh.ci * sh.f * sh.h * sh.w;
    for bi in 0..sh.b {
        let xb = &x[bi * x_per_b..][..x_per_b];
        let ob = &mut out[bi * sh.co * n..][..sh.co * n];
        // out_b [Co, cols] = W [Co, rows] · im2col [rows, cols] + bias, one column block at a time.
        for &(g0, g1) in &block_list {
            let (c0, nb) = (g0 * wo, (g1 - g0) * wo);
            let rhs = if sh.is_pointwise() {
                Mat {
                    ptr: xb.as_ptr(),
                    rs: n as isize,
                    cs: 1,
                }
            } else {
                im2col_block_split(sh, xb, (g0, g1), &mut cols[..rows * nb]);
                Mat {
                    ptr: cols.as_ptr(),
                    rs: nb as isize,
                    cs: 1,
                }
            };
            // SAFETY: `ob` is this batch item's output; `rhs` views `xb` or `cols`.
            unsafe { forward_block(sh, w, bias, rhs, ob.as_mut_ptr(), (c0, nb), false) };
        }
    }
    out
}

/// [`spatial_forward_with`] with its (batch item, block) work items spread over the pool's threads
/// ([`item_parallel`]); the same products, so the same result bit for bit.
fn spatial_forward_items(
    sh: &SpatialShape,
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    block_list: &[(usize, usize)],
) -> Vec<f32> {
    use rayon::prelude::*;
    let (n, rows, wo) = (sh.n_out(), sh.rows(), sh.wo());
    let x_per_b = sh.ci * sh.f * sh.h * sh.w;
    let mut out = Vec::<f32>::with_capacity(sh.out_len());
    let out_p = SharedPtr(out.as_mut_ptr());
    work_items(sh.b, block_list)
        .into_par_iter()
        .for_each(|(bi, (g0, g1))| {
            let (c0, nb) = (g0 * wo, (g1 - g0) * wo);
            let xb = &x[bi * x_per_b..][..x_per_b];
            let mut cols = Scratch::new(rows * nb);
            im2col_block(sh, xb, (g0, g1), &mut cols);
            let rhs = Mat {
                ptr: cols.as_ptr(),
                rs: nb as isize,
                cs: 1,
            };
            // SAFETY: item (bi, block) writes columns c0..c0+nb of every row of batch item bi's output,
            // which no other item writes; the buffer has room for all of them.
            unsafe {
                let ob = { out_p }.0.add(bi * sh.co * n);
                forward_block(sh, w, bias, rhs, ob, (c0, nb), true);
            }
        });
    // SAFETY: the items together wrote every element (every column block of every row of every batch item).
    unsafe { out.set_len(sh.out_len()) };
    out
}

/// The stride-1 dx as a conv of dY (`Co → Ci`): the flipped kernel, that conv's shape and its column blocks.
fn transposed(
    sh: &SpatialShape,
    w: &[f32],
    bl: Blocking,
) -> (Vec<f32>, SpatialShape, Vec<(usize, usize)>) {
    let dsh = SpatialShape {
        ci: sh.co,
        co: sh.ci,
        ..*sh
    };
    let dblocks = blocks(&dsh, dsh.rows(), sh.ci, bl);
    (flipped_kernel(sh, w), dsh, dblocks)
}

/// Elements below which a bias pass stays on the calling thread (a fork and join costs about as much as
/// adding this many floats).
const PAR_ELEMENTS: usize = 1 << 16;

/// The bias gradient of a `[B, C, n]` output gradient: `db[o] = Σ_b Σ_j dY[b, o, j]`, batch items added in
/// order. One channel per task when the pool has several threads; each channel's sum is the same at any
/// thread count.
///
/// Each row is summed element by element, one dependent add after another. 16 interleaved partial sums
/// would vectorise, but they change the last bits of every gradient. Then a run saved by an older version
/// would no longer resume to that version's losses and gradient norms bit for bit
/// (`tests/it/train_runs.rs`), for a pass that takes about 1% of a Bridge step.
fn bias_grad(dy: &[f32], b: usize, c: usize, n: usize) -> Vec<f32> {
    crate::kernels::map_indices(c, dy.len() >= PAR_ELEMENTS, |o| {
        (0..b).fold(0.0f32, |acc, bi| {
            acc + dy[(bi * c + o) * n..][..n].iter().sum::<f32>()
        })
    })
}

/// The kernel of the transposed conv (stride 1): `W̃[i, (o, ey, ex)] = W[o, i, k−1−ey, k−1−ex]`, `[Ci, Co·k·k]`.
/// A copy, split over the pool's threads by input channel.
fn flipped_kernel(sh: &SpatialShape, w: &[f32]) -> Vec<f32> {
    use rayon::prelude::*;
    let k = sh.k;
    let mut wf = vec![0.0f32; sh.ci * sh.co * k * k];
    let fill = |(i, wfi): (usize, &mut [f32])| {
        for o in 0..sh.co {
            for ey in 0..k {
                for ex in 0..k {
                    wfi[(o * k + ey) * k + ex] =
                        w[((o * sh.ci + i) * k + (k - 1 - ey)) * k + (k - 1 - ex)];
                }
            }
        }
    };
    if rayon::current_num_threads() > 1 {
        wf.par_chunks_mut(sh.co * k * k).enumerate().for_each(fill);
    } else {
        wf.chunks_mut(sh.co * k * k).enumerate().for_each(fill);
    }
    wf
}

/// Gradients of [`spatial_forward`]: `(dx, dw, dbias)` given the output gradient `dy`.
/// `dx` is `None` when `need_dx` is false (the input needs no gradient).
///
/// - `dW = Σ_b dY_b · cols_bᵀ`, computed as `dWᵀ = cols_b · dY_bᵀ` (the transposed operand
///   gemm has to pack is then `dY`, 9·Ci/Co times smaller than `cols`), block by block;
/// - `dx` for stride 1 is the "full" correlation of `dY` with the flipped kernel:
///   `dx_b = W̃ · im2col(dY_b)` with `W̃[i, (o, ey, ex)] = W[o, i, k−1−ey, k−1−ex]` (a long-K
///   gemm, no scatter); for stride > 1 it is `col2im(Wᵀ · dY_b)`;
/// - the 3×3 stride-1 convs with many channels take Winograd's adjoint ([`winograd::backward`]).
pub fn spatial_backward(
    sh: &SpatialShape,
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    need_dx: bool,
) -> (Option<Vec<f32>>, Vec<f32>, Vec<f32>) {
    if let Some(tf) = winograd::choose(sh) {
        let (dx, dw) = winograd::backward(tf, sh, x, w, dy, need_dx, winograd::DEFAULT_BYTES);
        return (dx, dw, bias_grad(dy, sh.b, sh.co, sh.n_out()));
    }
    spatial_backward_with(sh, x, w, dy, need_dx, Blocking::DEFAULT)
}

/// [`spatial_backward`] with a given blocking.
pub fn spatial_backward_with(
    sh: &SpatialShape,
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    need_dx: bool,
    bl: Blocking,
) -> (Option<Vec<f32>>, Vec<f32>, Vec<f32>) {
    assert_eq!(
        dy.len(),
        sh.out_len(),
        "spatial conv backward: gradient length"
    );
    let (n, rows, wo) = (sh.n_out(), sh.rows(), sh.wo());
    let x_per_b = sh.ci * sh.f * sh.h * sh.w;
    let mut dwt = vec![0.0f32; rows * sh.co];
    let mut dx = need_dx.then(|| super::zeroed(sh.x_len()));
    let im2 = !sh.is_pointwise();
    let block_list = blocks(sh, rows, sh.co, bl);
    // The stride-2 convs' dx is a scatter-add (col2im) whose blocks overlap: those stay serial.
    if im2 && (!need_dx || sh.s == 1) && item_parallel(sh.b * block_list.len()) {
        return spatial_backward_items(sh, x, w, dy, need_dx, bl, &block_list);
    }
    let db = bias_grad(dy, sh.b, sh.co, n);
    let mut cols = block_scratch(sh, rows, &block_list);
    // The transposed conv of dY (stride 1): a conv Co → Ci with the flipped kernel.
    let mut flipped = (need_dx && im2 && sh.s == 1).then(|| {
        let (wf, dsh, dblocks) = transposed(sh, w, bl);
        let buf = block_scratch(&dsh, dsh.rows(), &dblocks);
        (wf, dsh, dblocks, buf)
    });
    let mut dcols = if need_dx && flipped.is_none() {
        block_scratch(sh, rows, &block_list)
    } else {
        Scratch::new(0)
    };
    let wt = Mat {
        ptr: w.as_ptr(),
        rs: 1,
        cs: rows as isize,
    };
    for bi in 0..sh.b {
        let xb = &x[bi * x_per_b..][..x_per_b];
        let dyb = &dy[bi * sh.co * n..][..sh.co * n];
        // dWᵀ [rows, Co] += cols_b [rows, N] · dY_bᵀ [N, Co], one column block (a slice of N) at a time.
        for &(g0, g1) in &block_list {
            let (c0, nb) = (g0 * wo, (g1 - g0) * wo);
            let lhs = if im2 {
                im2col_block_split(sh, xb, (g0, g1), &mut cols[..rows * nb]);
                Mat {
                    ptr: cols.as_ptr(),
                    rs: nb as isize,
                    cs: 1,
                }
            } else {
                Mat {
                    ptr: xb.as_ptr(),
                    rs: n as isize,
                    cs: 1,
                }
            };
            // SAFETY: `dwt` is this call's; `lhs` views `cols` or `xb`.
            unsafe { dw_block(sh, lhs, dyb, dwt.as_mut_ptr(), (c0, nb), false) };
        }
        let Some(dx) = dx.as_mut() else {
            continue;
        };
        let dxb = &mut dx[bi * x_per_b..][..x_per_b];
        if let Some((wf, dsh, dblocks, dycols)) = flipped.as_mut() {
            // dx_b [Ci, N] = W̃ [Ci, Co·k·k] · im2col(dY_b) [Co·k·k, N]  (stride 1: N = F·H·W)
            let kk = dsh.rows();
            for &(g0, g1) in dblocks.iter() {
                let (c0, nb) = (g0 * dsh.wo(), (g1 - g0) * dsh.wo());
                im2col_block_split(dsh, dyb, (g0, g1), &mut dycols[..kk * nb]);
                // SAFETY: `dxb` is this batch item's gradient; `dycols` holds the block.
                unsafe { dx_block(dsh, wf, dycols, dxb.as_mut_ptr(), (c0, nb), false) };
            }
            continue;
        }
        // dcols [rows, cols] = Wᵀ [rows, Co] · dY_b [Co, cols], then col2im; pointwise: straight
        // into dx_b.
        for &(g0, g1) in &block_list {
            let (c0, nb) = (g0 * wo, (g1 - g0) * wo);
            let (dst, dst_rs) = if im2 {
                (dcols.as_mut_ptr(), nb)
            } else {
                (dxb.as_mut_ptr(), n)
            };
            unsafe {
                mm(
                    rows,
                    nb,
                    sh.co,
                    dst,
                    dst_rs as isize,
                    1,
                    false,
                    wt,
                    Mat {
                        ptr: dyb.as_ptr().add(c0),
                        rs: n as isize,
                        cs: 1,
                    },
                );
            }
            if im2 {
                col2im_block_split(sh, &dcols[..rows * nb], (g0, g1), dxb);
            }
        }
    }
    (dx, transpose_dw(sh, &dwt), db)
}

/// [`spatial_backward_with`] with its work items spread over the pool's threads ([`item_parallel`]), for a
/// conv with an im2col and (when `need_dx`) stride 1.
///
/// `dx` is the flipped-kernel conv of `dY`, column block by column block as in the serial pass, each block
/// written by one item. `dWᵀ` is a sum over every item; the items are cut into one contiguous group per
/// thread, each group accumulates its own `dWᵀ` in item order, and the groups' sums are added in group
/// order. So at a given thread count the result is the same on every run; at another thread count the
/// summation order (and the last bits) differ.
fn spatial_backward_items(
    sh: &SpatialShape,
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    need_dx: bool,
    bl: Blocking,
    block_list: &[(usize, usize)],
) -> (Option<Vec<f32>>, Vec<f32>, Vec<f32>) {
    use rayon::prelude::*;
    let (n, rows, wo) = (sh.n_out(), sh.rows(), sh.wo());
    let x_per_b = sh.ci * sh.f * sh.h * sh.w;
    let db = bias_grad(dy, sh.b, sh.co, n);
    let items = work_items(sh.b, block_list);
    let groups = rayon::current_num_threads().min(items.len()).max(1);
    let per = items.len().div_ceil(groups);
    let partials: Vec<Vec<f32>> = items
        .par_chunks(per)
        .map(|chunk| {
            let mut dwt = vec![0.0f32; rows * sh.co];
            let widest = chunk.iter().map(|(_, (g0, g1))| g1 - g0).max().unwrap_or(0) * wo;
            let mut cols = Scratch::new(rows * widest);
            for &(bi, (g0, g1)) in chunk {
                let (c0, nb) = (g0 * wo, (g1 - g0) * wo);
                let xb = &x[bi * x_per_b..][..x_per_b];
                let dyb = &dy[bi * sh.co * n..][..sh.co * n];
                im2col_block(sh, xb, (g0, g1), &mut cols[..rows * nb]);
                let lhs = Mat {
                    ptr: cols.as_ptr(),
                    rs: nb as isize,
                    cs: 1,
                };
                // SAFETY: `dwt` is this group's own; the views lie inside `cols` and `dy`.
                unsafe { dw_block(sh, lhs, dyb, dwt.as_mut_ptr(), (c0, nb), true) };
            }
            dwt
        })
        .collect();
    let mut partials = partials.into_iter();
    let mut dwt = partials
        .next()
        .unwrap_or_else(|| vec![0.0f32; rows * sh.co]);
    for p in partials {
        dwt.par_chunks_mut(1 << 14)
            .zip(p.par_chunks(1 << 14))
            .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(a, b)| *a += b));
    }
    let dx = need_dx.then(|| {
        let (wf, dsh, dblocks) = transposed(sh, w, bl);
        let kk = dsh.rows();
        let mut dx = Vec::<f32>::with_capacity(sh.x_len());
        let dx_p = SharedPtr(dx.as_mut_ptr());
        work_items(sh.b, &dblocks)
            .into_par_iter()
            .for_each(|(bi, (g0, g1))| {
                let (c0, nb) = (g0 * dsh.wo(), (g1 - g0) * dsh.wo());
                let dyb = &dy[bi * sh.co * n..][..sh.co * n];
                let mut dycols = Scratch::new(kk * nb);
                im2col_block(&dsh, dyb, (g0, g1), &mut dycols);
                // SAFETY: item (bi, block) writes columns c0..c0+nb of every row of dx_b, and nothing else.
                unsafe {
                    let dxb = { dx_p }.0.add(bi * x_per_b);
                    dx_block(&dsh, &wf, &dycols, dxb, (c0, nb), true);
                }
            });
        // SAFETY: stride 1, so dx_b has the output's N columns per row, all written by the items.
        unsafe { dx.set_len(sh.x_len()) };
        dx
    });
    (dx, transpose_dw(sh, &dwt), db)
}

/// `dW [Co, rows] = (dWᵀ)ᵀ`, a row of `dW` per task when the pool has several threads (a copy: the same
/// values at any thread count).
fn transpose_dw(sh: &SpatialShape, dwt: &[f32]) -> Vec<f32> {
    use rayon::prelude::*;
    let rows = sh.rows();
    let mut dw = vec![0.0f32; sh.co * rows];
    let fill = |(o, row): (usize, &mut [f32])| {
        for (r, d) in row.iter_mut().enumerate() {
            *d = dwt[r * sh.co + o];
        }
    };
    if rayon::current_num_threads() > 1 {
        dw.par_chunks_mut(rows).enumerate().for_each(fill);
    } else {
        dw.chunks_mut(rows).enumerate().for_each(fill);
    }
    dw
}

/// Shape of a temporal conv: `x [b, c, f, p]`, weight `[c, c, kt]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TemporalShape {
    /// Batch.
    pub b: usize,
    /// Channels (in = out).
    pub c: usize,
    /// Frames.
    pub f: usize,
    /// Pixels per frame (`H·W`).
    pub p: usize,
    /// Temporal kernel size (odd).
    pub kt: usize,
}

impl TemporalShape {
    /// Elements of input and output.
    pub fn len(&self) -> usize {
        self.b * self.c * self.f * self.p
    }
    /// True when the tensor is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// For tap `t`: the first output frame, the first input frame and the number of frames.
    fn tap(&self, t: usize) -> Option<(usize, usize, usize)> {
        let pad = self.kt / 2;
        let (f0, g0) = if t >= pad { (0, t - pad) } else { (pad - t, 0) };
        let len = self.f.saturating_sub(f0.max(g0));
        (len > 0).then_some((f0, g0, len))
    }
}

/// Conv1d over frames at every pixel: `out[o, f] = bias[o] + Σ_t Σ_i w[o, i, t]·x[i, f + t − kt/2]`.
pub fn temporal_forward(sh: &TemporalShape, x: &[f32], w: &[f32], bias: &[f32]) -> Vec<f32> {
    assert_eq!(x.len(), sh.len(), "temporal conv: input length");
    assert_eq!(w.len(), sh.c * sh.c * sh.kt, "temporal conv: weight length");
    let (c, fp, kt) = (sh.c, sh.f * sh.p, sh.kt);
    // The bias first (the taps accumulate onto it), row by row on the pool's threads: on one thread this
    // pass and its page faults took a tenth of the temporal conv while the other threads waited.
    let mut out = super::filled_rows(sh.len(), fp, |j| bias[j % c]);
    // out_b[:, f0..f0+len] += W_t [C, C] · x_b[:, g0..g0+len]
    let w_t = |t: usize| Mat {
        ptr: w[t..].as_ptr(),
        rs: (c * kt) as isize,
        cs: kt as isize,
    };
    temporal_taps(sh, x, &mut out, temporal_column_split(sh), w_t, |t| {
        sh.tap(t)
    });
    out
}

/// Into how many output-column parts the temporal conv's tap products (the forward, and dx) are split across
/// the pool's threads, or `None` for gemm's own split (one thread, or a conv too small to pay for it).
///
/// Why: each tap is a `C × C` weight times a `C × F·P` slab of frames, a short-`k` product that gemm's own
/// split divided unevenly (the Bridge preset's 160-channel conv ran 1.4× faster on two threads, not 2×) and
/// forks and joins once per tap. One range of output columns per thread, all taps of it in tap order with a
/// single-threaded gemm each, does every output element's sum in the serial order: the same result at any
/// thread count.
fn temporal_column_split(sh: &TemporalShape) -> Option<usize> {
    let t = rayon::current_num_threads();
    let products = sh.f * sh.p;
    (t > 1 && sh.c * sh.c * products >= 1 << 21 && products >= 64 * t).then_some(t)
}

/// `dst_b[:, d0·P + j] += A_t · src_b[:, s0·P + j]` for `j` in `0..len·P`, for every tap `t` with
/// `span(t) = Some((d0, s0, len))` and every batch item, `A_t = lhs(t)` (`C × C`), in batch and tap order.
///
/// With `split = Some(parts)` ([`temporal_column_split`]) the destination's columns are cut into `parts`
/// ranges (multiples of 16 floats, so no two threads share a cache line), each range's products on one
/// thread with a single-threaded gemm; with `None`, one range and gemm's own parallelism. Either way each
/// element's sum is in the same order.
fn temporal_taps(
    sh: &TemporalShape,
    src: &[f32],
    dst: &mut [f32],
    split: Option<usize>,
    lhs: impl Fn(usize) -> Mat + Sync,
    span: impl Fn(usize) -> Option<(usize, usize, usize)> + Sync,
) {
    use rayon::prelude::*;
    let (c, fp, p) = (sh.c, sh.f * sh.p, sh.p);
    let parts = split.unwrap_or(1);
    let edge = |j: usize| {
        if j == parts {
            fp
        } else {
            (fp * j / parts) & !15
        }
    };
    let dst_p = SharedPtr(dst.as_mut_ptr());
    let part = |j: usize| {
        let (a, b) = (edge(j), edge(j + 1));
        for bi in 0..sh.b {
            for t in 0..sh.kt {
                let Some((d0, s0, len)) = span(t) else {
                    continue;
                };
                // This tap's destination columns, cut to the part's.
                let (lo, hi) = (a.max(d0 * p), b.min((d0 + len) * p));
                if lo >= hi {
                    continue;
                }
                let k0 = lo - d0 * p;
                // SAFETY: part j writes columns a..b of every row of dst, which no other part writes; the
                // source view lies inside batch item bi's [C, F·P] (column s0·P + k0 + (hi − lo) ≤ F·P).
                unsafe {
                    mm_with(
                        c,
                        hi - lo,
                        c,
                        { &dst_p }.0.add(bi * c * fp + lo),
                        fp as isize,
                        1,
                        true,
                        lhs(t),
                        Mat {
                            ptr: src.as_ptr().add(bi * c * fp + s0 * p + k0),
                            rs: fp as isize,
                            cs: 1,
                        },
                        match split {
                            Some(_) => Parallelism::None,
                            None => parallelism(c, hi - lo, c),
                        },
                    );
                }
            }
        }
    };
    match split {
        Some(_) => (0..parts).into_par_iter().for_each(part),
        None => part(0),
    }
}

/// `dW[:, :, t] += dY_b[:, f0 + k0/P..] · x_b[:, g0 + k0/P..]ᵀ` over the products `k0..k1` of tap `t`'s
/// sum (`m = o, n = i, k = len·P`; frame `f` at pixel `p` is product `(f − f0)·P + p`, so a range of
/// products is a range of memory in every row). `par` overrides gemm's own parallelism.
///
/// # Safety
/// `xb` and `dyb` are one batch item's `[C, F·P]`; `k0..k1` lies inside tap `t`'s `len·P` products.
unsafe fn temporal_dw_product(
    sh: &TemporalShape,
    xb: &[f32],
    dyb: &[f32],
    dw: &mut [f32],
    t: usize,
    (k0, k1): (usize, usize),
    par: Option<Parallelism>,
) {
    let (c, fp, kt) = (sh.c, sh.f * sh.p, sh.kt);
    let Some((f0, g0, _)) = sh.tap(t) else {
        return;
    };
    let (m, n, k) = (c, c, k1 - k0);
    unsafe {
        mm_with(
            m,
            n,
            k,
            dw.as_mut_ptr().add(t),
            (c * kt) as isize,
            kt as isize,
            true,
            Mat {
                ptr: dyb.as_ptr().add(f0 * sh.p + k0),
                rs: fp as isize,
                cs: 1,
            },
            Mat {
                ptr: xb.as_ptr().add(g0 * sh.p + k0),
                rs: 1,
                cs: fp as isize,
            },
            par.unwrap_or_else(|| parallelism(m, n, k)),
        );
    }
}

/// Into how many parts the temporal dW's long sum is split across the pool's threads, or `None` for gemm's
/// own split (one thread, or a conv too small to pay for it).
///
/// Why: dW is a `C × C` product over `F·P` pixels (160 × 160 over 24 576 for the bridge preset); gemm splits
/// the `C × C` output between threads, which leaves most of them idle on a matrix that small. Parts of the
/// pixel sum, one per thread, each summed into a dW of its own and added in order, keep every thread busy.
/// The sum's order then depends on the thread count: the same bits on every run at one count, and within
/// rounding of one thread's.
fn temporal_dw_split(sh: &TemporalShape) -> Option<usize> {
    let t = rayon::current_num_threads();
    let products = sh.f * sh.p;
    (t > 1 && sh.c * sh.c * products >= 1 << 21 && products >= 2 * t).then_some(t)
}

/// dW of every batch item and tap, its pixel sums split into `parts` contiguous ranges summed on separate
/// threads ([`temporal_dw_split`]), then added in part order.
fn temporal_dw_parts(sh: &TemporalShape, x: &[f32], dy: &[f32], parts: usize) -> Vec<f32> {
    use rayon::prelude::*;
    let (c, fp, kt) = (sh.c, sh.f * sh.p, sh.kt);
    let partial: Vec<Vec<f32>> = (0..parts)
        .into_par_iter()
        .map(|j| {
            let mut dw = vec![0.0f32; c * c * kt];
            for bi in 0..sh.b {
                let xb = &x[bi * c * fp..][..c * fp];
                let dyb = &dy[bi * c * fp..][..c * fp];
                for t in 0..kt {
                    let Some((_, _, len)) = sh.tap(t) else {
                        continue;
                    };
                    let n = len * sh.p;
                    let range = (n * j / parts, n * (j + 1) / parts);
                    // SAFETY: the range lies inside tap t's products of batch item bi.
                    unsafe {
                        temporal_dw_product(sh, xb, dyb, &mut dw, t, range, Some(Parallelism::None))
                    };
                }
            }
            dw
        })
        .collect();
    let mut parts = partial.into_iter();
    let mut dw = parts.next().unwrap_or_else(|| vec![0.0f32; c * c * kt]);
    for p in parts {
        dw.iter_mut().zip(&p).for_each(|(a, b)| *a += b);
    }
    dw
}

/// Gradients of [`temporal_forward`]: `(dx, dw, dbias)`; `dx` only when `need_dx`.
pub fn temporal_backward(
    sh: &TemporalShape,
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    need_dx: bool,
) -> (Option<Vec<f32>>, Vec<f32>, Vec<f32>) {
    assert_eq!(
        dy.len(),
        sh.len(),
        "temporal conv backward: gradient length"
    );
    let (c, fp, kt) = (sh.c, sh.f * sh.p, sh.kt);
    let db = bias_grad(dy, sh.b, c, fp);
    let mut dx = need_dx.then(|| super::zeroed(sh.len()));
    let dw_split = temporal_dw_split(sh);
    let mut dw = match dw_split {
        Some(parts) => temporal_dw_parts(sh, x, dy, parts),
        None => vec![0.0f32; c * c * kt],
    };
    if let Some(dx) = dx.as_mut() {
        // dx_b[:, g0..] += W_tᵀ [C(i), C(o)] · dY_b[:, f0..]
        let wt_t = |t: usize| Mat {
            ptr: w[t..].as_ptr(),
            rs: kt as isize,
            cs: (c * kt) as isize,
        };
        temporal_taps(sh, dy, dx, temporal_column_split(sh), wt_t, |t| {
            sh.tap(t).map(|(f0, g0, len)| (g0, f0, len))
        });
    }
    if dw_split.is_none() {
        for bi in 0..sh.b {
            let xb = &x[bi * c * fp..][..c * fp];
            let dyb = &dy[bi * c * fp..][..c * fp];
            for t in 0..kt {
                let Some((_, _, len)) = sh.tap(t) else {
                    continue;
                };
                // SAFETY: the views stay inside batch item bi's x and dY and dW's tap t.
                unsafe { temporal_dw_product(sh, xb, dyb, &mut dw, t, (0, len * sh.p), None) };
            }
        }
    }
    (dx, dw, db)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct-loop reference of the spatial conv (the definition, no im2col).
    fn spatial_ref(sh: &SpatialShape, x: &[f32], w: &[f32], bias: &[f32]) -> Vec<f32> {
        let (ho, wo, p) = (sh.ho(), sh.wo(), sh.pad() as isize);
        let mut out = vec![0.0f32; sh.out_len()];
        for b in 0..sh.b {
            for o in 0..sh.co {
                for f in 0..sh.f {
                    for oy in 0..ho {
                        for ox in 0..wo {
                            let mut acc = bias[o] as f64;
                            for i in 0..sh.ci {
                                for dy in 0..sh.k {
                                    for dx in 0..sh.k {
                                        let iy = (oy * sh.s + dy) as isize - p;
                                        let ix = (ox * sh.s + dx) as isize - p;
                                        if iy < 0
                                            || ix < 0
                                            || iy >= sh.h as isize
                                            || ix >= sh.w as isize
                                        {
                                            continue;
                                        }
                                        let xv = x[(((b * sh.ci + i) * sh.f + f) * sh.h
                                            + iy as usize)
                                            * sh.w
                                            + ix as usize];
                                        let wv = w[((o * sh.ci + i) * sh.k + dy) * sh.k + dx];
                                        acc += (xv * wv) as f64;
                                    }
                                }
                            }
                            out[(((b * sh.co + o) * sh.f + f) * ho + oy) * wo + ox] = acc as f32;
                        }
                    }
                }
            }
        }
        out
    }

    use crate::kernels::test_values as lcg;

    /// `db[o] = Σ_b Σ_j dy[b, o, j]` in f64.
    fn bias_ref(dy: &[f32], b: usize, c: usize, n: usize) -> Vec<f32> {
        (0..c)
            .map(|o| {
                (0..b)
                    .flat_map(|bi| &dy[(bi * c + o) * n..][..n])
                    .map(|v| f64::from(*v))
                    .sum::<f64>() as f32
            })
            .collect()
    }

    fn dot(a: &[f32], b: &[f32]) -> f64 {
        a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum()
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    // Stride 1 with k = 3 and k = 5 (a kernel wider than the image: rows and columns only partly valid, and
    // one-pixel planes), the cases of `shifted_rows`; stride 2 with k = 3 and 5, and with k = 5 on a
    // one-pixel-wide plane (taps with no valid column at all); a pointwise conv.
    const SHAPES: [SpatialShape; 8] = [
        SpatialShape {
            b: 1,
            ci: 2,
            f: 2,
            h: 3,
            w: 4,
            co: 3,
            k: 5,
            s: 1,
        },
        SpatialShape {
            b: 1,
            ci: 2,
            f: 1,
            h: 1,
            w: 6,
            co: 2,
            k: 3,
            s: 1,
        },
        SpatialShape {
            b: 1,
            ci: 1,
            f: 2,
            h: 1,
            w: 1,
            co: 2,
            k: 5,
            s: 1,
        },
        SpatialShape {
            b: 2,
            ci: 3,
            f: 2,
            h: 5,
            w: 7,
            co: 4,
            k: 3,
            s: 1,
        },
        SpatialShape {
            b: 1,
            ci: 2,
            f: 3,
            h: 6,
            w: 5,
            co: 3,
            k: 3,
            s: 2,
        },
        SpatialShape {
            b: 2,
            ci: 4,
            f: 1,
            h: 3,
            w: 4,
            co: 5,
            k: 1,
            s: 1,
        },
        SpatialShape {
            b: 1,
            ci: 2,
            f: 2,
            h: 7,
            w: 7,
            co: 2,
            k: 5,
            s: 2,
        },
        SpatialShape {
            b: 1,
            ci: 1,
            f: 2,
            h: 2,
            w: 1,
            co: 2,
            k: 5,
            s: 2,
        },
    ];

    /// Column blockings for the tests: one output row per block, two and three rows (blocks that
    /// straddle frames where H is odd), a width that is not a multiple of a row (rounded down to whole
    /// rows), and the default (one block at these sizes).
    fn blockings(sh: &SpatialShape) -> [Blocking; 5] {
        let rows = |n: usize| Blocking {
            bytes: 0,
            min_cols: n,
            per_channel: 0,
        };
        [
            rows(1),
            rows(2 * sh.wo()),
            rows(3 * sh.wo()),
            rows(2 * sh.wo() + 1),
            Blocking::DEFAULT,
        ]
    }

    #[test]
    fn spatial_forward_matches_the_direct_definition() {
        for (i, sh) in SHAPES.iter().enumerate() {
            let x = lcg(sh.x_len(), 1 + i as u64);
            let w = lcg(sh.co * sh.rows(), 7 + i as u64);
            let bias = lcg(sh.co, 9);
            let want = spatial_ref(sh, &x, &w, &bias);
            for bl in blockings(sh) {
                let got = spatial_forward_with(sh, &x, &w, &bias, bl);
                assert!(max_diff(&got, &want) < 1e-5, "{sh:?} {bl:?}");
            }
        }
    }

    #[test]
    fn blocks_cover_every_output_row_once() {
        let sh = SHAPES[3];
        let total = sh.f * sh.ho();
        for bl in blockings(&sh) {
            let b = blocks(&sh, sh.rows(), sh.co, bl);
            assert_eq!(b.first().map(|r| r.0), Some(0), "{bl:?}");
            assert_eq!(b.last().map(|r| r.1), Some(total), "{bl:?}");
            assert!(b.windows(2).all(|w| w[0].1 == w[1].0 && w[0].0 < w[0].1));
        }
        // Each bound counts: bytes, min_cols, per_channel·m (here m = 4: 8 columns, one 7-wide row).
        let by = |bytes, min_cols, per_channel| {
            blocks(
                &sh,
                sh.rows(),
                sh.co,
                Blocking {
                    bytes,
                    min_cols,
                    per_channel,
                },
            )
            .len()
        };
        assert_eq!(by(0, 1, 0), total);
        assert_eq!(by(4 * sh.rows() * 14, 1, 0), total / 2);
        assert_eq!(by(0, 21, 0), total.div_ceil(3));
        assert_eq!(by(0, 1, 4), total.div_ceil(2));
    }

    /// The backward pass is the adjoint: ⟨dy, J·v⟩ = ⟨Jᵀ·dy, v⟩ for the input and the weight,
    /// and the bias gradient is the sum of dy per channel.
    #[test]
    fn spatial_backward_is_the_adjoint_of_forward() {
        for (i, sh) in SHAPES.iter().enumerate() {
            let x = lcg(sh.x_len(), 11 + i as u64);
            let w = lcg(sh.co * sh.rows(), 13 + i as u64);
            let zero_b = vec![0.0; sh.co];
            let dy = lcg(sh.out_len(), 17 + i as u64);
            let (dx, dw, db) = spatial_backward(sh, &x, &w, &dy, true);
            let dx = dx.expect("dx requested");
            // Every blocking gives the same gradients (up to the rounding of the block sums).
            for bl in blockings(sh) {
                let (dx2, dw2, db2) = spatial_backward_with(sh, &x, &w, &dy, true, bl);
                assert!(max_diff(&dx, &dx2.expect("dx")) < 1e-5, "{sh:?} {bl:?} dx");
                assert!(max_diff(&dw, &dw2) < 1e-5, "{sh:?} {bl:?} dw");
                assert_eq!(db, db2);
            }
            // Linear in x for fixed w (and in w for fixed x), so ⟨dy, conv(x, w)⟩ = ⟨dx, x⟩ = ⟨dw, w⟩.
            let y = spatial_forward(sh, &x, &w, &zero_b);
            let lhs = dot(&dy, &y);
            assert!(
                (lhs - dot(&dx, &x)).abs() < 1e-3 * lhs.abs().max(1.0),
                "{sh:?} dx"
            );
            assert!(
                (lhs - dot(&dw, &w)).abs() < 1e-3 * lhs.abs().max(1.0),
                "{sh:?} dw"
            );
            let n = sh.n_out();
            for o in 0..sh.co {
                let want: f32 = (0..sh.b)
                    .map(|b| dy[(b * sh.co + o) * n..][..n].iter().sum::<f32>())
                    .sum();
                assert!((db[o] - want).abs() < 1e-4, "{sh:?} db");
            }
            let (none, dw2, _) = spatial_backward(sh, &x, &w, &dy, false);
            assert!(none.is_none());
            assert_eq!(dw, dw2);
        }
    }

    /// At 1, 2 and 3 threads (the block-parallel path from 2 on): the forward and `dx` are the same bits as
    /// on one thread (the same products, each written by one work item); `dW` is summed in per-thread groups,
    /// so it may differ in the last bits from one thread's (within 1e-5 here) but is the same bits on every
    /// run at one thread count; `db` is the same bits.
    #[test]
    fn spatial_conv_gives_the_same_result_at_any_thread_count() {
        let threads = [1, 2, 3];
        for (i, sh) in SHAPES.iter().enumerate() {
            let x = lcg(sh.x_len(), 21 + i as u64);
            let w = lcg(sh.co * sh.rows(), 23 + i as u64);
            let bias = lcg(sh.co, 25);
            let dy = lcg(sh.out_len(), 27 + i as u64);
            for bl in blockings(sh) {
                for need_dx in [true, false] {
                    let run = |t: usize| {
                        crate::kernels::on_threads(t, || {
                            (
                                spatial_forward_with(sh, &x, &w, &bias, bl),
                                spatial_backward_with(sh, &x, &w, &dy, need_dx, bl),
                            )
                        })
                    };
                    let (y1, (dx1, dw1, db1)) = run(threads[0]);
                    for &t in &threads[1..] {
                        let (y, (dx, dw, db)) = run(t);
                        let again = run(t);
                        assert_eq!(y, y1, "{sh:?} {bl:?} forward at {t} threads");
                        assert_eq!(dx, dx1, "{sh:?} {bl:?} dx at {t} threads");
                        assert_eq!(db, db1, "{sh:?} {bl:?} db at {t} threads");
                        assert!(
                            max_diff(&dw, &dw1) < 1e-5,
                            "{sh:?} {bl:?} dw at {t} threads"
                        );
                        assert_eq!(dw, again.1.1, "{sh:?} {bl:?} dw twice at {t} threads");
                    }
                }
            }
        }
    }

    fn temporal_ref(sh: &TemporalShape, x: &[f32], w: &[f32], bias: &[f32]) -> Vec<f32> {
        let pad = (sh.kt / 2) as isize;
        let mut out = vec![0.0; sh.len()];
        for b in 0..sh.b {
            for o in 0..sh.c {
                for f in 0..sh.f {
                    for p in 0..sh.p {
                        let mut acc = bias[o] as f64;
                        for i in 0..sh.c {
                            for t in 0..sh.kt {
                                let g = f as isize + t as isize - pad;
                                if g < 0 || g >= sh.f as isize {
                                    continue;
                                }
                                acc += (w[(o * sh.c + i) * sh.kt + t]
                                    * x[((b * sh.c + i) * sh.f + g as usize) * sh.p + p])
                                    as f64;
                            }
                        }
                        out[((b * sh.c + o) * sh.f + f) * sh.p + p] = acc as f32;
                    }
                }
            }
        }
        out
    }

    #[test]
    fn temporal_forward_and_backward_match_the_definition() {
        let shapes = [
            TemporalShape {
                b: 2,
                c: 3,
                f: 4,
                p: 5,
                kt: 3,
            },
            TemporalShape {
                b: 1,
                c: 2,
                f: 1,
                p: 3,
                kt: 3,
            },
            TemporalShape {
                b: 1,
                c: 2,
                f: 2,
                p: 2,
                kt: 5,
            },
        ];
        for (i, sh) in shapes.iter().enumerate() {
            let x = lcg(sh.len(), 21 + i as u64);
            let w = lcg(sh.c * sh.c * sh.kt, 23 + i as u64);
            let bias = lcg(sh.c, 29);
            let got = temporal_forward(sh, &x, &w, &bias);
            assert!(
                max_diff(&got, &temporal_ref(sh, &x, &w, &bias)) < 1e-5,
                "{sh:?}"
            );

            let dy = lcg(sh.len(), 31 + i as u64);
            let (dx, dw, db) = temporal_backward(sh, &x, &w, &dy, true);
            let dx = dx.expect("dx requested");
            let y = temporal_forward(sh, &x, &w, &vec![0.0; sh.c]);
            let lhs = dot(&dy, &y);
            assert!(
                (lhs - dot(&dx, &x)).abs() < 1e-3 * lhs.abs().max(1.0),
                "{sh:?} dx"
            );
            assert!(
                (lhs - dot(&dw, &w)).abs() < 1e-3 * lhs.abs().max(1.0),
                "{sh:?} dw"
            );
            let fp = sh.f * sh.p;
            for o in 0..sh.c {
                let want: f32 = (0..sh.b)
                    .map(|b| dy[(b * sh.c + o) * fp..][..fp].iter().sum::<f32>())
                    .sum();
                assert!((db[o] - want).abs() < 1e-4);
            }
        }
    }

    /// Convs with fewer column blocks than threads (many channels on a small image, and stride 2 with dx)
    /// run their blocks one after another with gemm's own split and the im2col / col2im split by channel
    /// ([`im2col_block_split`], [`col2im_block_split`]): at 1, 2 and 3 threads the forward, dx and db are the
    /// same bits, dW within rounding, and the forward matches the direct definition.
    #[test]
    fn convs_of_one_block_split_their_im2col_by_channel_with_the_same_result() {
        let shapes = [
            SpatialShape {
                b: 1,
                ci: 64,
                f: 2,
                h: 16,
                w: 16,
                co: 256,
                k: 3,
                s: 1,
            },
            SpatialShape {
                b: 1,
                ci: 64,
                f: 2,
                h: 24,
                w: 24,
                co: 32,
                k: 3,
                s: 2,
            },
        ];
        for (i, sh) in shapes.iter().enumerate() {
            let per = sh.k * sh.k * sh.f * sh.ho() * sh.wo();
            assert!(
                crate::kernels::on_threads(2, || channel_split(sh.ci, per)).is_some(),
                "{sh:?}: the test must reach the split"
            );
            let blocks = blocks(sh, sh.rows(), sh.co, Blocking::DEFAULT);
            assert!(
                sh.s == 2 || blocks.len() == 1,
                "{sh:?}: one block, so the serial loop runs"
            );
            let x = lcg(sh.x_len(), 61 + i as u64);
            let w = lcg(sh.co * sh.rows(), 63 + i as u64);
            let bias = lcg(sh.co, 65);
            let dy = lcg(sh.out_len(), 67 + i as u64);
            let run = |t: usize| {
                crate::kernels::on_threads(t, || {
                    (
                        spatial_forward(sh, &x, &w, &bias),
                        spatial_backward(sh, &x, &w, &dy, true),
                    )
                })
            };
            let (y1, (dx1, dw1, db1)) = run(1);
            assert!(
                max_diff(&y1, &spatial_ref(sh, &x, &w, &bias)) < 1e-4,
                "{sh:?}: forward against the definition"
            );
            let n = sh.f * sh.ho() * sh.wo();
            assert!(
                max_diff(&db1, &bias_ref(&dy, sh.b, sh.co, n)) < 1e-3,
                "{sh:?}: db against the definition"
            );
            for t in [2, 3] {
                let (y, (dx, dw, db)) = run(t);
                assert_eq!(y, y1, "{sh:?} forward at {t} threads");
                assert_eq!(dx, dx1, "{sh:?} dx at {t} threads");
                assert_eq!(db, db1, "{sh:?} db at {t} threads");
                assert!(max_diff(&dw, &dw1) < 1e-4, "{sh:?} dw at {t} threads");
            }
        }
    }

    /// At 1, 2 and 3 threads: forward, dx and db are the same bits as on one thread (the forward's and dx's
    /// tap products split by output column from 2 threads on, [`temporal_column_split`]); dW, whose pixel
    /// sum is split between the threads ([`temporal_dw_split`]), is within rounding of one thread's (and
    /// against the adjoint identity ⟨dy, y(x)⟩ = ⟨dW, W⟩) and the same bits on every run at one count.
    #[test]
    fn temporal_conv_gives_the_same_result_at_any_thread_count() {
        // The second shape has more channels than gemm's k-block may hold.
        let shapes = [
            TemporalShape {
                b: 2,
                c: 24,
                f: 5,
                p: 900,
                kt: 3,
            },
            TemporalShape {
                b: 1,
                c: 320,
                f: 3,
                p: 70,
                kt: 3,
            },
        ];
        for (i, sh) in shapes.iter().enumerate() {
            let sh = *sh;
            assert!(
                crate::kernels::on_threads(2, || temporal_dw_split(&sh)).is_some()
                    && crate::kernels::on_threads(3, || temporal_column_split(&sh)).is_some(),
                "{sh:?}: the test must reach the split dW and the split taps"
            );
            let x = lcg(sh.len(), 41 + i as u64);
            let w = lcg(sh.c * sh.c * sh.kt, 43 + i as u64);
            let bias = lcg(sh.c, 47);
            let dy = lcg(sh.len(), 53 + i as u64);
            let run = |t: usize| {
                crate::kernels::on_threads(t, || {
                    (
                        temporal_forward(&sh, &x, &w, &bias),
                        temporal_backward(&sh, &x, &w, &dy, true),
                    )
                })
            };
            let (y1, (dx1, dw1, db1)) = run(1);
            assert!(
                max_diff(&y1, &temporal_ref(&sh, &x, &w, &bias)) < 1e-4,
                "{sh:?} forward"
            );
            assert!(
                max_diff(&db1, &bias_ref(&dy, sh.b, sh.c, sh.f * sh.p)) < 1e-3,
                "{sh:?} db"
            );
            let lhs = dot(&dy, &temporal_forward(&sh, &x, &w, &vec![0.0; sh.c]));
            assert!(
                (lhs - dot(dx1.as_ref().unwrap(), &x)).abs() < 1e-3 * lhs.abs().max(1.0),
                "{sh:?} dx against the adjoint"
            );
            for t in [2, 3] {
                let (y, (dx, dw, db)) = run(t);
                assert_eq!(y, y1, "{sh:?} forward at {t} threads");
                assert_eq!(dx, dx1, "{sh:?} dx at {t} threads");
                assert_eq!(db, db1, "{sh:?} db at {t} threads");
                let scale = dw1.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                assert!(
                    max_diff(&dw, &dw1) < 1e-5 * scale,
                    "{sh:?} dw at {t} threads: {} off, largest {scale}",
                    max_diff(&dw, &dw1)
                );
                assert!(
                    (lhs - dot(&dw, &w)).abs() < 1e-3 * lhs.abs().max(1.0),
                    "{sh:?} dw at {t} threads against the adjoint"
                );
                assert_eq!(run(t).1.1, dw, "{sh:?} dw twice at {t} threads");
            }
        }
    }
}
