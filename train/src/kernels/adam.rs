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

/// The step over whole slices, in place. All four have one length (checked by the caller).
pub fn step(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: &StepConsts) {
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
    const TJ: usize = 512;
    let mut buf = [0.0f32; TI * TJ];
    for i0 in (0..a).step_by(TI) {
        let ih = (i0 + TI).min(a) - i0;
        for j0 in (0..b).step_by(TJ) {
            let jw = (j0 + TJ).min(b) - j0;
            for jj in 0..jw {
                let src = &gt[(j0 + jj) * a + i0..][..ih];
                for (ii, g) in src.iter().enumerate() {
                    buf[ii * TJ + jj] = *g;
                }
            }
            for ii in 0..ih {
                let k = (i0 + ii) * b + j0;
                step(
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
