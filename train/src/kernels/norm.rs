//! GroupNorm forward and backward on plain `f32` slices (CPU), in torch's arithmetic.
//!
//! Why: written with burn's tensor ops, GroupNorm was seven passes forward (mean, centre, square,
//! mean, divide, scale, shift) and kept two full-size intermediates alive for the backward pass
//! (the centred and the normalised tensor), on top of the output that SiLU keeps. Fused, the forward
//! is two passes and the backward needs only the input (which the residual keeps alive anyway) and
//! two numbers per group, as torch's own kernel does. The formulas are those of torch's CPU kernel
//! (`aten/src/ATen/native/cpu/group_norm_kernel.cpp`): `y = x·scale + shift` with
//! `scale = rstd·γ`, `shift = β − scale·mean`; sums are accumulated in f64, eight partial sums a row
//! ([`super::simd::sum_f64`]): one running sum is a chain of dependent adds, which made the statistics and the
//! backward's sums the slowest passes of the norm.
//!
//! Layout: `x [N, C, S]` contiguous (`S` = every dimension after the channel one), `G` groups of
//! `C/G` channels; statistics per `(n, g)` over `C/G · S` elements.

use rayon::prelude::*;

use super::map_indices;
use super::simd::{centred_squares_f64, dot_and_sum_f64, sum_f64};

/// Shape of a GroupNorm: `x [n, c, s]`, `groups` dividing `c`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NormShape {
    /// Batch (leading dimension).
    pub n: usize,
    /// Channels.
    pub c: usize,
    /// Elements per channel (product of the trailing dimensions).
    pub s: usize,
    /// Groups.
    pub groups: usize,
}

