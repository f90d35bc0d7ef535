//! The Adam step and the gradient norm on host memory (flex), one pass each.
//!
//! Why: with burn tensor ops the optimizer made about ten passes over every parameter (each with a
//! temporary), and reading the tensors out to host vectors and back cost four copies per parameter; with
//! the norm's own passes that was a measurable share of a tiny-preset training step
//! (`docs/benchmarks.md#history-the-model-on-the-cpu`). Here the
//! parameter and both moments are updated in place and the gradient is only read.
//!
//! The arithmetic is torch's, operation for operation (see [`step_one`]); `crate::optim` keeps the
//! tensor-op version for other backends and a test that the two agree bit for bit.

/// The scalars of one Adam step, cast to f32 as torch casts Python doubles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepConsts {
    /// Factor applied to the gradient first (the clip coefficient, 1 when not clipping).
    pub grad_scale: f32,
    /// `1 − β1`, the weight of `exp_avg.lerp_(grad, 1 − β1)`.
    pub lerp_w: f32,
    /// `β2`.
    pub beta2: f32,
    /// `1 − β2`.
    pub one_minus_beta2: f32,
    /// `√(1 − β2^step)`.
    pub bc2_sqrt: f32,
    /// `ε`.
    pub eps: f32,
    /// `−lr / (1 − β1^step)`.
    pub neg_step_size: f32,
}

/// One element of the step: `g ← g·scale` (torch's in-place `grad.mul_(clip_coef)`, exact for 1),
/// the fused lerp rounded once from f64, then f32 `addcmul`, `sqrt`, `div`, `add`, `addcdiv`.
/// Returns `(param, exp_avg, exp_avg_sq)`.
#[inline]
pub fn step_one(p: f32, g: f32, m: f32, v: f32, c: &StepConsts) -> (f32, f32, f32) {
    let g = g * c.grad_scale;
    let diff = g - m;
    let (coef, base) = if c.lerp_w.abs() < 0.5 {
        (c.lerp_w, m)
    } else {
        (c.lerp_w - 1.0, g)
    };
    let m = (f64::from(base) + f64::from(diff) * f64::from(coef)) as f32;
    let v = v * c.beta2 + (g * c.one_minus_beta2) * g;
    let denom = v.sqrt() / c.bc2_sqrt + c.eps;
    (p + (m * c.neg_step_size) / denom, m, v)
}

/// Elements per parallel task of the step: below this a slice is stepped on the calling thread.
const PAR_CHUNK: usize = 1 << 15;

/// The step over whole slices, in place. All four have one length (checked by the caller).
///
/// Element-wise, so splitting it over the pool's threads (large parameters only) changes no bit.
pub fn step(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: &StepConsts) {
    use rayon::prelude::*;
    if rayon::current_num_threads() > 1 && p.len() >= 2 * PAR_CHUNK {
        p.par_chunks_mut(PAR_CHUNK)
            .zip(g.par_chunks(PAR_CHUNK))
            .zip(m.par_chunks_mut(PAR_CHUNK))
            .zip(v.par_chunks_mut(PAR_CHUNK))
            .for_each(|(((p, g), m), v)| step_serial(p, g, m, v, c));
    } else {
        step_serial(p, g, m, v, c);
    }
}

fn step_serial(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: &StepConsts) {
    for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        (*p, *m, *v) = step_one(*p, *g, *m, *v, c);
    }
}

/// [`step`] for a gradient stored transposed: the logical `[a, b]` gradient (row-major like `p`,
/// `m` and `v`) is `gt`, `[b, a]` row-major.
pub fn step_transposed(
    p: &mut [f32],
    gt: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    (a, b): (usize, usize),
    c: &StepConsts,
) {
    assert!(
        p.len() == a * b && gt.len() == a * b && m.len() == a * b && v.len() == a * b,
        "adam step: transposed gradient {a}x{b} against {} elements",
        p.len()
    );
    // Tiles of TI rows by TJ columns: the gradient's tile is transposed into a buffer, then stepped
    // row by row with the contiguous [`step`]. Flat 4×512 tiles beat a strided element-by-element
    // read and squarer tiles (32×32 keeps too many row streams and pages open at once); measurements:
    // docs/benchmarks.md#other-one-off-figures.
    const TI: usize = 4;
    use rayon::prelude::*;
    if rayon::current_num_threads() > 1 && a * b >= 2 * PAR_CHUNK && a > TI {
        // Bands of whole tile rows, stepped independently (element-wise: no bit changes).
        let band = (PAR_CHUNK / b.max(1)).max(1).div_ceil(TI) * TI;
        p.par_chunks_mut(band * b)
            .zip(m.par_chunks_mut(band * b))
            .zip(v.par_chunks_mut(band * b))
            .enumerate()
            .for_each(|(k, ((p, m), v))| {
                let i0 = k * band;
                let rows = p.len() / b;
                transposed_band(p, gt, m, v, (a, b), (i0, rows), c);
            });
        return;
    }
    transposed_band(p, gt, m, v, (a, b), (0, a), c);
}