impl NormShape {
    /// Channels per group.
    fn cg(&self) -> usize {
        self.c / self.groups
    }
    /// Elements per `(n, g)` group.
    fn group_len(&self) -> usize {
        self.cg() * self.s
    }
    /// Elements of `x`.
    pub fn len(&self) -> usize {
        self.n * self.c * self.s
    }
    /// True when `x` is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Work per rayon task below which the groups run on the calling thread.
const PAR_MIN: usize = 1 << 15;

fn for_groups<F>(sh: &NormShape, out: &mut [f32], f: F)
where
    F: Fn(usize, &mut [f32]) + Sync + Send,
{
    let len = sh.group_len().max(1);
    if rayon::current_num_threads() > 1 && sh.len() >= PAR_MIN {
        out.par_chunks_mut(len)
            .enumerate()
            .for_each(|(i, o)| f(i, o));
    } else {
        out.chunks_mut(len).enumerate().for_each(|(i, o)| f(i, o));
    }
}

/// `(y, mean, rstd)`: `y [n, c, s]`, and the per-`(n, g)` mean and `1/√(var + eps)` (biased
/// variance), `[n·groups]` each.
pub fn forward(
    sh: &NormShape,
    x: &[f32],
    weight: &[f32],
    bias: &[f32],
    eps: f64,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    assert_eq!(x.len(), sh.len(), "group norm: input length");
    assert!(
        sh.groups > 0 && sh.c.is_multiple_of(sh.groups),
        "group norm: {} channels in {} groups",
        sh.c,
        sh.groups
    );
    assert!(
        weight.len() == sh.c && bias.len() == sh.c,
        "group norm: affine length"
    );
    let (cg, s, glen) = (sh.cg(), sh.s, sh.group_len());
    // Statistics first (two passes per group in f64: mean, then the centred sum of squares).
    // Each group's sums run on one thread in one order, so the statistics are the same bits at any thread count.
    let stats: Vec<(f32, f32)> = map_indices(sh.n * sh.groups, sh.len() >= PAR_MIN, |i| {
        let xg = &x[i * glen..][..glen];
        let d = glen.max(1) as f64;
        let mean = sum_f64(xg) / d;
        let var = centred_squares_f64(xg, mean) / d;
        (mean as f32, (1.0 / (var + eps).sqrt()) as f32)
    });
    let mut y = super::zeroed(sh.len());
    for_groups(sh, &mut y, |i, yg| {
        let (mean, rstd) = stats[i];
        let g = i % sh.groups;
        let xg = &x[i * glen..][..glen];
        for k in 0..cg {
            let ch = g * cg + k;
            let scale = rstd * weight[ch];
            let shift = bias[ch] - scale * mean;
            for (o, v) in yg[k * s..(k + 1) * s]
                .iter_mut()
                .zip(&xg[k * s..(k + 1) * s])
            {
                *o = v * scale + shift;
            }
        }
    });
    let (mean, rstd) = stats.into_iter().unzip();
    (y, mean, rstd)
}

/// Gradients `(dx, dweight, dbias)` of [`forward`] for the output gradient `dy`, from the input and
/// the saved statistics.
pub fn backward(
    sh: &NormShape,
    x: &[f32],
    weight: &[f32],
    mean: &[f32],
    rstd: &[f32],
    dy: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    assert!(
        x.len() == sh.len() && dy.len() == sh.len(),
        "group norm backward: lengths"
    );
    assert!(
        mean.len() == sh.n * sh.groups && rstd.len() == sh.n * sh.groups,
        "group norm backward: statistics length"
    );
    let (c, cg, s, glen) = (sh.c, sh.cg(), sh.s, sh.group_len());
    // Per (n, channel): Σ dy·x and Σ dy (each row summed on one thread, in one order).
    let (ds, db): (Vec<f64>, Vec<f64>) = map_indices(sh.n * c, sh.len() >= PAR_MIN, |i| {
        dot_and_sum_f64(&x[i * s..][..s], &dy[i * s..][..s])
    })
    .into_iter()
    .unzip();
    let mut dweight = vec![0.0f32; c];
    let mut dbias = vec![0.0f32; c];
    for ch in 0..c {
        let g = ch / cg;
        let (mut w, mut b) = (0.0f64, 0.0f64);
        for n in 0..sh.n {
            let i = n * sh.groups + g;
            w += (ds[n * c + ch] - db[n * c + ch] * f64::from(mean[i])) * f64::from(rstd[i]);
            b += db[n * c + ch];
        }
        dweight[ch] = w as f32;
        dbias[ch] = b as f32;
    }
    let mut dx = super::zeroed(sh.len());
    for_groups(sh, &mut dx, |i, dxg| {
        let (n, g) = (i / sh.groups, i % sh.groups);
        let (m, r) = (f64::from(mean[i]), f64::from(rstd[i]));
        let (mut sum1, mut sum2) = (0.0f64, 0.0f64);
        for k in 0..cg {
            let ch = g * cg + k;
            sum1 += ds[n * c + ch] * f64::from(weight[ch]);
            sum2 += db[n * c + ch] * f64::from(weight[ch]);
        }
        let d = glen.max(1) as f64;
        let c2 = (sum2 * m - sum1) * r * r * r / d;
        let c3 = -c2 * m - sum2 * r / d;
        let (c2, c3) = (c2 as f32, c3 as f32);
        let (xg, gg) = (&x[i * glen..][..glen], &dy[i * glen..][..glen]);
        for k in 0..cg {
            let a = rstd[i] * weight[g * cg + k];
            let rng = k * s..(k + 1) * s;
            for ((o, xv), gv) in dxg[rng.clone()]
                .iter_mut()
                .zip(&xg[rng.clone()])
                .zip(&gg[rng])
            {
                *o = a * gv + c2 * xv + c3;
            }
        }
    });
    (dx, dweight, dbias)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::kernels::uncentred_test_values as lcg;

    /// The definition in f64: normalise each (n, g) block, then γ and β.
    fn reference(sh: &NormShape, x: &[f32], w: &[f32], b: &[f32], eps: f64) -> Vec<f64> {
        let glen = sh.group_len();
        let mut y = vec![0.0f64; x.len()];
        for (i, xg) in x.chunks(glen).enumerate() {
            let mean = xg.iter().map(|v| *v as f64).sum::<f64>() / glen as f64;
            let var = xg.iter().map(|v| (*v as f64 - mean).powi(2)).sum::<f64>() / glen as f64;
            for (j, v) in xg.iter().enumerate() {
                let ch = (i % sh.groups) * sh.cg() + j / sh.s;
                y[i * glen + j] =
                    (*v as f64 - mean) / (var + eps).sqrt() * w[ch] as f64 + b[ch] as f64;
            }
        }
        y
    }

    const SHAPES: [NormShape; 3] = [
        NormShape {
            n: 2,
            c: 4,
            s: 5,
            groups: 2,
        },
        NormShape {
            n: 1,
            c: 6,
            s: 7,
            groups: 3,
        },
        NormShape {
            n: 3,
            c: 2,
            s: 1,
            groups: 1,
        },
    ];

    /// The groups are independent: forward and backward at 2 and 3 threads give one thread's bits (a shape
    /// above the parallel threshold).
    #[test]
    fn group_norm_is_the_same_bits_at_any_thread_count() {
        let sh = NormShape {
            n: 2,
            c: 64,
            s: 600,
            groups: 32,
        };
        assert!(sh.len() >= PAR_MIN, "the test must reach the parallel path");
        let x = lcg(sh.len(), 3);
        let dy = lcg(sh.len(), 4);
        let (w, b) = (lcg(sh.c, 5), lcg(sh.c, 6));
        let run = |threads: usize| {
            crate::kernels::on_threads(threads, || {
                let (y, mean, rstd) = forward(&sh, &x, &w, &b, 1e-5);
                let grads = backward(&sh, &x, &w, &mean, &rstd, &dy);
                (y, mean, rstd, grads)
            })
        };
        let one = run(1);
        assert_eq!(run(2), one);
        assert_eq!(run(3), one);
    }

    #[test]
    fn forward_matches_the_definition() {
        for (t, sh) in SHAPES.iter().enumerate() {
            let x = lcg(sh.len(), 3 + t as u64);
            let w = lcg(sh.c, 5);
            let b = lcg(sh.c, 7);
            let (y, mean, rstd) = forward(sh, &x, &w, &b, 1e-5);
            let want = reference(sh, &x, &w, &b, 1e-5);
            for (a, e) in y.iter().zip(&want) {
                assert!(
                    (*a as f64 - e).abs() < 1e-5 * (1.0 + e.abs()),
                    "{sh:?}: {a} vs {e}"
                );
            }
            assert_eq!(
                (mean.len(), rstd.len()),
                (sh.n * sh.groups, sh.n * sh.groups)
            );
        }
    }

    /// Each gradient against central differences of ⟨dy, y(x, w, b)⟩ in f64.
    #[test]
    fn backward_matches_finite_differences() {
        for (t, sh) in SHAPES.iter().enumerate() {
            let x = lcg(sh.len(), 11 + t as u64);
            let w = lcg(sh.c, 13);
            let b = lcg(sh.c, 17);
            let dy = lcg(sh.len(), 19 + t as u64);
            let (_, mean, rstd) = forward(sh, &x, &w, &b, 1e-5);
            let (dx, dw, db) = backward(sh, &x, &w, &mean, &rstd, &dy);
            crate::kernels::check_norm_gradients(
                &format!("{sh:?}"),
                |x, w, b| reference(sh, x, w, b, 1e-5),
                &dy,
                [&x, &w, &b],
                [&dx, &dw, &db],
                1e-4,
            );
        }
    }
}