/// [`step_transposed`] for the rows `i0..i0 + rows` of the logical gradient; `p`, `m`, `v` hold just those
/// rows.
fn transposed_band(
    p: &mut [f32],
    gt: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    (a, b): (usize, usize),
    (r0, rows): (usize, usize),
    c: &StepConsts,
) {
    const TI: usize = 4;
    const TJ: usize = 512;
    let mut buf = [0.0f32; TI * TJ];
    for i0 in (r0..r0 + rows).step_by(TI) {
        let ih = (i0 + TI).min(r0 + rows) - i0;
        for j0 in (0..b).step_by(TJ) {
            let jw = (j0 + TJ).min(b) - j0;
            for jj in 0..jw {
                let src = &gt[(j0 + jj) * a + i0..][..ih];
                for (ii, g) in src.iter().enumerate() {
                    buf[ii * TJ + jj] = *g;
                }
            }
            for ii in 0..ih {
                let k = (i0 - r0 + ii) * b + j0;
                step_serial(
                    &mut p[k..k + jw],
                    &buf[ii * TJ..ii * TJ + jw],
                    &mut m[k..k + jw],
                    &mut v[k..k + jw],
                    c,
                );
            }
        }
    }
}

/// `‖x‖₂` accumulated in f64 and rounded once to f32.
pub fn l2_norm(x: &[f32]) -> f32 {
    // Four partial sums: one dependency chain per lane keeps the adds from serialising.
    let mut acc = [0.0f64; 4];
    let mut chunks = x.chunks_exact(4);
    for c in &mut chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a += f64::from(*v) * f64::from(*v);
        }
    }
    let tail: f64 = chunks
        .remainder()
        .iter()
        .map(|v| f64::from(*v) * f64::from(*v))
        .sum();
    ((acc[0] + acc[1]) + (acc[2] + acc[3]) + tail).sqrt() as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn consts(grad_scale: f32) -> StepConsts {
        StepConsts {
            grad_scale,
            lerp_w: 0.1,
            beta2: 0.99,
            one_minus_beta2: 0.01,
            bc2_sqrt: 0.1,
            eps: 1e-8,
            neg_step_size: -1e-3,
        }
    }

    #[test]
    fn l2_norm_is_the_f64_norm_rounded_once() {
        let x: Vec<f32> = (0..1003)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.013)
            .collect();
        let want = x.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>().sqrt() as f32;
        assert_eq!(l2_norm(&x), want);
        assert_eq!(l2_norm(&[]), 0.0);
        assert_eq!(l2_norm(&[3.0, 4.0]), 5.0);
    }

    /// Element-wise: the step split over 2 or 3 threads gives the bits of one thread, plain and transposed
    /// (sizes above the parallel threshold, with a ragged last band).
    #[test]
    fn the_step_is_the_same_bits_at_any_thread_count() {
        let c = consts(0.7);
        let (a, b) = (263usize, 301usize);
        let n = a * b;
        let val = |i: usize, k: usize| ((i * k % 997) as f32 - 498.0) * 1e-3;
        let run = |threads: usize| {
            crate::kernels::on_threads(threads, || {
                let g: Vec<f32> = (0..n).map(|i| val(i, 31)).collect();
                let (mut p, mut m, mut v): (Vec<f32>, Vec<f32>, Vec<f32>) = (
                    (0..n).map(|i| val(i, 7)).collect(),
                    (0..n).map(|i| val(i, 11)).collect(),
                    (0..n).map(|i| val(i, 13).abs()).collect(),
                );
                step(&mut p, &g, &mut m, &mut v, &c);
                let (mut pt, mut mt, mut vt) = (p.clone(), m.clone(), v.clone());
                step_transposed(&mut pt, &g, &mut mt, &mut vt, (a, b), &c);
                (p, m, v, pt, mt, vt)
            })
        };
        assert!(n >= 2 * PAR_CHUNK, "the test must reach the parallel path");
        let one = run(1);
        assert_eq!(run(2), one);
        assert_eq!(run(3), one);
    }

    #[test]
    fn transposed_step_equals_the_step_on_the_transposed_copy() {
        let c = consts(1.0);
        // Sizes across a tile boundary (33 = 32 + 1) and below one tile.
        for (a, b) in [(33usize, 70usize), (5, 3), (1, 40)] {
            let gt: Vec<f32> = (0..a * b).map(|k| (k as f32 * 0.37).sin()).collect();
            let mut g = vec![0.0; a * b];
            for i in 0..a {
                for j in 0..b {
                    g[i * b + j] = gt[j * a + i];
                }
            }
            let init = |s: f32| {
                (0..a * b)
                    .map(|k| (k as f32 * s).cos())
                    .collect::<Vec<f32>>()
            };
            let (mut p1, mut m1, mut v1) = (init(0.1), init(0.2), init(0.3));
            v1.iter_mut().for_each(|x| *x = x.abs());
            let (mut p2, mut m2, mut v2) = (p1.clone(), m1.clone(), v1.clone());
            step(&mut p1, &g, &mut m1, &mut v1, &c);
            step_transposed(&mut p2, &gt, &mut m2, &mut v2, (a, b), &c);
            assert_eq!((p1, m1, v1), (p2, m2, v2), "{a}x{b}");
        }
    }

    #[test]
    fn grad_scale_multiplies_the_gradient_first() {
        let mut c = consts(0.25);
        let scaled = step_one(0.5, 2.0, 0.1, 0.2, &c);
        c.grad_scale = 1.0;
        assert_eq!(scaled, step_one(0.5, 0.5, 0.1, 0.2, &c));
    }
}
